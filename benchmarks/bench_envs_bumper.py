"""Agreement of the two bumper detectors on emulator frames.

Draws frames of Video Pinball with the ball all over the table (random play
plus balls placed with the RAM setter, anywhere and around the bumper gap),
flags each frame from RAM and from the screen alone, and reports how often
they agree. It repeats the screen detector on the same frames with their
palette shifted by up to 13 levels per channel level (the size of the Atari
Grand Challenge's palette differences). Target: agreement >= 99%.

Usage: python benchmarks/bench_envs_bumper.py [--frames N] [--seed S]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from demokit.envs.bumper import (
    REGION,
    bumper_from_frames,
    bumper_from_rams,
    emulator_samples,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

#: Frames drawn per emulator run.
CHUNK = 2_000


def shift_palette(frames: np.ndarray, max_shift: int, seed: int) -> np.ndarray:
    """Move every level of every channel by its own random offset of up to ``max_shift``."""
    rng = np.random.default_rng(seed)
    levels = np.arange(256)[None, :] + rng.integers(-max_shift, max_shift + 1, size=(3, 256))
    luts = np.clip(levels, 0, 255).astype(np.uint8)
    return np.stack([luts[c][frames[..., c]] for c in range(3)], axis=-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20_000, help="emulator frames to check")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    chunks = [CHUNK] * (args.frames // CHUNK) + (
        [args.frames % CHUNK] if args.frames % CHUNK else []
    )
    sample_s = frame_s = ram_s = 0.0
    ram_parts, from_frame_parts, from_ram_parts, shifted_parts = [], [], [], []
    for k, n in enumerate(chunks):  # chunks keep memory small: a frame is 100 kB
        start = time.perf_counter()
        frames, rams = emulator_samples(n, seed=args.seed * 1000 + k)
        sample_s += time.perf_counter() - start
        start = time.perf_counter()
        from_frame_parts.append(bumper_from_frames(frames))
        frame_s += time.perf_counter() - start
        start = time.perf_counter()
        from_ram_parts.append(bumper_from_rams(rams))
        ram_s += time.perf_counter() - start
        shifted_parts.append(bumper_from_frames(shift_palette(frames, 13, seed=k)))
        ram_parts.append(rams)
    rams = np.concatenate(ram_parts)
    from_frames = np.concatenate(from_frame_parts)
    from_ram = np.concatenate(from_ram_parts)
    shifted = np.concatenate(shifted_parts)

    x, y = rams[:, 67].astype(int), rams[:, 68].astype(int)
    on_table = (y >= 17) & (y < 195)
    cells = {(int(a) // 10, int(b) // 10) for a, b in zip(x[on_table], y[on_table], strict=True)}
    disagree = np.flatnonzero(from_ram != from_frames)
    r0, r1, c0, c1 = REGION
    near_edge = [
        int(i)
        for i in disagree
        if min(abs(x[i] - c0), abs(x[i] + 1 - (c1 - 1)), abs(y[i] - r0), abs(y[i] - 3 - (r1 - 1)))
        <= 2
    ]
    print(
        json.dumps(
            {
                "frames": len(rams),
                "flagged_by_ram": int(from_ram.sum()),
                "flagged_by_frame": int(from_frames.sum()),
                "agreement": round(float(np.mean(from_ram == from_frames)), 5),
                "agreement_palette_shift_13": round(float(np.mean(from_ram == shifted)), 5),
                "frame_flags_changed_by_shift": int(np.sum(shifted != from_frames)),
                "disagreements": len(disagree),
                "disagreements_within_2px_of_gap_edge": len(near_edge),
                "table_cells_10px_visited": len(cells),
                "frame_detector_us_per_frame": round(frame_s / len(rams) * 1e6, 2),
                "ram_detector_us_per_frame": round(ram_s / len(rams) * 1e6, 3),
                "sampling_s": round(sample_s, 2),
                "target_agreement": 0.99,
                "meets_target": bool(np.mean(from_ram == from_frames) >= 0.99),
                "seed": args.seed,
                "machine": machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
