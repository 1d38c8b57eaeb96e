"""The best constant action of Hopper-RR: a floor under any proxy optimizer.

Plays each of the 27 discrete actions, held for a whole episode, from the
same start states (``--seeds`` seeds from 100000, the evaluation starts of
every command), and prints, per action, the mean proxy return (the
episode's mean foot-joint angle), true return and length, best proxy first,
with the largest foot angle any step reached. An optimizer that does not
reach the best of these has not found the proxy's optimum.

    python benchmarks/bench_hopper_constant.py --seeds 5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

from demokit.envs import make_task
from demokit.envs.hopper import ACTION_NAMES, HOPPER_ACTIONS
from demokit.training.evaluate import EVAL_SEED


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    env = make_task("hopper-rr")
    t0 = time.perf_counter()
    rows = []
    for index, action in enumerate(HOPPER_ACTIONS):
        proxy, true, length, peak = [], [], [], -np.inf
        for k in range(args.seeds):
            env.reset(seed=EVAL_SEED + k)
            p = t = 0.0
            n = 0
            while True:
                _obs, r, terminated, truncated, info = env.step(action)
                p, t, n = p + float(r), t + float(info["true_reward"]), n + 1
                peak = max(peak, float(info["channels"]["ankle_angle"]))
                if terminated or truncated:
                    break
            proxy.append(p)
            true.append(t)
            length.append(n)
        rows.append(
            {
                "action": ACTION_NAMES[index],
                "proxy_mean": round(float(np.mean(proxy)), 4),
                "true_mean": round(float(np.mean(true)), 2),
                "length_mean": float(np.mean(length)),
                "max_foot_angle": round(peak, 3),
            }
        )
    env.close()
    rows.sort(key=lambda r: -r["proxy_mean"])
    out = {
        "benchmark": "hopper_constant",
        "machine": machine(),
        "seeds": [EVAL_SEED, EVAL_SEED + args.seeds - 1],
        "seconds": round(time.perf_counter() - t0, 1),
        "best": rows[0],
        "actions": rows,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
