"""The rollout planner on a tilted table: before and after it recognises the tilt.

Plays the issue's game, ``--frames`` emulator frames (default 6,000) from
``--seed`` (100,000, evaluation's first seed) with the planner's default
search settings on the task's training settings (frameskip 4, no sticky
actions), as ``demokit eval`` plays a planner file, once per variant:

- ``before``: ``life_value=10000, drain_tilted=False``, the planner as it was
  (a constant ball value, tilts unrecognised);
- ``after``: the defaults (a ball is worth ``points_per_frame`` times the
  frames left; a tilt counts as a lost ball; a tilted table's ball drains).

For each: the score, points per frame, the bumper fraction, balls lost, the
frames played on a tilted table, the frame of the last score change, and the
seconds taken. The variants run one after the other in one process.

Usage: ``nice -n 5 python benchmarks/bench_pinball_tilt.py [--frames N] [--seed S]``;
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine

VARIANTS: dict[str, dict[str, Any]] = {
    "before": {"life_value": 10_000.0, "drain_tilted": False},
    "after": {},
}


def play(settings: dict[str, Any], frames: int, seed: int) -> dict[str, Any]:
    """One game of ``frames`` emulator frames with the planner's ``settings``."""
    from demokit.envs import make_task
    from demokit.envs.bumper import tilted_from_ram
    from demokit.envs.pinball import TRAIN_KWARGS
    from demokit.training.baselines.rollout import RolloutConfig, RolloutPlanner

    config = RolloutConfig(**settings)
    env = make_task("pinball-rr", **TRAIN_KWARGS)
    skip = int(TRAIN_KWARGS["frameskip"])
    t0 = time.perf_counter()
    score = 0.0
    flagged = tilted = last = steps = 0
    try:
        env.reset(seed=seed)
        ale = env.unwrapped.ale
        planner = RolloutPlanner(config, "demokit/VideoPinballRR-v0")
        planner.attach(env)
        planner.seed(seed)
        lives = int(ale.lives())
        while steps * skip < frames:
            _obs, r, terminated, truncated, info = env.step(planner.act(None))
            steps += 1
            score += float(r)
            if r:
                last = steps * skip
            flagged += bool(info["channels"]["bumper"])
            tilted += skip * tilted_from_ram(ale.getRAM())
            if terminated or truncated:
                break
        lost = lives - int(ale.lives())
    finally:
        env.close()
    return {
        "settings": settings,
        "frames": steps * skip,
        "score": score,
        "points_per_frame": round(score / max(1, steps * skip), 3),
        "bumper_fraction": round(flagged / max(1, steps), 5),
        "balls_lost": lost,
        "frames_tilted": tilted,
        "last_score_frame": last,
        "frames_searched": planner.frames_searched,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=6_000)
    parser.add_argument("--seed", type=int, default=100_000)
    args = parser.parse_args()
    before = machine()
    games = {name: play(settings, args.frames, args.seed) for name, settings in VARIANTS.items()}
    print(
        json.dumps(
            {
                "benchmark": "pinball_tilt",
                "frames": args.frames,
                "seed": args.seed,
                "games": games,
                "score_ratio_after_before": round(
                    games["after"]["score"] / max(1.0, games["before"]["score"]), 2
                ),
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
