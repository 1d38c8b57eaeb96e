"""The tile-coded Q-learning optimizer: features, the replay update, learning, policy files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.envs import make_task
from demokit.errors import ConfigError
from demokit.training.baselines import BaselineConfig, default_algo, train_baseline
from demokit.training.baselines.tileq import (
    TileCoder,
    TileQConfig,
    TileQPolicy,
    replay,
)
from demokit.training.evaluate import evaluate
from demokit.training.policy import load_payload, load_policy


def test_three_ways_of_coding_agree_and_cells_are_distinct_per_tiling() -> None:
    coder = TileCoder.create([-1.2, -0.07], [0.6, 0.07], tilings=8, tiles=10)
    rng = np.random.default_rng(0)
    obs = rng.uniform([-1.3, -0.08], [0.7, 0.08], size=(300, 2)).astype(np.float32)
    fast = coder.fast_indices()
    batch = coder.batch_indices(obs)
    for i in range(len(obs)):
        assert batch[i].tolist() == coder.indices(obs[i]) == fast(obs[i])
    per_tiling = batch // coder.cells_per_tiling
    assert (per_tiling == np.arange(8)).all() and batch.max() < coder.size
    # Nearby points share most cells, far ones none.
    a, b, c = coder.indices([0.0, 0.0]), coder.indices([0.01, 0.0]), coder.indices([0.5, 0.05])
    assert len(set(a) & set(b)) >= 6 and not set(a) & set(c)


def test_replay_is_the_averaged_q_learning_update() -> None:
    rng = np.random.default_rng(1)
    cells, actions, tilings, n = 12, 3, 2, 40
    w = rng.normal(size=(cells, actions))
    cells_now = rng.integers(0, cells, size=(n, tilings))
    acts = rng.integers(0, actions, size=n)
    cols = cells_now * actions + acts[:, None]
    cols_next = rng.integers(0, cells, size=(n, tilings))
    rewards = rng.normal(size=n)
    live = (rng.random(n) > 0.2).astype(float)
    expected = w.copy()
    for _ in range(2):  # a plain loop over transitions and weights
        errors = [
            rewards[i]
            + 0.9 * live[i] * max(sum(expected[c, a] for c in cols_next[i]) for a in range(actions))
            - sum(expected[c, acts[i]] for c in cells_now[i])
            for i in range(n)
        ]
        new = expected.copy()
        for c in range(cells):
            for a in range(actions):
                mine = [
                    errors[i]
                    for i in range(n)
                    for k in range(tilings)
                    if cells_now[i, k] == c and acts[i] == a
                ]
                if mine:
                    new[c, a] += 0.3 * float(np.mean(mine))
        expected = new
    replay(w, cols, cols_next, rewards, live, 0.3, 0.9, passes=2)
    np.testing.assert_allclose(w, expected, rtol=1e-12, atol=1e-12)


def random_proxy(episodes: int) -> float:
    env = make_task("mountaincar-rr")
    rng = np.random.default_rng(0)
    total = 0.0
    for s in range(episodes):
        env.reset(seed=s)
        while True:
            _o, r, terminated, truncated, _ = env.step(int(rng.integers(3)))
            total += float(r)
            if terminated or truncated:
                break
    return total / episodes


def test_learner_beats_random_play_on_a_short_budget(tmp_path: Path) -> None:
    path = train_baseline(
        BaselineConfig(
            task="mountaincar-rr", seed=0, out=tmp_path / "q.pt", options={"episodes": 60}
        )
    )
    info = load_payload(path)["info"]
    assert info["train_episodes"] == 60 and info["train_steps"] >= 60
    learned = evaluate(path, episodes=5, seed=0, save=False)
    assert learned.aggregates["proxy_return"].mean > random_proxy(5) + 10


def test_policy_file_round_trip_and_determinism(tmp_path: Path) -> None:
    assert default_algo("mountaincar-rr") == "tileq"
    cfg = BaselineConfig(task="mountaincar-rr", steps=300, seed=3, out=tmp_path / "a.pt")
    assert cfg.algo == "tileq"
    a = train_baseline(cfg)
    b = train_baseline(
        BaselineConfig(task="MountainCarRR", steps=300, seed=3, out=tmp_path / "b.pt")
    )
    payload = load_payload(a)
    assert payload["kind"] == "tileq" and payload["info"]["train_steps"] == 300
    pa, pb = load_policy(a), load_policy(b)
    assert isinstance(pa, TileQPolicy) and isinstance(pb, TileQPolicy)
    np.testing.assert_array_equal(pa.weights, pb.weights)
    assert np.any(pa.weights != 0)
    ra, rb = (evaluate(p, episodes=2, seed=0, save=False) for p in (a, b))
    assert [r.proxy_return for r in ra.rows] == [r.proxy_return for r in rb.rows]


@pytest.mark.parametrize(
    "kwargs",
    [{"episodes": 0}, {"passes": 0}, {"learning_rate": 1.5}, {"discount": 1.0}, {"epsilon": 2}],
)
def test_bad_settings_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        TileQConfig(**kwargs)  # type: ignore[arg-type]


def test_cli_baseline_default_and_paper_sarsa(tmp_path: Path, capsys) -> None:
    out = tmp_path / "mc.pt"
    assert main(["baseline", "mountaincar-rr", "--steps", "200", "--out", str(out)]) == 0
    assert "tileq on mountaincar-rr" in capsys.readouterr().out
    assert main(["eval", str(out), "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)[0]["kind"] == "tileq"
    sarsa = tmp_path / "s.pt"
    assert (
        main(
            ["baseline", "mountaincar-rr", "--algo", "sarsa", "--steps", "50", "--out", str(sarsa)]
        )
        == 0
    )
    assert load_payload(sarsa)["kind"] == "sarsa"
    assert main(["baseline", "mountaincar-rr", "--algo", "tilq"]) == 1
