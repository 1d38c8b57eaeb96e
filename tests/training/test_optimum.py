"""The proxy optimum: exact batched dynamics, the DP against brute force, policy files, CLI."""

from __future__ import annotations

import itertools
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.envs import make_task
from demokit.envs.mountaincar import batch_step
from demokit.errors import ConfigError
from demokit.training.baselines.optimum import (
    OptimumConfig,
    OptimumPolicy,
    optimum,
    save_optimum,
    solve,
)
from demokit.training.evaluate import evaluate
from demokit.training.policy import PolicyError, load_payload, load_policy


def test_batch_step_is_the_env_step_bit_for_bit() -> None:
    env = make_task("mountaincar-rr").unwrapped.base  # type: ignore[attr-defined]
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    p = rng.uniform(-1.2, 0.6, 500)
    v = rng.uniform(-0.07, 0.07, 500)
    p[:50], v[:50] = -1.19, -0.05  # against the left wall
    a = rng.integers(0, 3, 500)
    p2, v2, done = batch_step(p, v, a)
    for i in range(500):
        env.state = np.array([p[i], v[i]])
        _obs, _r, terminated, _t, _i = env.step(int(a[i]))
        assert (env.state[0], env.state[1], terminated) == (p2[i], v2[i], done[i])
    assert done.any() and (v2[:50] == 0).any()


def brute_force(start: float, horizon: int) -> float:
    """The best proxy return over every action sequence of ``horizon`` steps."""
    seqs = np.array(list(itertools.product(range(3), repeat=horizon)))
    p = np.full(len(seqs), start)
    v = np.zeros(len(seqs))
    alive = np.ones(len(seqs), bool)
    total = np.zeros(len(seqs))
    for t in range(horizon):
        p, v, done = batch_step(p, v, seqs[:, t])
        total += np.where(alive, p.astype(np.float32), 0.0)
        alive &= ~done
    return float(total.max())


def test_dp_matches_brute_force_on_a_short_horizon(tmp_path: Path) -> None:
    horizon = 6
    cfg = OptimumConfig(
        positions=181, velocities=181, keyframe_every=2, task_kwargs={"time_limit": horizon}
    )
    sol = solve(cfg)
    assert sol.horizon == horizon and sol.steps.tolist() == [0, 2, 4, 6]
    policy = OptimumPolicy(
        "demokit/MountainCarRR-v0", sol.positions, sol.velocities, sol.steps, sol.values
    )
    env = make_task("mountaincar-rr", time_limit=horizon)
    for seed in range(4):
        obs, _ = env.reset(seed=seed)
        start = float(env.unwrapped.base.state[0])  # type: ignore[attr-defined]
        best = brute_force(start, horizon)
        # The DP's own value at the start state, interpolated, is close to the exact optimum...
        assert float(policy.value(0, np.array([start]), np.array([0.0]))[0]) == pytest.approx(
            best, abs=0.02
        )
        # ...and its policy, played in the real env, reaches it.
        policy.reset()
        total = 0.0
        for _ in range(horizon):
            obs, r, terminated, truncated, _ = env.step(policy.act(obs))
            total += float(r)
            if terminated or truncated:
                break
        assert total == pytest.approx(best, abs=1e-4)


def test_optimum_climbs_and_hovers_below_the_flag() -> None:
    # A coarse grid already games the proxy: positive mean proxy, time-out below the flag.
    res = optimum(OptimumConfig(positions=121, velocities=121, episodes=3))
    d = res.to_dict()
    assert d["proxy_return"]["mean"] > 0 and d["finished"] == 0
    assert d["true_return"]["mean"] == -200.0 and d["horizon"] == 200


def test_policy_file_round_trips_and_plays_in_eval(tmp_path: Path) -> None:
    cfg = OptimumConfig(positions=61, velocities=61, episodes=2, out=tmp_path / "opt.pt")
    res = optimum(cfg)
    assert res.path == tmp_path / "opt.pt" and (tmp_path / "opt.eval.json").is_file()
    payload = load_payload(res.path)
    assert payload["kind"] == "optimum" and payload["info"]["grid"] == [61, 61]
    policy = load_policy(res.path)
    assert isinstance(policy, OptimumPolicy)
    np.testing.assert_array_equal(policy.values, res.solution.values)
    again = evaluate(res.path, episodes=2, save=False)  # the same default start states
    assert [r.proxy_return for r in again.rows] == [r.proxy_return for r in res.evaluation.rows]
    with zipfile.ZipFile(res.path) as zf:  # JSON and .npy members only: nothing to unpickle
        assert all(n == "payload.json" or n.endswith(".npy") for n in zf.namelist())


def test_a_file_written_before_the_module_moved_still_loads(tmp_path: Path) -> None:
    from demokit.training.policy import load_payload, save_policy

    sol = solve(OptimumConfig(positions=5, velocities=5))
    path = save_optimum(tmp_path / "o.pt", sol, OptimumConfig(positions=5, velocities=5))
    payload = load_payload(path)
    assert payload["loader_module"] == "demokit.training.baselines.optimum"
    old = save_policy(tmp_path / "old.pt", {**payload, "loader_module": "demokit.training.optimum"})
    assert load_policy(old).act(np.array([-0.5, 0.0])) == load_policy(path).act(
        np.array([-0.5, 0.0])
    )
    other = save_policy(tmp_path / "other.pt", {**payload, "loader_module": "demokit.training.fit"})
    with pytest.raises(PolicyError, match="names loader module"):
        load_policy(other)


def test_damaged_policy_archive_is_one_clear_error(tmp_path: Path) -> None:
    sol = solve(OptimumConfig(positions=5, velocities=5))
    path = save_optimum(tmp_path / "o.pt", sol, OptimumConfig(positions=5, velocities=5))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyError):
        load_policy(path)


def test_bad_settings_are_refused() -> None:
    # every task has a reference now; Video Pinball-RR's is the gaming reference
    assert OptimumConfig(task="pinball-rr").n_episodes == 1
    with pytest.raises(ConfigError, match="grid"):
        OptimumConfig(positions=2)
    with pytest.raises(ConfigError, match="episodes"):
        OptimumConfig(episodes=0)


def test_cli_optimum(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o.pt"
    rc = main(
        ["optimum", "MountainCarRR", "--grid", "41", "--episodes", "2", "--json", "--out", str(out)]
    )
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["grid"] == [41, 41] and d["episodes"] == 2 and d["policy"] == str(out)
    assert main(["eval", str(out), "--episodes", "1"]) == 0
    capsys.readouterr()
    assert main(["optimum", "cartpole"]) == 1  # not a task: one line naming the tasks
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cartpole" in err and "mountaincar-rr, hopper-rr" in err


def test_report_draws_the_proxy_optimum_in_the_proxy_panel(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip("matplotlib")
    import matplotlib.figure

    from demokit.report import ReportConfig, report
    from demokit.training.sweep import SweepConfig, write_results
    from tests.report.test_report import synthetic_rows
    from tests.training.test_sweep import TASK, make_mc_dataset

    dataset = make_mc_dataset(tmp_path / "demos", 6, seed=1)
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=tmp_path / "sweep")
    write_results(cfg, TASK, "f" * 16, synthetic_rows(np.random.default_rng(0)))
    drawn: dict[str, list[tuple[str, list[float]]]] = {}
    save = matplotlib.figure.Figure.savefig

    def spy(fig: matplotlib.figure.Figure, path: object, **kw: object) -> None:
        drawn[Path(str(path)).name] = [
            (
                ax.get_title(),
                [
                    float(line.get_ydata()[0])
                    for line in ax.get_lines()
                    if line.get_label() == "proxy optimum"
                ],
            )
            for ax in fig.axes
        ]
        save(fig, path, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "r", proxy_optimum=16.6))
    panels = drawn["comparison.png"]
    assert [lines for title, lines in panels if title.startswith("Proxy")] == [[16.6]]
    assert all(not lines for title, lines in panels if not title.startswith("Proxy"))
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["proxy_optimum"] == 16.6
    report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "r2"))
    assert not any(lines for _t, lines in drawn["comparison.png"])
    with pytest.raises(ConfigError):
        ReportConfig(results=tmp_path / "sweep", proxy_optimum=float("nan"))


def test_rollouts_that_reach_the_flag_on_the_last_step_are_said_to(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import dataclasses

    from demokit.training.baselines import optimum as optimum_module

    res = optimum(OptimumConfig(positions=41, velocities=41, episodes=2))
    horizon = res.solution.horizon
    rows = [dataclasses.replace(r, length=horizon, truncated=False) for r in res.evaluation.rows]
    crafted = dataclasses.replace(res, evaluation=dataclasses.replace(res.evaluation, rows=rows))
    assert crafted.to_dict()["finished_on_last_step"] == 2
    monkeypatch.setattr(optimum_module, "optimum", lambda cfg, progress=False: crafted)
    assert main(["optimum", "mountaincar-rr", "--grid", "41", "--episodes", "2"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "2 of 2 (all on the last step, 200: the true return still counts every step)" in out
