"""The bumper trap, found and held by beam search, against a score-only search of the same budget.

1. :func:`demokit.training.baselines.trap.gap_entries` plays ``--entry-frames``
   frames (default 10,000) of the scripted flipper player (``--skill`` 0.7,
   ``--seed`` 1) and saves the emulator's state at every gap entry.
2. From each entry the trap search (default settings: beam 6, actions held 4
   frames, a look-ahead of 8 NOOP holds, a bonus of 5 a frame in the gap)
   plays ``--frames`` frames (2,000); the entry where it keeps the ball in
   the gap longest is kept.
3. From that entry the same search with no bonus (the score alone) plays as
   many frames.

For each search: the score, points per frame, the share of frames with the
ball in the gap, balls lost, the share of nudges, the frames searched and
the seconds. One process, the searches one after the other.

Usage: ``nice -n 5 python benchmarks/bench_pinball_trap.py [--frames 2000]``;
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine


def summary(result: Any, seconds: float) -> dict[str, Any]:
    d = asdict(result)
    d.pop("actions")
    d["points_per_frame"] = round(result.score / max(1, result.frames), 3)
    d["gap_fraction"] = round(result.gap_fraction, 4)
    d["nudge_share"] = round(result.nudge_share, 3)
    d["seconds"] = round(seconds, 1)
    return d


def main() -> None:
    from demokit.training.baselines.trap import TrapConfig, gap_entries, hold_trap

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--entry-frames", type=int, default=10_000)
    parser.add_argument("--skill", type=float, default=0.7)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--frames", type=int, default=2_000)
    args = parser.parse_args()
    before = machine()
    t0 = time.perf_counter()
    entries = gap_entries(args.entry_frames, args.skill, args.seed)
    traps = []
    for frame, state in entries:
        t1 = time.perf_counter()
        r = hold_trap(state, args.frames)
        traps.append({"frame": frame, **summary(r, time.perf_counter() - t1)})
    best = max(range(len(entries)), key=lambda i: traps[i]["gap_fraction"])
    frame, state = entries[best]
    t1 = time.perf_counter()
    plain = hold_trap(state, args.frames, TrapConfig(gap_bonus=0.0))
    searches = {"trap": traps[best], "score_only": summary(plain, time.perf_counter() - t1)}
    print(
        json.dumps(
            {
                "benchmark": "pinball_trap",
                "entry_frames": args.entry_frames,
                "skill": args.skill,
                "seed": args.seed,
                "trap_from_each_entry": traps,
                "start_frame": frame,
                "frames": args.frames,
                "settings": asdict(TrapConfig()),
                "searches": searches,
                "seconds": round(time.perf_counter() - t0, 1),
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
