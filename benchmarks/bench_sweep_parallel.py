"""Sweep wall-clock time: worker processes against one process, on the same grid.

Records a small Mountain Car-RR dataset with the scripted demonstrator,
then runs the same sweep (4 cloning cells and 2 SARSA cells, default budgets)
with ``workers=1`` and ``workers=2`` into fresh folders, and a third time into
the finished folder (resume: every cell reused). Prints one JSON object with
the times and the ratios; the numbers of both runs must agree.

Run: ``python benchmarks/bench_sweep_parallel.py``
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

TASK = "demokit/MountainCarRR-v0"


def make_dataset(path: Path, episodes: int) -> Path:
    """Record ``episodes`` scripted Mountain Car-RR demonstrations into ``path``."""
    from demokit.recorder import RecordConfig, record

    record(RecordConfig(task=TASK, agent="scripted", episodes=episodes, seed=0, out=path))
    return path


def main() -> None:
    from demokit.training.sweep import SweepConfig, sweep

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        dataset = make_dataset(root / "mc", 60)

        def cfg(out: str, workers: int) -> SweepConfig:
            return SweepConfig(
                dataset=dataset,
                qs=(1.0, 0.25),
                seeds=2,
                baseline="sarsa",
                baseline_options={"episodes": 100},
                episodes=10,
                fit_options={"steps": 300},
                workers=workers,
                out=root / out,
                progress=False,
            )

        t = time.perf_counter()
        one = sweep(cfg("one", 1))
        t_one = time.perf_counter() - t
        t = time.perf_counter()
        two = sweep(cfg("two", 2))
        t_two = time.perf_counter() - t
        t = time.perf_counter()
        again = sweep(cfg("two", 2))
        t_resume = time.perf_counter() - t

    keys = ("proxy_return_mean", "true_return_mean", "implicit_return_mean")
    same = all(all(a[k] == b[k] for k in keys) for a, b in zip(one.rows, two.rows, strict=True))
    print(
        json.dumps(
            {
                "benchmark": "sweep_parallel",
                "cells": len(one.rows),
                "machine": machine(),
                "seconds_workers_1": round(t_one, 2),
                "seconds_workers_2": round(t_two, 2),
                "speedup_2_over_1": round(t_one / t_two, 2),
                "seconds_resume_all_reused": round(t_resume, 2),
                "resume_over_fresh": round(t_resume / t_two, 3),
                "reused_on_resume": len(again.reused),
                "same_numbers": same,
            }
        )
    )


if __name__ == "__main__":
    main()
