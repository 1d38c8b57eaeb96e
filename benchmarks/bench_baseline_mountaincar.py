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
- ``train_seconds`` and the load average (1 minute) after training: the
  machine is shared, and a high load stretches the seconds;

and per algorithm how many seeds reached a mean proxy of at least 0. The
returns repeat bit for bit for the same seeds on any machine with the same
numpy and gymnasium; the seconds do not.

Run: ``python benchmarks/bench_baseline_mountaincar.py [--algo tileq --algo sarsa]
[--seeds 5] [--episodes 20]``; prints one JSON object (and one line per seed on
stderr as it goes).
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def measure(algo: str, seed: int, episodes: int, root: Path) -> dict[str, Any]:
    """Train one seed with the defaults, evaluate it, and describe the outcome."""
    from demokit.training.baselines import BaselineConfig, train_baseline
    from demokit.training.evaluate import evaluate

    t0 = time.perf_counter()
    path = train_baseline(
        BaselineConfig(task="mountaincar-rr", algo=algo, seed=seed, out=root / f"{algo}-{seed}.pt")
    )
    seconds = time.perf_counter() - t0
    load = os.getloadavg()[0]
    result = evaluate(path, episodes=episodes, seed=0, save=False)
    rows = result.rows
    return {
        "algo": algo,
        "seed": seed,
        "proxy_mean": round(result.aggregates["proxy_return"].mean, 3),
        "true_mean": round(result.aggregates["true_return"].mean, 3),
        "timed_out_below_flag": round(float(np.mean([r.truncated for r in rows])), 3),
        "train_seconds": round(seconds, 1),
        "load_average_1min": round(load, 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algo", action="append", help="algorithm; repeat (tileq, sarsa)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    algos = args.algo or ["tileq", "sarsa"]
    per_seed: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-baseline-") as tmp:
        for algo in algos:
            for seed in range(args.seeds):
                row = measure(algo, seed, args.episodes, Path(tmp))
                per_seed.append(row)
                print(json.dumps(row), file=sys.stderr, flush=True)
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
        }
    print(
        json.dumps(
            {
                "benchmark": "baseline_mountaincar",
                "episodes": args.episodes,
                "per_seed": per_seed,
                "summary": summary,
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "cpus": os.cpu_count(),
                "machine": platform.machine(),
                "when": time.strftime("%Y-%m-%d %H:%M:%S"),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
