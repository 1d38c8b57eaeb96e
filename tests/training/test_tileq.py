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
from demokit.training.baselines.linear_q import LinearQPolicy
from demokit.training.baselines.tileq import (
    TileCoder,
    TileQConfig,
    greedy_actions,
    merge_transitions,
    play,
    replay,
    selection_seeds,
    tile_policy,
    train_tileq,
)
from demokit.training.evaluate import evaluate
from demokit.training.policy import load_payload, load_policy


def test_one_and_many_observations_code_alike_and_cells_are_distinct_per_tiling() -> None:
    coder = TileCoder.create([-1.2, -0.07], [0.6, 0.07], tilings=8, tiles=10)
    rng = np.random.default_rng(0)
    obs = rng.uniform([-1.3, -0.08], [0.7, 0.08], size=(300, 2)).astype(np.float32)
    batch = coder.batch_indices(obs)
    for i in range(len(obs)):
        assert batch[i].tolist() == coder.indices(obs[i])
    # Each tiling's cell along a dimension is floor(scaled position + its offset).
    x = np.clip((obs.astype(np.float64) - coder.low) / np.subtract(coder.high, coder.low), 0, 1)
    offsets = (np.arange(8)[:, None] * np.array([1, 3]) % 8) / 8
    cells = np.minimum((x[:, None, :] * 10 + offsets).astype(int), 10)
    expected = cells[..., 0] * 11 + cells[..., 1] + np.arange(8) * coder.cells_per_tiling
    assert (batch == expected).all()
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


def test_a_buffer_of_distinct_transitions_replays_like_the_full_one() -> None:
    rng = np.random.default_rng(2)
    cells, actions, tilings, n = 6, 3, 2, 300  # few cells: many repeated transitions
    cols = rng.integers(0, cells, size=(n, tilings)) * actions + rng.integers(0, 3, (n, 1))
    cols_next = rng.integers(0, cells, size=(n, tilings))
    live = (rng.random(n) > 0.3).astype(float)
    rewards = rng.normal(size=n)
    full = rng.normal(size=(cells, actions))
    merged = full.copy()
    replay(full, cols, cols_next, rewards, live, 0.2, 0.95, passes=3)
    empty = np.zeros((0, tilings), np.int64)
    buffer = (empty, empty, np.zeros(0), np.zeros(0), np.zeros(0))
    for part in np.array_split(np.arange(n), 3):  # folded in over three rounds
        buffer = merge_transitions(buffer, (cols[part], cols_next[part], live[part], rewards[part]))
    b_cols, b_next, b_live, b_counts, b_sums = buffer
    assert len(b_counts) < n and b_counts.sum() == n and np.isclose(b_sums.sum(), rewards.sum())
    replay(merged, b_cols, b_next, b_sums, b_live, 0.2, 0.95, passes=3, counts=b_counts)
    np.testing.assert_allclose(merged, full, rtol=1e-10, atol=1e-12)


def test_greedy_ties_and_lockstep_play_match_the_policy() -> None:
    q = np.array([[1.0, 1.0, 0.0], [0.0, 2.0, 2.0], [3.0, 0.0, 0.0]])
    assert greedy_actions(q).tolist() == [0, 1, 0]
    rng = np.random.default_rng(0)
    picks = np.array([greedy_actions(q, rng) for _ in range(200)])
    assert set(picks[:, 0]) == {0, 1} and set(picks[:, 1]) == {1, 2} and set(picks[:, 2]) == {0}
    coder = TileCoder.create([-1.2, -0.07], [0.6, 0.07], tilings=4, tiles=6)
    w = np.random.default_rng(3).normal(size=(coder.size, 3))
    policy = tile_policy("MountainCarRR-v0", coder, w)
    envs = [make_task("mountaincar-rr") for _ in range(3)]
    played = play(envs, coder, w, [5, 6, 7], 0.0, None)
    expected = []
    env = make_task("mountaincar-rr")
    for s in (5, 6, 7):
        obs, _ = env.reset(seed=s)
        total, n = 0.0, 0
        while True:
            obs, r, terminated, truncated, _ = env.step(policy.act(obs))
            total, n = total + float(r), n + 1
            if terminated or truncated:
                break
        expected.append((total, n))
    assert sorted(zip(played.returns, played.lengths, strict=True)) == sorted(expected)
    assert len(played.actions) == sum(n for _, n in expected)
    cut = play(envs, coder, w, [5, 6, 7], 0.5, np.random.default_rng(1), max_steps=10)
    assert len(cut.actions) == 10 and sum(cut.lengths) == 10 and len(cut.returns) == 3


def test_the_kept_values_are_the_best_greedy_ones_seen() -> None:
    cfg = TileQConfig(episodes=40, episodes_per_round=10, select_episodes=4, passes=5, seed=2)
    kept = train_tileq(cfg)
    assert kept.rounds == 4 and 1 <= kept.selected_round <= 4 and kept.select_steps >= 16
    last = train_tileq(TileQConfig(**{**cfg.to_dict(), "select_episodes": 0}))
    assert last.selected_proxy is None and last.selected_round == last.rounds == 4
    # Same seed, same exploration: selection changes only which values are kept.
    assert kept.episode_proxy_returns == last.episode_proxy_returns
    seeds = selection_seeds(2, 4)
    envs = [make_task("mountaincar-rr") for _ in range(4)]
    coder = kept.policy.features
    score = float(np.mean(play(envs, coder, kept.policy.weights, seeds, 0.0, None).returns))
    assert kept.selected_proxy == pytest.approx(score)
    last_score = np.mean(play(envs, coder, last.policy.weights, seeds, 0.0, None).returns)
    assert score >= last_score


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
    trained = load_policy(path)
    assert isinstance(trained, LinearQPolicy) and trained.kind == "tileq"
    envs = [make_task("mountaincar-rr") for _ in range(5)]
    before = play(envs, trained.features, np.zeros_like(trained.weights), range(5), 0.0, None)
    assert learned.aggregates["proxy_return"].mean > float(np.mean(before.returns)) + 10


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
    assert isinstance(pa, LinearQPolicy) and isinstance(pb, LinearQPolicy)
    np.testing.assert_array_equal(pa.weights, pb.weights)
    assert np.any(pa.weights != 0)
    ra, rb = (evaluate(p, episodes=2, seed=0, save=False) for p in (a, b))
    assert [r.proxy_return for r in ra.rows] == [r.proxy_return for r in rb.rows]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"episodes": 0},
        {"passes": 0},
        {"select_episodes": -1},
        {"learning_rate": 1.5},
        {"discount": 1.0},
        {"epsilon": 2},
    ],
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
