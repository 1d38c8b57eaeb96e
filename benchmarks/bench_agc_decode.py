"""Decoding Atari Grand Challenge screens: the PNG fast path against Pillow's public API.

The importer decodes plain 160x210 8-bit RGB screens by handing the PNG's
image data straight to Pillow's zip decoder (``_fast_rgb_png``, CRC-checked),
and every other PNG through ``PIL.Image.open``. This times both on the same
screens (real emulator frames encoded as the release's PNGs are, about 7 KB:
``bench_agc_import.release_png``), alternating passes and keeping each one's
best, so load from other processes mostly drifts out; ``speedup`` is public /
fast (the baseline is the public path). Both must return the same pixels,
which is checked first.

Run: ``python benchmarks/bench_agc_decode.py [--screens N] [--passes P]``; prints one
JSON object.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

from demokit.datasets.agc.screens import _fast_rgb_png


def _screens(n: int) -> list[bytes]:
    from bench_agc_import import release_png

    from demokit.envs.bumper import emulator_samples

    frames, _ = emulator_samples(n, seed=0)
    return [release_png(f) for f in frames]


def _public(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data), formats=["PNG"]) as im:
        return np.asarray(im)  # RGB screens: as the general path returns them


def _fast(data: bytes) -> np.ndarray:
    return np.asarray(_fast_rgb_png(Image, data))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--screens", type=int, default=200, help="screens per pass")
    ap.add_argument("--passes", type=int, default=15, help="timed passes of each path")
    a = ap.parse_args()
    screens = _screens(a.screens)
    for data in screens:
        np.testing.assert_array_equal(_fast(data), _public(data))
    best = {"public": float("inf"), "fast": float("inf")}
    for _ in range(a.passes):
        for name, fn in (("public", _public), ("fast", _fast)):
            t = time.perf_counter()
            for data in screens:
                fn(data)
            best[name] = min(best[name], (time.perf_counter() - t) / len(screens))
    print(
        json.dumps(
            {
                "benchmark": "agc_decode",
                "screens": a.screens,
                "passes": a.passes,
                "machine": machine(),
                "png_kb": round(sum(map(len, screens)) / len(screens) / 1024, 2),
                "public_us_per_screen": round(best["public"] * 1e6, 1),
                "fast_us_per_screen": round(best["fast"] * 1e6, 1),
                "speedup": round(best["public"] / best["fast"], 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
