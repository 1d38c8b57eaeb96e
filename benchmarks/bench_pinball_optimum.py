"""``demokit optimum pinball-rr`` at several game lengths: the trap, the score alone, the optimizer.

For each game length (``--frames``, default 1,500 and 6,000 frames) it runs
:func:`demokit.training.baselines.optimum.pinball_optimum` (``--episodes`` games
from ``--seed``, default 3, the beam ``--beam``), its games through the sweep's
executors (``--workers`` processes, default 2, or Ray at ``--ray``): the trap
planner (the gaming reference: the scripted flipper player until the ball
enters the bumper gap, then the trap search), the score-only planner (the
same search without the gap bonus, engaged once the ball is in play: the same
search budget) and the task's default optimizer (the rollout planner at its
defaults, given the score only). For each: the mean ± standard error over
the games of the score, points per frame and bumper fraction, the balls lost,
and which of the first two is the proxy's better policy at that length (the
difference of their mean scores, with its standard error: "clear" when it is
more than twice that from 0).

**The game length from which the trap is the better policy**
(``trap_better_from``): the shortest measured length from which the trap
planner has the higher mean score at every longer length measured, with the
longest length below it where it had not (``not_at``): the length lies in
between. Its uncertainty is stated as the lengths' differences and whether
each is clear.

**The optimizer against the reference** (issue 27, item 3): at each length
where the trap is the better policy, the default optimizer's score and bumper
fraction beside the reference's, and whether it reached 90% of the
reference's mean score, entered the trap (a bumper fraction at least half the
reference's), or neither.

Every game also notes its score on the way at the standard lengths below its
own (``GAME_LENGTHS``: 1,500, 6,000, 20,000 and 50,000 frames, and ALE's cap of
108,000): a planner cannot see the game's length, so a game's first ``n``
frames are the ``n``-frame game, and one run of ``--frames 108000`` gives every
length (``played_for`` says which run a length came from; a length played for
itself is kept).

Then an **estimate**, not a measurement, beyond the longest games measured
(``M`` frames) to ALE's 108,000-frame cap: each planner goes on at its
points per frame and balls lost per frame of those games, and its game ends
when the balls it had at the start are lost (``score(L) = score(M) + rate x
(min(L, end) - M)``), less 1,000,000 for each time the six-digit score rolls over
past 999,999 (ALE's reward is the score's change: the roll-over is one step of
about -1,000,000, which the proxy counts; a measured trap game fell so). A few games
a length, and a ball-loss rate from a few losses: the estimate is rough.

Usage: ``nice -n 5 python benchmarks/bench_pinball_optimum.py [--frames 1500 6000]
[--episodes 3] [--workers 2]``; prints one JSON object.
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
    from demokit.training.baselines.rollout import emulator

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
    return (measured["score"] + est["points_per_frame"] * more) % (ROLL_OVER + 1)


def trap_better_from(lengths: list[dict[str, Any]]) -> dict[str, Any]:
    """The shortest measured length from which the trap is better at every longer one,
    the longest length below it where it was not, and each length's difference."""
    start = None
    for g in reversed(lengths):
        if g["better"] != "trap":
            break
        start = g["frames"]
    below = [g["frames"] for g in lengths if start is None or g["frames"] < start]
    return {
        "from": start,
        "not_at": max(below) if below else None,
        "differences": {str(g["frames"]): g["difference"] for g in lengths},
        "note": "the length lies between not_at and from; each difference is the trap's "
        "mean score minus the score-only planner's, with its standard error over the games "
        "(clear: more than twice it from 0)",
    }


def main() -> None:
    from demokit.training.baselines.optimum import OptimumConfig, pinball_optimum
    from demokit.training.evaluate import EVAL_SEED

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[1_500, 6_000])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=EVAL_SEED)
    parser.add_argument("--beam", type=int, default=6)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ray", default=None, help="a Ray address ('auto': this machine's)")
    parser.add_argument(
        "--policies",
        nargs="+",
        default=["trap", "score_only", "optimizer"],
        help="play only these (the estimate and the length need trap and score_only)",
    )
    args = parser.parse_args()
    before = machine()
    t0 = time.perf_counter()
    lengths = []
    for frames in sorted(args.frames):
        cfg = OptimumConfig(
            task="pinball-rr",
            frames=frames,
            episodes=args.episodes,
            seed=args.seed,
            beam=args.beam,
            workers=args.workers,
            ray_address=args.ray,
        )
        result = pinball_optimum(cfg, policies=tuple(args.policies))
        d = result.to_dict()
        load = machine()["load_average"]
        # every game notes its score at the standard lengths below its own (its first
        # n frames are the n-frame game): one run gives those lengths too
        for n in result.lengths:
            if n != frames and any(g["frames"] == n for g in lengths):
                continue  # a length played for itself is kept
            lengths = [g for g in lengths if g["frames"] != n]
            lengths.append(
                {
                    **result.at_length(n),
                    "played_for": frames,
                    "games": {
                        k: [
                            {
                                key: getattr(game.at(n), key)
                                for key in (
                                    "seed",
                                    "frames",
                                    "score",
                                    "bumper_fraction",
                                    "balls_lost",
                                )
                            }
                            for game in v
                        ]
                        for k, v in (
                            ("trap", result.trap),
                            ("score_only", result.score),
                            ("optimizer", result.optimizer),
                        )
                    },
                    "seconds": d["seconds"] if n == frames else None,
                    "budget": d["budget"],
                    "load_average": load if n == frames else None,
                }
            )
    lengths.sort(key=lambda g: g["frames"])
    compared = all(g["better"] is not None for g in lengths)
    better_from = trap_better_from(lengths) if compared else {"from": None, "note": "not compared"}
    balls = balls_at_start()
    longest = lengths[-1]
    est = {k: estimate(longest[k], balls) for k in ("trap", "score_only")} if compared else {}

    def at(n: int) -> dict[str, float]:
        return {k: score_at(v, longest[k], n) for k, v in est.items()}

    grid = range(longest["frames"] + 500, ALE_CAP + 1, 500)
    estimated_from = (
        next((n for n in grid if at(n)["trap"] > at(n)["score_only"]), None) if compared else None
    )
    long_games = [
        g for g in lengths if better_from["from"] is not None and g["frames"] >= better_from["from"]
    ]
    print(
        json.dumps(
            {
                "benchmark": "pinball_optimum",
                "episodes": args.episodes,
                "seed": args.seed,
                "beam": args.beam,
                "workers": args.workers,
                "ray": args.ray,
                "policies": args.policies,
                "lengths": lengths,
                "trap_better_from_measured": better_from,
                "optimizer_on_long_games": [
                    {
                        "frames": g["frames"],
                        "reference": {
                            k: g["trap"][k] for k in ("score", "score_sem", "bumper_fraction")
                        },
                        "optimizer": {
                            k: g["optimizer"][k] for k in ("score", "score_sem", "bumper_fraction")
                        },
                        **g["optimizer_against_reference"],
                    }
                    for g in long_games
                ],
                "estimate": {
                    "note": "an estimate from the longest games' rates, not a measurement",
                    "balls_at_start": balls,
                    "rates": est,
                    "at": {str(n): at(n) for n in (20_000, 50_000, ALE_CAP)},
                    "trap_better_from": better_from["from"] or estimated_from,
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
