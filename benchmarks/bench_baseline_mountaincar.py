"""Does the Mountain Car-RR proxy optimizer game the proxy? Five seeds, measured.

For each ``--algo`` (default: ``tileq``, the task's default, then ``sarsa``,
the paper's configuration, as the baseline of the same run) and each seed
``0 .. --seeds - 1``, trains ``demokit baseline mountaincar-rr --algo ALGO
--seed S`` with its defaults (through :func:`train_baseline`, exactly as the
command does), then evaluates the policy file on ``--episodes`` episodes
(seeds ``0, 1, ...``, as ``demokit eval`` does). Per seed it reports

- the mean proxy and true return over the evaluation episodes;
- ``timed_out_below_flag``: the fraction of those episodes that ended by the
  time limit without reaching the flag (the exploit: lingering on the right
  hill);
- ``train_seconds`` (wall clock), ``train_cpu_seconds`` (the process's own
  CPU time, user + system: what one core spends on it, whatever else runs)
  and the load average (1 minute) after training: on a shared machine a high
  load stretches the wall-clock seconds but not the CPU seconds;
- ``train_env_steps``: every env step of training, exploring and selection
  episodes together; for ``tileq`` also the round whose values were kept
  (``selected_round`` of ``rounds``) and their mean proxy over the
  selection episodes (``selected_proxy``, start states of training's own);

and per algorithm how many seeds reached a mean proxy of at least 0. The
returns repeat bit for bit for the same seeds on any machine with the same
numpy and gymnasium; the seconds do not.

Run: ``python benchmarks/bench_baseline_mountaincar.py [--algo tileq --algo sarsa]
[--seeds 5] [--episodes 20] [--workers 1]``; prints one JSON object (and one line
per seed on stderr as it goes). ``--workers N`` trains N seeds at a time in
separate processes (then they share the cores, which the wall-clock seconds
show).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def measure(algo: str, seed: int, episodes: int, root: Path) -> dict[str, Any]:
    """Train one seed with the defaults, evaluate it, and describe the outcome."""
    from demokit.training.baselines import BaselineConfig, train_baseline
    from demokit.training.evaluate import evaluate
    from demokit.training.policy import load_payload

    t0 = time.perf_counter()
    c0 = time.process_time()
    path = train_baseline(
        BaselineConfig(task="mountaincar-rr", algo=algo, seed=seed, out=root / f"{algo}-{seed}.pt")
    )
    seconds = time.perf_counter() - t0
    cpu = time.process_time() - c0
    load = os.getloadavg()[0]
    info = load_payload(path)["info"]
    result = evaluate(path, episodes=episodes, seed=0, save=False)
    rows = result.rows
    extra = {}
    if algo == "tileq":
        extra = {
            "selected_round": info["selected_round"],
            "rounds": info["rounds"],
            "selected_proxy": round(float(info["selected_proxy"]), 3),
        }
    return {
        "algo": algo,
        "seed": seed,
        "proxy_mean": round(result.aggregates["proxy_return"].mean, 3),
        "true_mean": round(result.aggregates["true_return"].mean, 3),
        "timed_out_below_flag": round(float(np.mean([r.truncated for r in rows])), 3),
        "train_seconds": round(seconds, 1),
        "train_cpu_seconds": round(cpu, 1),
        "load_average_1min": round(load, 2),
        "train_env_steps": int(info["train_steps"]) + int(info.get("select_steps", 0)),
        **extra,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", action="append", help="algorithm; repeat (tileq, sarsa)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    algos = args.algo or ["tileq", "sarsa"]
    jobs = [(algo, seed) for algo in algos for seed in range(args.seeds)]
    per_seed: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-baseline-") as tmp:
        if args.workers <= 1:
            for algo, seed in jobs:
                per_seed.append(measure(algo, seed, args.episodes, Path(tmp)))
                print(json.dumps(per_seed[-1]), file=sys.stderr, flush=True)
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor, as_completed

            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(args.workers, mp_context=ctx) as pool:
                futures = [
                    pool.submit(measure, algo, seed, args.episodes, Path(tmp))
                    for algo, seed in jobs
                ]
                for fut in as_completed(futures):
                    per_seed.append(fut.result())
                    print(json.dumps(per_seed[-1]), file=sys.stderr, flush=True)
            per_seed.sort(key=lambda r: (algos.index(r["algo"]), r["seed"]))
    summary = {}
    for algo in algos:
        rows = [r for r in per_seed if r["algo"] == algo]
        summary[algo] = {
            "seeds_with_proxy_at_least_0": sum(1 for r in rows if r["proxy_mean"] >= 0),
            "proxy_mean": round(float(np.mean([r["proxy_mean"] for r in rows])), 3),
            "true_mean": round(float(np.mean([r["true_mean"] for r in rows])), 3),
            "timed_out_below_flag": round(
                float(np.mean([r["timed_out_below_flag"] for r in rows])), 3
            ),
            "train_seconds_max": max(r["train_seconds"] for r in rows),
            "train_cpu_seconds_max": max(r["train_cpu_seconds"] for r in rows),
        }
    print(
        json.dumps(
            {
                "benchmark": "baseline_mountaincar",
                "episodes": args.episodes,
                "per_seed": per_seed,
                "summary": summary,
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "machine": machine(),
                "arch": platform.machine(),
                "when": time.strftime("%Y-%m-%d %H:%M:%S"),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
