"""Fit time of ``demokit fit`` on Mountain Car-RR and Hopper-RR datasets of the paper's size.

Builds the datasets first (not timed): demokit's scripted demonstrators at 8
skill levels, recorded on the real tasks into an hdf5 dataset, 900 Mountain
Car-RR episodes and 3,835 Hopper-RR episodes by default (the paper's counts).
Then times :func:`demokit.training.fit.fit` for each q (loading, selection,
training with validation and early stopping, writing the policy file).

The baseline, measured in the same run, is a bare torch loop: the same
network, optimizer, batch size and learning rate (the task's fit defaults,
read from :data:`demokit.training.fit.DEFAULTS`: 4,096 and 1e-2 for Mountain
Car, 256 and 1e-3 for Hopper) and number of updates, on tensors already in
memory, with uniform sampling and no validation. ``ratio_to_bare_loop`` is
what the whole fit costs relative to that.

``update_cost`` times bare updates of the task's network at batch 256 and at
4,096, in interleaved rounds; ``ratio_4096_to_256`` is what a large batch's
update costs against a small one's (the figure docs/training.md cites).

Run: ``python benchmarks/bench_training_fit.py [--task mountaincar|hopper|both]
[--mc-episodes 900] [--hopper-episodes 3835] [--q 1 --q 0.25]``; prints one JSON
object. Targets on a 2-core machine: 900 Mountain Car episodes in at most 30 s
and 3,835 Hopper episodes in at most 3 minutes, per policy. The default run
(Mountain Car) takes under a minute; ``--task hopper`` takes about four, most
of it simulating the 3,835 episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine, spread

MC_TASK = "demokit/MountainCarRR-v0"
HOPPER_TASK = "demokit/HopperRR-v0"


def build_dataset(task: str, episodes: int, root: Path) -> tuple[Path, int]:
    """Record ``episodes`` scripted demonstrations at 8 skill levels; returns path and steps."""
    from demokit.datasets import open_dataset
    from demokit.recorder import RecordConfig, record

    path = root / f"{task.split('/')[-1]}.h5"
    skills = np.linspace(0.2, 0.9, 8)
    for k, skill in enumerate(skills):
        n = episodes // 8 + (1 if k < episodes % 8 else 0)
        config = RecordConfig(
            task=task, agent="scripted", episodes=n, seed=k * episodes, skill=float(skill), out=path
        )
        record(config)
    with open_dataset(path) as ds:
        return path, sum(e.length for e in ds.episodes)


def fit_defaults(task: str) -> dict[str, Any]:
    """The fit's defaults for the task's model family (batch size, learning rate...)."""
    from demokit.training.fit import DEFAULTS
    from demokit.training.models import family_of

    return DEFAULTS[family_of(task).name]


def bare_loop(task: str, updates: int, batch: int, n_steps: int, lr: float) -> float:
    """Seconds for ``updates`` Adam steps of the task's network on in-memory tensors."""
    import torch

    from demokit.training.models import JointMLPFamily, build_model, family_of, per_sample_loss

    torch.set_num_threads(1)
    torch.manual_seed(0)
    family = family_of(task)
    model = build_model(family.spec([20, 20]))
    d = int(family.in_dim)
    heads = (family.joints,) if isinstance(family, JointMLPFamily) else ()
    x, y = torch.randn(n_steps, d), torch.randint(0, 3, (n_steps, *heads))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for _ in range(updates):
        idx = torch.randint(0, n_steps, (batch,), generator=gen)
        loss = per_sample_loss(model(x[idx]), y[idx]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def update_cost(task: str, rounds: int = 5, updates: int = 200) -> dict[str, Any]:
    """Wall seconds per bare update at batch 256 and 4,096, interleaved rounds."""
    lr = float(fit_defaults(task)["lr"])
    bare_loop(task, 20, 4096, 100_000, lr)  # warm-up
    per: dict[int, list[float]] = {256: [], 4096: []}
    for _ in range(rounds):
        for batch in per:
            per[batch].append(bare_loop(task, updates, batch, 100_000, lr) / updates)
    return {
        "ms_per_update_256": spread([1e3 * x for x in per[256]]),
        "ms_per_update_4096": spread([1e3 * x for x in per[4096]]),
        "ratio_4096_to_256": spread([a / b for a, b in zip(per[4096], per[256], strict=True)]),
    }


def bench(task: str, episodes: int, qs: list[float], root: Path) -> dict[str, Any]:
    from demokit.training.fit import FitConfig, fit

    t0 = time.perf_counter()
    path, steps = build_dataset(task, episodes, root)
    build_s = time.perf_counter() - t0
    defaults = fit_defaults(task)
    batch, lr = int(defaults["batch_size"]), float(defaults["lr"])
    rows = []
    for q in qs:
        t1 = time.perf_counter()
        [out] = fit(FitConfig(path, qs=[q], out=root / "policies", progress=False))
        fit_s = time.perf_counter() - t1
        bare_s = bare_loop(task, out.loop.steps, batch, max(1, int(steps * q)), lr)
        rows.append(
            {
                "q": q,
                "fit_seconds": round(fit_s, 2),
                "updates": out.loop.steps,
                "stopped_early": out.loop.stopped_early,
                "kept_episodes": out.selection.kept,
                "best_val_loss": round(out.loop.best_val_loss, 4),
                "bare_loop_seconds": round(bare_s, 2),
                "ratio_to_bare_loop": round(fit_s / bare_s, 2) if bare_s > 0 else None,
            }
        )
    return {
        "task": task,
        "episodes": episodes,
        "steps": steps,
        "build_seconds": round(build_s, 1),
        "bare_loop": {"batch_size": batch, "lr": lr},
        "fits": rows,
        "update_cost": update_cost(task),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=["mountaincar", "hopper", "both"], default="mountaincar")
    ap.add_argument("--mc-episodes", type=int, default=900)
    ap.add_argument("--hopper-episodes", type=int, default=3835)
    ap.add_argument("--q", type=float, action="append", default=None)
    args = ap.parse_args()
    qs = args.q or [1.0, 0.25]
    out: dict[str, Any] = {
        "benchmark": "training_fit",
        "machine": machine(),
        "results": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        if args.task in ("mountaincar", "both"):
            out["results"].append(bench(MC_TASK, args.mc_episodes, qs, Path(tmp)))
        if args.task in ("hopper", "both"):
            out["results"].append(bench(HOPPER_TASK, args.hopper_episodes, qs, Path(tmp)))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
