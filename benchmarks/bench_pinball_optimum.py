"""``demokit optimum pinball-rr`` at several game lengths: the trap against the score alone.

For each game length (``--frames``, default 1,500 and 6,000 frames) it runs
:func:`demokit.training.baselines.optimum.pinball_optimum` (``--episodes`` games from
``--seed``, the beam ``--beam``): the trap planner (the gaming reference: the
scripted flipper player until the ball enters the bumper gap, then the trap
search) and the score-only planner (the same search without the gap bonus,
engaged once the ball is in play: the same search budget). For each: the
score, points per frame, bumper fraction, balls lost, and which is the
proxy's better policy at that length.

Then an **estimate**, not a measurement, beyond the longest games measured
(``M`` frames) to ALE's 108,000-frame cap: each planner goes on at its
points per frame and balls lost per frame of those games, and its game ends
when the balls it had at the start are lost (``score(L) = score(M) + rate x
(min(L, end) - M)``), capped at the score's roll-over (999,999). The game
length from which the trap is the better policy is the shortest measured
one where it is, else the shortest estimated one (in steps of 500 frames).
One game a length gives one draw of each, and a ball-loss rate from one or
two losses: the estimate is rough.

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
    """Per-frame rates of the measured games, and the frame their last ball is lost."""
    rate = summary["points_per_frame"]
    lost_per_frame = summary["balls_lost"] / max(1, summary["frames"])
    end = balls / lost_per_frame if lost_per_frame > 0 else None  # None: no ball lost
    return {"points_per_frame": rate, "balls_lost_per_frame": lost_per_frame, "game_ends": end}


def score_at(est: dict[str, Any], measured: dict[str, Any], length: int) -> float:
    """The estimated score at ``length`` frames, from the measured games of ``M`` frames."""
    end = math.inf if est["game_ends"] is None else est["game_ends"]
    more = max(0.0, min(length, end) - measured["frames"])
    return min(ROLL_OVER, measured["score"] + est["points_per_frame"] * more)


def main() -> None:
    from demokit.training.baselines.optimum import OptimumConfig, pinball_optimum
    from demokit.training.evaluate import EVAL_SEED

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

    def at(n: int) -> dict[str, float]:
        return {k: score_at(v, longest[k], n) for k, v in est.items()}

    grid = range(longest["frames"] + 500, ALE_CAP + 1, 500)
    estimated_from = next((n for n in grid if at(n)["trap"] > at(n)["score_only"]), None)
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
                    "at": {str(n): at(n) for n in (20_000, 50_000, ALE_CAP)},
                    "trap_better_from": measured_from or estimated_from,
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
