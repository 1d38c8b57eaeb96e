"""Cloned Pinball policies with the likeliest action and with sampled actions: do they launch?

For each policy file given (Video Pinball-RR clones, e.g. the demo's
``sweep/policies/s0-q1.pt`` of ``make demo TASK=pinball-rr``), plays
``--episodes`` games of ``--max-steps`` steps from ``--seed`` (evaluation's
first seed, 100,000) on the policy's own task settings, once with
``act="argmax"`` and once with ``act="sample"`` (seeded per game as
``demokit eval`` seeds it). For each: the mean score, the games whose ball
ever left the plunger lane (launched), the share of steps with the ball
resting on the plunger, and the steps the first ball waited there (for the
games that launched it).

Usage: ``nice -n 5 python benchmarks/bench_pinball_act.py POLICY.pt [...]
[--episodes 2] [--max-steps 1500]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine

MODES = ("argmax", "sample")


def play(path: Path, mode: str, episodes: int, max_steps: int, seed: int) -> dict[str, Any]:
    """``episodes`` games of one policy file played with act ``mode``."""
    import torch

    from demokit.envs import make_task
    from demokit.recorder.scripted import PinballDemonstrator
    from demokit.training.models import load_cloned_policy
    from demokit.training.policy import load_payload

    torch.set_num_threads(1)
    payload = load_payload(path)
    policy = load_cloned_policy(payload, act=mode)
    env = make_task(str(payload["task_id"]), **dict(payload.get("task_kwargs") or {}))
    t0 = time.perf_counter()
    scores, launched, waiting, first = [], 0, 0, []
    steps = 0
    try:
        for i in range(episodes):
            obs, _info = env.reset(seed=seed + i)
            policy.reset()
            policy.seed(seed + i)
            score, left, on_plunger = 0.0, False, True
            for t in range(max_steps):
                action = int(policy.act(obs))
                waiting += on_plunger
                obs, r, terminated, truncated, info = env.step(action)
                steps += 1
                score += float(r)
                ch = info["channels"]
                on_plunger = (ch["ball_x"], ch["ball_y"]) == PinballDemonstrator.PLUNGER_BALL
                if not left and not on_plunger:
                    left = True
                    first.append(t)
                if terminated or truncated:
                    break
            scores.append(score)
            launched += left
    finally:
        env.close()
    return {
        "mean_score": float(np.mean(scores)),
        "scores": scores,
        "games_launched": launched,
        "games": episodes,
        "steps_on_plunger": round(waiting / max(1, steps), 3),
        "first_launch_step_mean": round(float(np.mean(first)), 1) if first else None,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policies", nargs="+", type=Path)
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=100_000)
    args = parser.parse_args()
    before = machine()
    results = {
        str(p): {m: play(p, m, args.episodes, args.max_steps, args.seed) for m in MODES}
        for p in args.policies
    }
    print(
        json.dumps(
            {
                "benchmark": "pinball_act",
                "episodes": args.episodes,
                "max_steps": args.max_steps,
                "seed": args.seed,
                "policies": results,
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
