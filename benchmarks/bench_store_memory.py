"""Memory while streaming one long frames episode (100,000 210x160x3 frames by default).

Each backend runs in a fresh process that streams one episode through the
per-step API, sampling its resident memory every 10% of the steps, then
closes the writer (the hdf5 merge included) and reports its peak RSS. The
baseline, measured the same way in the same run, is a process that imports
the store and holds one frame pool, writing nothing: ``growth_mb`` is peak
minus baseline. The goal is a peak under 500 MB and flat samples.

Run: ``python benchmarks/bench_store_memory.py [--frames 100000] [--backends mcap,hdf5]``;
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

TASK = "demokit/bench-v0"
LIMIT_MB = 500


def rss_mb() -> float:
    """Resident memory of this process and its children (the store's frame writer)."""
    import psutil

    me = psutil.Process()
    return float(sum(p.memory_info().rss for p in [me, *me.children()]) / 2**20)


def frame_pool() -> np.ndarray:
    """64 synthetic Pinball-like frames (a ball moving over a fixed table)."""
    base = np.zeros((210, 160, 3), np.uint8)
    base[:, :, 2] = 60
    base[20:190:10] = 160
    pool = np.repeat(base[None], 64, axis=0)
    for i in range(64):
        pool[i, 40 + 2 * i : 44 + 2 * i, 10 + 2 * i : 12 + 2 * i] = 255
    return pool


def child(backend: str, path: Path, frames: int) -> dict[str, Any]:
    from demokit.datasets import EpisodeMetadata, open_writer

    pool = frame_pool()
    samples = []
    t0 = time.perf_counter()
    if backend != "none":
        with open_writer(path, TASK, backend=backend) as w:
            ep = w.begin_episode(EpisodeMetadata("long", TASK), pool[0])
            every = max(1, frames // 10)
            for t in range(frames):
                ep.step(t % 9, pool[t % 64], 0.0, 0.0, False, t == frames - 1, {"bumper": False})
                if t % every == 0:
                    samples.append(round(rss_mb(), 1))
            ep.finish()
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return {
        "peak_rss_mb": round(peak, 1),
        "rss_samples_mb": samples,
        "seconds": round(wall, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--backends", default="mcap,hdf5")
    parser.add_argument("--child", nargs=3, metavar=("BACKEND", "PATH", "FRAMES"), help="internal")
    args = parser.parse_args()
    if args.child:
        backend, path, frames = args.child
        print(json.dumps(child(backend, Path(path), int(frames))))
        return
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-mem-"))
    results: dict[str, Any] = {
        "benchmark": "store_memory",
        "frames": args.frames,
        "machine": machine(),
        "load_average_1min": os.getloadavg()[0],
    }
    try:
        for backend in ["none", *args.backends.split(",")]:
            path = tmp / ("long.h5" if backend == "hdf5" else "long")
            out = subprocess.run(
                [sys.executable, __file__, "--child", backend, str(path), str(args.frames)],
                capture_output=True, text=True, check=True,
            )  # fmt: skip
            row = json.loads(out.stdout.strip().splitlines()[-1])
            if backend == "none":
                results["baseline_peak_rss_mb"] = row["peak_rss_mb"]
                continue
            row["growth_mb"] = round(row["peak_rss_mb"] - results["baseline_peak_rss_mb"], 1)
            row["frames_per_s"] = round(args.frames / row["seconds"])
            size = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
            row["dataset_mb"] = round(size / 2**20, 1)
            row["meets_target"] = row["peak_rss_mb"] < LIMIT_MB
            results[backend] = row
            shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
