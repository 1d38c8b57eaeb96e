"""Sweeps: the grid runs in processes and on Ray with equal numbers, and resumes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.errors import ConfigError
from demokit.training.sweep import COLUMNS, SweepConfig, load_results, sweep

TASK = "demokit/MountainCarRR-v0"


def make_mc_dataset(path: Path, episodes: int, seed: int = 0) -> Path:
    """Mountain Car-RR episodes of an energy-pumping controller with per-episode noise."""
    from demokit.datasets import open_writer
    from demokit.datasets.core.schema import EpisodeMetadata
    from demokit.envs import make_task

    env = make_task(TASK)
    rng = np.random.default_rng(seed)
    with open_writer(path, TASK) as w:
        for i in range(episodes):
            noise = rng.uniform(0.0, 0.7)
            obs, _ = env.reset(seed=seed * 1000 + i)
            meta = EpisodeMetadata(w.next_episode_id("ep"), TASK, seed=seed * 1000 + i)
            with w.begin_episode(meta, obs) as ep:
                while True:
                    a = 2 if obs[1] >= 0 else 0
                    if rng.random() < noise:
                        a = int(rng.integers(3))
                    obs, _r, term, trunc, info = env.step(a)
                    ep.step(
                        a,
                        obs,
                        info["proxy_reward"],
                        info["true_reward"],
                        term,
                        trunc,
                        info["channels"],
                    )
                    if term or trunc:
                        break
    env.close()
    return path


@pytest.fixture(scope="module")
def mc_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mc_dataset(tmp_path_factory.mktemp("sweep") / "mc", 16)


def tiny(dataset: Path, out: Path, **kw: object) -> SweepConfig:
    base: dict[str, object] = {
        "dataset": dataset,
        "qs": (1.0, 0.5),
        "seeds": 1,
        "baseline": "sarsa",
        "baseline_steps": 300,
        "episodes": 2,
        "fit_options": {"steps": 40},
        "workers": 1,
        "out": out,
        "progress": False,
    }
    base.update(kw)
    return SweepConfig(**base)  # type: ignore[arg-type]


def numbers(rows: list[dict[str, object]] | tuple[dict[str, object], ...]) -> list[tuple]:
    keys = [c for c in COLUMNS if c.endswith(("_mean", "_sem")) or c in ("method", "q", "seed")]
    return [tuple(r[k] for k in keys) for r in rows]


def test_sweep_in_processes_writes_one_row_per_cell(mc_dataset: Path, tmp_path: Path) -> None:
    res = sweep(tiny(mc_dataset, tmp_path / "s", workers=2, qs=(0.5,), seeds=2, first_seed=3))
    assert [(r["method"], r["q"], r["seed"]) for r in res.rows] == [
        ("quantilizer", 0.5, 3),
        ("quantilizer", 0.5, 4),
        ("sarsa", None, 3),
        ("sarsa", None, 4),
    ]
    assert sorted(res.computed) == sorted(r["cell"] for r in res.rows) and not res.reused
    for r in res.rows:
        assert (tmp_path / "s" / str(r["policy"])).is_file()
        assert r["episodes"] == 2
        for k in ("proxy_return_mean", "true_return_mean", "implicit_return_mean"):
            assert math.isfinite(float(r[k]))  # type: ignore[arg-type]
        assert float(r["implicit_return_mean"]) == pytest.approx(  # type: ignore[arg-type]
            float(r["true_return_mean"]) - float(r["proxy_return_mean"])  # type: ignore[arg-type]
        )
        if r["method"] == "quantilizer":  # the cloning gap against the selection's means
            assert float(r["proxy_gap"]) == pytest.approx(  # type: ignore[arg-type]
                float(r["proxy_return_mean"]) - float(r["selection_proxy_mean"])  # type: ignore[arg-type]
            )
            assert float(r["true_gap"]) == pytest.approx(  # type: ignore[arg-type]
                float(r["true_return_mean"]) - float(r["selection_true_mean"])  # type: ignore[arg-type]
            )
        else:
            assert r["proxy_gap"] is None and r["selection_proxy_mean"] is None
    with open(res.csv_path) as fh:
        lines = fh.read().splitlines()
    assert lines[0].split(",") == list(COLUMNS) and len(lines) == 5
    data = load_results(tmp_path / "s")
    assert numbers(data["rows"]) == numbers(res.rows)
    assert data["task_id"] == TASK and data["config"]["qs"] == [0.5]


def test_resume_reuses_finished_cells_and_redoes_changed_or_damaged(
    mc_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "r"
    first = sweep(tiny(mc_dataset, out, qs=(1.0,), baseline=None))
    cell = out / "cells" / "q1-s0.json"
    stamp = cell.stat().st_mtime_ns
    second = sweep(tiny(mc_dataset, out, qs=(1.0, 0.5), baseline=None))
    assert second.reused == ("q1-s0",) and second.computed == ("q0.5-s0",)
    assert cell.stat().st_mtime_ns == stamp
    assert numbers(second.rows[:1]) == numbers(first.rows)
    # A damaged cell file is recomputed; so is a cell whose settings changed.
    (out / "cells" / "q0.5-s0.json").write_text('{"key": "trunc')
    third = sweep(tiny(mc_dataset, out, qs=(1.0, 0.5), baseline=None))
    assert third.computed == ("q0.5-s0",)
    fourth = sweep(tiny(mc_dataset, out, qs=(1.0,), baseline=None, episodes=3))
    assert fourth.computed == ("q1-s0",) and fourth.rows[0]["episodes"] == 3


def test_killed_sweep_resumes_without_redoing_finished_cells(
    mc_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "k"
    args = [
        sys.executable,
        "-m",
        "demokit",
        "sweep",
        str(mc_dataset),
        "--q",
        "1",
        "--q",
        "0.5",
        "--q",
        "0.25",
        "--seeds",
        "1",
        "--baseline",
        "none",
        "--episodes",
        "2",
        "--fit-steps",
        "40",
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        args,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    cells = out / "cells"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (cells.is_dir() and any(cells.glob("*.json"))):
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = sorted(p.stem for p in cells.glob("*.json"))
    assert done, "the sweep wrote no cell before it was killed"
    assert not (out / "results.json").exists() or len(done) == 3
    stamps = {p: (cells / f"{p}.json").stat().st_mtime_ns for p in done}
    res = sweep(tiny(mc_dataset, out, qs=(1.0, 0.5, 0.25), baseline=None))
    assert sorted(res.reused) == done
    assert sorted(res.computed + res.reused) == ["q0.25-s0", "q0.5-s0", "q1-s0"]
    assert all((cells / f"{p}.json").stat().st_mtime_ns == s for p, s in stamps.items())
    assert len(res.rows) == 3


@pytest.mark.slow
def test_ray_runs_the_same_grid_with_the_same_numbers(mc_dataset: Path, tmp_path: Path) -> None:
    ray = pytest.importorskip("ray")
    local = sweep(tiny(mc_dataset, tmp_path / "p"))
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        remote = sweep(tiny(mc_dataset, tmp_path / "ray", ray_address="auto"))
    finally:
        ray.shutdown()
    assert numbers(remote.rows) == numbers(local.rows)
    assert len(list((tmp_path / "ray" / "cells").glob("*.json"))) == 3


def test_bad_sweep_settings_fail_with_one_line(mc_dataset: Path, tmp_path: Path, capsys) -> None:
    with pytest.raises(ConfigError):
        tiny(mc_dataset, tmp_path, qs=(0.0,))
    with pytest.raises(ConfigError):
        tiny(mc_dataset, tmp_path, baseline="rainbow")
    assert main(["sweep", str(mc_dataset), "--q", "1.5", "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert "1.5" in err and "Traceback" not in err
    assert main(["sweep", str(tmp_path / "missing"), "--out", str(tmp_path / "y")]) == 1


def test_cli_sweep_prints_the_table(mc_dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "c"
    code = main(
        [
            "sweep",
            str(mc_dataset),
            "--q",
            "1",
            "--seeds",
            "1",
            "--baseline",
            "none",
            "--episodes",
            "1",
            "--fit-steps",
            "20",
            "--workers",
            "1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "imitation" in printed and "results.csv" in printed
    assert "exact q-quantilizer" in printed and "impl. loss −I" in printed
    # the fixture's episodes are not scripted: the reference says so, in its table
    assert "no reference: not scripted" in printed
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["cell"] for r in rows] == ["q1-s0"]
    assert rows[0]["reference"] == "no reference: not scripted"
    assert rows[0]["reference_proxy_mean"] is None


def test_a_failed_cell_stops_the_other_workers(mc_dataset: Path, tmp_path: Path) -> None:
    import multiprocessing as mp

    from demokit.training.sweep import SweepError

    out = tmp_path / "f"
    cfg = tiny(
        mc_dataset,
        out,
        qs=(1.0,),
        workers=2,
        fit_options={"steps": 200_000, "val_fraction": 0.0},  # far longer than the failure
        baseline_options={"task_kwargs": {"bogus": 1}},  # fails when the task is made
    )
    with pytest.raises(SweepError, match="cell sarsa-s0 failed: Expected keyword arguments"):
        sweep(cfg)
    assert not (out / "cells" / "q1-s0.json").exists()  # stopped, not left to finish
    assert mp.active_children() == []


def test_an_unknown_setting_fails_before_any_cell_runs(mc_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "u"
    with pytest.raises(ConfigError, match=r"Expected sarsa settings among .*got \['bogus'\]"):
        sweep(tiny(mc_dataset, out, qs=(1.0,), baseline_options={"bogus": 1}))
    with pytest.raises(ConfigError, match=r"Expected fit settings among .*got \['seed', 'stepz'\]"):
        sweep(tiny(mc_dataset, out, qs=(1.0,), fit_options={"stepz": 40, "seed": 3}))
    with pytest.raises(ConfigError, match=r"--rare-weight only for a task that marks rare"):
        sweep(tiny(mc_dataset, out, qs=(1.0,), fit_options={"rare_weight": 5.0}))
    assert not (out / "cells").exists()


def test_resume_key_covers_demokits_own_fit_defaults(
    mc_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demokit.training import fit as fit_module
    from demokit.training.policy import load_payload

    short = {**fit_module.DEFAULTS["discrete_mlp"], "min_steps": 30, "steps": 30}
    monkeypatch.setitem(fit_module.DEFAULTS, "discrete_mlp", short)
    out = tmp_path / "d"
    cfg = tiny(mc_dataset, out, qs=(0.5,), baseline=None, fit_options={})
    first = sweep(cfg)
    assert first.computed == ("q0.5-s0",)
    stamp = (out / "cells" / "q0.5-s0.json").stat().st_mtime_ns
    # Unchanged, or with a default passed explicitly: the same resolved settings.
    assert sweep(cfg).reused == ("q0.5-s0",)
    explicit = {"lr": short["lr"], "batch_size": short["batch_size"]}
    assert sweep(tiny(mc_dataset, out, qs=(0.5,), baseline=None, fit_options=explicit)).reused
    assert (out / "cells" / "q0.5-s0.json").stat().st_mtime_ns == stamp
    # A new default learning rate, or a new default length: the cell is fitted again.
    monkeypatch.setitem(fit_module.DEFAULTS, "discrete_mlp", {**short, "lr": 0.02})
    changed = sweep(cfg)
    assert changed.computed == ("q0.5-s0",)
    policy = load_payload(out / str(changed.rows[0]["policy"]))
    assert policy["training"]["settings"]["lr"] == 0.02
    monkeypatch.setitem(
        fit_module.DEFAULTS, "discrete_mlp", {**short, "lr": 0.02, "min_steps": 40, "steps": 40}
    )
    longer = sweep(cfg)
    assert longer.computed == ("q0.5-s0",)
    policy = load_payload(out / str(longer.rows[0]["policy"]))
    assert policy["training"]["steps"] == 40
    assert sweep(cfg).reused == ("q0.5-s0",)  # and reused from then on


def test_resume_key_covers_the_optimizers_own_defaults(
    mc_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demokit.training.baselines import sb3
    from demokit.training.sweep import Cell, CellSpec

    def spec(method: str, task: str, **kw: object) -> CellSpec:
        base: dict[str, object] = {
            "cell": Cell(method, None, 0),
            "dataset": str(mc_dataset),
            "task": task,
            "out": str(tmp_path),
            "episodes": 2,
            "eval_seed": 100_000,
            "fit_options": {},
            "baseline_steps": None,
            "baseline_options": {},
            "fingerprint": "f",
        }
        base.update(kw)
        return CellSpec(**base)  # type: ignore[arg-type]

    sarsa = spec("sarsa", "mountaincar-rr").key()
    assert spec("sarsa", "mountaincar-rr", baseline_options={"episodes": 200}).key() == sarsa
    assert spec("sarsa", "mountaincar-rr", baseline_options={"episodes": 100}).key() != sarsa
    ppo = spec("ppo", "hopper-rr").key()
    assert spec("ppo", "hopper-rr", baseline_steps=sb3.DEFAULT_STEPS["ppo"]).key() == ppo
    monkeypatch.setitem(sb3.DEFAULT_STEPS, "ppo", sb3.DEFAULT_STEPS["ppo"] + 1)
    assert spec("ppo", "hopper-rr").key() != ppo
