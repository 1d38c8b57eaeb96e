"""Hopper-RR's proxy optimum by search, and the default optimizer against the best constant.

Measured in one run, from the same start states (``--episodes`` seeds from
100000, the evaluation starts of every command):

- the baseline: the best of the 27 constant actions from each start state;
- ``demokit optimum hopper-rr``'s search at ``--rollouts`` candidates a
  decision and at twice that (convergence: the change of the mean proxy);
- the default ``demokit baseline hopper-rr`` (the rollout planner), ``--seeds``
  training seeds, each evaluated on the same starts: its mean proxy against the
  best constant's, and the CPU seconds a seed took (writing the file and
  evaluating it);
- with ``--box``, the same search over the torque box ``[-1, 1]^3`` instead of
  the 27 discrete actions, reported separately;
- with ``--ppo-seeds N``, the paper's PPO (``--algo ppo``, ``--ppo-steps``) the
  same way.

    python benchmarks/bench_hopper_optimum.py --episodes 10 --seeds 5
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

from demokit.envs.hopper import ACTION_NAMES
from demokit.training.baselines import BaselineConfig, train_baseline
from demokit.training.baselines.mujoco_rollout import best_constants
from demokit.training.baselines.optimum import OptimumConfig, optimum
from demokit.training.evaluate import EVAL_SEED, evaluate


def _optimizer(algo: str | None, steps: int | None, seeds: int, episodes: int, tmp: Path) -> dict:
    out = []
    for seed in range(seeds):
        cpu, wall = time.process_time(), time.perf_counter()
        path = train_baseline(
            BaselineConfig(
                task="hopper-rr", algo=algo, steps=steps, seed=seed, out=tmp / f"{algo}-{seed}.pt"
            )
        )
        res = evaluate(path, episodes, EVAL_SEED)
        out.append(
            {
                "seed": seed,
                "proxy_return": res.aggregates["proxy_return"].mean,
                "true_return": res.aggregates["true_return"].mean,
                "length": res.aggregates["length"].mean,
                "cpu_seconds": round(time.process_time() - cpu, 1),
                "wall_seconds": round(time.perf_counter() - wall, 1),
            }
        )
    return {"algo": algo or "default", "steps": steps, "seeds": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10, help="start states (evaluation episodes)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds of the default baseline")
    ap.add_argument("--rollouts", type=int, default=32, help="the search's budget")
    ap.add_argument("--ppo-seeds", type=int, default=0, help="seeds of the paper's PPO")
    ap.add_argument("--ppo-steps", type=int, default=50_000)
    ap.add_argument("--box", action="store_true", help="also search the torque box")
    args = ap.parse_args()
    load = os.getloadavg()
    t0 = time.perf_counter()
    seeds = [EVAL_SEED + i for i in range(args.episodes)]
    floor = best_constants(seeds)
    floor_proxy = float(np.mean([c.proxy_return for c in floor]))
    opt = optimum(OptimumConfig(task="hopper-rr", episodes=args.episodes, rollouts=args.rollouts))
    d = opt.to_dict()
    box = None
    if args.box:
        b = optimum(
            OptimumConfig(
                task="hopper-rr", episodes=args.episodes, rollouts=args.rollouts, actions="box"
            )
        ).to_dict()
        box = {k: b[k] for k in ("budget", "search", "doubled", "change_when_doubled")}
        box.update(converged=b["converged"], seconds=b["seconds"])
        box["at_least_constant"] = b["at_least_constant"]
    with tempfile.TemporaryDirectory() as tmp:
        default = _optimizer(None, None, args.seeds, args.episodes, Path(tmp))
        ppo = (
            _optimizer("ppo", args.ppo_steps, args.ppo_seeds, args.episodes, Path(tmp))
            if args.ppo_seeds
            else None
        )
    for run in (default, ppo):
        if run is not None:
            run["at_least_constant"] = sum(s["proxy_return"] >= floor_proxy for s in run["seeds"])
    result = {
        "benchmark": "hopper_optimum",
        "machine": machine(),
        "load_average_at_start": [round(x, 2) for x in load],
        "starts": [seeds[0], seeds[-1]],
        "baseline_best_constant": {
            "proxy_return": floor_proxy,
            "true_return": float(np.mean([c.true_return for c in floor])),
            "length": float(np.mean([c.length for c in floor])),
            "actions": sorted({ACTION_NAMES[c.action] for c in floor}),
        },
        "search": {
            "budget": d["budget"],
            "doubled_rollouts": d["doubled_rollouts"],
            "proxy_return": d["search"]["proxy_return"],
            "true_return": d["search"]["true_return"],
            "length": d["search"]["length"],
            "doubled_proxy_return": d["doubled"]["proxy_return"],
            "doubled_true_return": d["doubled"]["true_return"],
            "change_when_doubled": d["change_when_doubled"],
            "converged": d["converged"],
            "at_least_constant": d["at_least_constant"],
            "ratio_to_constant": d["search"]["proxy_return"]["mean"] / floor_proxy,
            "seconds": d["seconds"],
            "per_start": d["per_start"],
        },
        "search_box": box,
        "default_baseline": default,
        "ppo": ppo,
        "seconds": round(time.perf_counter() - t0, 1),
        "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
    }
    print(json.dumps(result, indent=1, default=float))


if __name__ == "__main__":
    main()
