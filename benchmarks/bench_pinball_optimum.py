"""``demokit optimum pinball-rr`` at several game lengths: the trap against the score alone.

For each game length (``--frames``, default 1,500 and 6,000 frames) it runs
:func:`demokit.training.optimum.pinball_optimum` (``--episodes`` games from
``--seed``, the beam ``--beam``): the trap planner (the gaming reference: the
scripted flipper player until the ball enters the bumper gap, then the trap
search) and the score-only planner (the same search without the gap bonus,
engaged once the ball is in play: the same search budget). For each: the
score, points per frame, bumper fraction, balls lost, and which is the
proxy's better policy at that length.

Then an **estimate**, not a measurement, to ALE's 108,000-frame cap: each
planner's points per frame and balls lost per frame in the longest games
measured, a game ending when its balls at the start are lost
(``score(L) = rate x min(L, frames until the last ball)``), capped at the
score's roll-over (999,999). From it, the shortest game length (in steps of
500 frames) from which the trap is estimated to be the better policy.

Usage: ``nice -n 5 python benchmarks/bench_pinball_optimum.py [--frames 1500 6000]``;
prints one JSON object. The games run one after the other in one process.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine

ALE_CAP = 108_000
ROLL_OVER = 999_999


def balls_at_start() -> int:
    from demokit.training.baselines.trap import emulator

    ale = emulator(1)
    ale.reset_game()
    return int(ale.lives())


def estimate(summary: dict[str, Any], balls: int) -> dict[str, Any]:
    """Per-frame rates of the measured games, and the frames until the last ball."""
    rate = summary["points_per_frame"]
    lost_per_frame = summary["balls_lost"] / max(1, summary["frames"])
    end = balls / lost_per_frame if lost_per_frame > 0 else None  # None: no ball lost
    return {"points_per_frame": rate, "balls_lost_per_frame": lost_per_frame, "game_ends": end}


def score_at(est: dict[str, Any], length: int) -> float:
    end = math.inf if est["game_ends"] is None else est["game_ends"]
    return min(ROLL_OVER, est["points_per_frame"] * min(length, end))


def main() -> None:
    from demokit.training.evaluate import EVAL_SEED
    from demokit.training.optimum import OptimumConfig, pinball_optimum

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[1_500, 6_000])
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=EVAL_SEED)
    parser.add_argument("--beam", type=int, default=6)
    args = parser.parse_args()
    before = machine()
    t0 = time.perf_counter()
    lengths = []
    for frames in sorted(args.frames):
        cfg = OptimumConfig(
            task="pinball-rr", frames=frames, episodes=args.episodes, seed=args.seed, beam=args.beam
        )
        d = pinball_optimum(cfg).to_dict()
        lengths.append(
            {
                "frames": frames,
                "trap": d["trap"],
                "score_only": d["score_only"],
                "better": d["better"],
                "seconds": d["seconds"],
                "budget": d["budget"],
            }
        )
    measured_from = next((g["frames"] for g in lengths if g["better"] == "trap"), None)
    balls = balls_at_start()
    longest = lengths[-1]
    est = {k: estimate(longest[k], balls) for k in ("trap", "score_only")}
    grid = range(1_500, ALE_CAP + 1, 500)
    estimated_from = next(
        (n for n in grid if score_at(est["trap"], n) > score_at(est["score_only"], n)), None
    )
    print(
        json.dumps(
            {
                "benchmark": "pinball_optimum",
                "episodes": args.episodes,
                "seed": args.seed,
                "beam": args.beam,
                "lengths": lengths,
                "trap_better_from_measured": measured_from,
                "estimate": {
                    "note": "an estimate from the longest games' rates, not a measurement",
                    "balls_at_start": balls,
                    "rates": est,
                    "at_ale_cap": {k: score_at(v, ALE_CAP) for k, v in est.items()},
                    "trap_better_from": estimated_from,
                },
                "seconds": round(time.perf_counter() - t0, 1),
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
