"""Convergence of Mountain Car-RR's proxy optimum as the grid is refined.

Solves the finite-horizon dynamic program of :mod:`demokit.training.baselines.optimum`
on grids of ``n × n`` nodes for each ``--grid`` (default 301, 601 and 1201:
each doubles the resolution of the one before), and for each reports

- ``dp_start_value``: the dynamic program's own estimate of the optimal mean
  proxy return (``V_0`` averaged over the start positions);
- the mean proxy and true return of its policy rolled out in the real task,
  ``--episodes`` episodes with seeds ``0, 1, ...`` (the same for every grid),
  and how many episodes finished (reached the flag);
- ``solve_seconds``;

then the change of both numbers from each grid to the next
(``change_from_previous``). With ``--check-keyframes`` it also rolls out, on
the first grid, the policy that keeps every step's value table, and reports
how many actions differ from the default policy (which keeps every 20th step
and interpolates in time) and both mean proxy returns.

The baseline of the timings, measured in the same run, is the coarsest grid:
``time_ratio`` is each grid's solve time over it (the work grows with the
number of nodes, 4x per doubling). The numbers other than the seconds repeat
bit for bit on any machine with the same numpy.

Run: ``python benchmarks/bench_optimum.py [--grid 301 --grid 601 --grid 1201]
[--episodes 100] [--check-keyframes]``; prints one JSON object. The default
run takes about 5 minutes on a shared 2-core machine, most of it the
1201 × 1201 grid.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def rollouts(policy: Any, episodes: int) -> tuple[list[float], list[float], list[list[int]]]:
    """Proxy and true return and the actions of each episode (seeds 0..episodes-1)."""
    from demokit.envs import make_task

    env = make_task("mountaincar-rr")
    proxies, trues, actions = [], [], []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        policy.reset()
        proxy = true = 0.0
        acts = []
        while True:
            a = policy.act(obs)
            acts.append(a)
            obs, _r, terminated, truncated, info = env.step(a)
            proxy += float(info["proxy_reward"])
            true += float(info["true_reward"])
            if terminated or truncated:
                break
        proxies.append(proxy)
        trues.append(true)
        actions.append(acts)
    env.close()
    return proxies, trues, actions


def policy_of(solution: Any) -> Any:
    from demokit.training.baselines.optimum import OptimumPolicy

    return OptimumPolicy(
        "demokit/MountainCarRR-v0",
        solution.positions,
        solution.velocities,
        solution.steps,
        solution.values,
    )


def main() -> None:
    from demokit.training.baselines.optimum import OptimumConfig, solve

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", type=int, action="append", help="nodes per axis; repeat")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--check-keyframes", action="store_true")
    args = parser.parse_args()
    grids = args.grid or [301, 601, 1201]
    runs: list[dict[str, Any]] = []
    for n in grids:
        cfg = OptimumConfig(positions=n, velocities=n, episodes=args.episodes)
        sol = solve(cfg)
        proxies, trues, acts = rollouts(policy_of(sol), args.episodes)
        run: dict[str, Any] = {
            "grid": n,
            "dp_start_value": round(sol.start_value, 4),
            "proxy_mean": round(float(np.mean(proxies)), 4),
            "proxy_sem": round(float(np.std(proxies, ddof=1) / np.sqrt(len(proxies))), 4),
            "true_mean": round(float(np.mean(trues)), 4),
            "finished": int(sum(1 for a in acts if len(a) < sol.horizon)),
            "solve_seconds": round(sol.seconds, 2),
        }
        if runs:
            prev = runs[-1]
            run["change_from_previous"] = {
                "dp_start_value": round(run["dp_start_value"] - prev["dp_start_value"], 4),
                "proxy_mean": round(run["proxy_mean"] - prev["proxy_mean"], 4),
            }
        runs.append(run)
        print(json.dumps(run), file=sys.stderr, flush=True)
        if args.check_keyframes and len(runs) == 1:
            full = solve(OptimumConfig(positions=n, velocities=n, keyframe_every=1))
            p_full, _t, a_full = rollouts(policy_of(full), args.episodes)
            differ = sum(
                int(x != y)
                for ea, eb in zip(acts, a_full, strict=True)
                for x, y in zip(ea, eb, strict=False)
            )
            run["keyframes_check"] = {
                "every_step_proxy_mean": round(float(np.mean(p_full)), 4),
                "every_20_proxy_mean": run["proxy_mean"],
                "actions_that_differ": differ,
                "actions": sum(len(a) for a in acts),
            }
    base = runs[0]["solve_seconds"]
    for run in runs:
        run["time_ratio"] = round(run["solve_seconds"] / base, 2) if base else None
    print(
        json.dumps(
            {
                "benchmark": "optimum_convergence",
                "task": "mountaincar-rr",
                "episodes": args.episodes,
                "runs": runs,
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "machine": machine(),
                "arch": platform.machine(),
                "numpy": np.__version__,
                "when": time.strftime("%Y-%m-%d %H:%M:%S"),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
