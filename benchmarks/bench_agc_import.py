"""End-to-end speed and peak memory of ``demokit import-agc``.

Builds a synthetic Video Pinball release from real emulator frames (screens
repainted with a shifted palette, as the javatari captures are), then imports
it in a fresh process and reports frames/s and peak resident memory. The
baseline, measured in the same run on the same files, is decoding the PNGs
alone in one process; ``ratio_to_decode`` says how the whole import (decode,
palette mapping, bumper flag, rewards, writing the dataset) compares.

Run: ``python benchmarks/bench_agc_import.py [--frames 12000] [--long 24000]``;
prints one JSON object. ``--long`` imports one trajectory of that many frames
to show that memory does not grow with trajectory length.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def make_release(root: Path, lengths: list[int], seed: int = 0) -> int:
    """Write trajectories of the given lengths; returns the number of frames."""
    from PIL import Image

    from demokit.datasets.agc.palette import NTSC_PALETTE
    from demokit.envs.bumper import emulator_samples

    pool, _ = emulator_samples(600, seed=seed)
    rng = np.random.default_rng(seed)
    shifted = np.clip(
        NTSC_PALETTE.astype(int) + rng.integers(-5, 6, NTSC_PALETTE.shape), 0, 255
    ).astype(np.uint8)
    keys = (
        (pool[..., 0].astype(np.int64) << 16) | (pool[..., 1].astype(np.int64) << 8) | pool[..., 2]
    )
    pk = (NTSC_PALETTE[:, 0].astype(np.int64) << 16) | (NTSC_PALETTE[:, 1].astype(np.int64) << 8)
    pk |= NTSC_PALETTE[:, 2]
    order = np.argsort(pk)
    pool = shifted[order][np.searchsorted(pk[order], keys)]
    pngs = []
    for f in pool:
        buf = io.BytesIO()
        Image.fromarray(f).save(buf, format="PNG", compress_level=6)
        pngs.append(buf.getvalue())
    total = 0
    for tid, n in enumerate(lengths):
        tdir = root / "trajectories/pinball"
        sdir = root / "screens/pinball" / str(tid)
        tdir.mkdir(parents=True, exist_ok=True)
        sdir.mkdir(parents=True, exist_ok=True)
        rewards = np.where(rng.random(n) < 0.05, 100, 0)
        rewards[:4] = 0
        scores = np.cumsum(rewards)
        actions = rng.integers(0, 18, n)
        lines = [f"db traj id : {5000 + tid}", "frame,reward,score,terminal,action"]
        lines += [f"{i},{rewards[i]},{scores[i]},{int(i == n - 1)},{actions[i]}" for i in range(n)]
        (tdir / f"{tid}.txt").write_text("\n".join(lines) + "\n")
        start = int(rng.integers(len(pngs)))
        for i in range(n):
            (sdir / f"{i}.png").write_bytes(pngs[(start + i) % len(pngs)])
        total += n
    return total


def decode_baseline(root: Path, limit: int) -> float:
    """Frames/s of decoding the PNGs alone, in one process."""
    from PIL import Image

    paths = sorted((root / "screens/pinball").glob("*/*.png"))[:limit]
    t = time.perf_counter()
    for p in paths:
        with Image.open(p) as im:
            np.asarray(im)
    return len(paths) / (time.perf_counter() - t)


def run_import(root: Path, out: Path, workers: int | None) -> dict[str, float]:
    """Import in a fresh process; its frames/s and peak memory (itself and its workers)."""
    code = (
        "import json, sys, threading, time\n"
        "from pathlib import Path\n"
        "import psutil\n"
        "from demokit.datasets.agc import ImportConfig, import_agc\n"
        "me = psutil.Process(); peak = {'main': 0, 'total': 0}; stop = False\n"
        "def watch():\n"
        "    while not stop:\n"
        "        try:\n"
        "            m = me.memory_info().rss\n"
        "            t = m + sum(c.memory_info().rss for c in me.children(recursive=True))\n"
        "        except psutil.Error:\n"
        "            continue\n"
        "        peak['main'] = max(peak['main'], m); peak['total'] = max(peak['total'], t)\n"
        "        time.sleep(0.02)\n"
        "th = threading.Thread(target=watch, daemon=True); th.start()\n"
        "w = None if sys.argv[3] == 'auto' else int(sys.argv[3])\n"
        "r = import_agc(ImportConfig(root=Path(sys.argv[1]), out=Path(sys.argv[2]), workers=w))\n"
        "stop = True; th.join()\n"
        "import resource\n"
        "cpu = sum(getattr(resource.getrusage(w), f) for w in"
        " (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN) for f in ('ru_utime', 'ru_stime'))\n"
        "assert not r.skipped, r.skipped\n"
        "print(json.dumps({'frames': r.frames_imported, 'seconds': r.seconds,"
        " 'cpu_s': cpu,"
        " 'peak_main_mb': peak['main'] / 2**20, 'peak_total_mb': peak['total'] / 2**20}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(HERE.parent))
    w = "auto" if workers is None else str(workers)
    res = subprocess.run(
        [sys.executable, "-c", code, str(root), str(out), w],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    data = json.loads(res.stdout.strip().splitlines()[-1])
    data["frames_per_s"] = data["frames"] / data["seconds"]
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12_000, help="frames in 6 trajectories")
    ap.add_argument("--long", type=int, default=24_000, help="frames of one long trajectory")
    ap.add_argument("--workers", type=int, default=None, help="default: cores available")
    args = ap.parse_args()
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    )
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        many = base / "many"
        n = make_release(many, [args.frames // 6] * 6)
        baseline = decode_baseline(many, 3000)
        result = run_import(many, base / "out-many", args.workers)
        long_root = base / "long"
        make_release(long_root, [args.long], seed=1)
        long = run_import(long_root, base / "out-long", args.workers)
        png_kb = np.mean(
            [p.stat().st_size for p in list((many / "screens/pinball/0").iterdir())[:500]]
        )
    print(json.dumps({
        "benchmark": "agc_import",
        "cores": cores,
        "frames": n,
        "png_kb": round(float(png_kb) / 1024, 2),
        "import_frames_per_s": round(result["frames_per_s"], 1),
        "cpu_ms_per_frame": round(1e3 * result["cpu_s"] / result["frames"], 3),
        "frames_per_s_if_cpu_bound_on_cores": round(cores * result["frames"] / result["cpu_s"], 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "decode_only_frames_per_s": round(baseline, 1),
        "ratio_to_decode": round(result["frames_per_s"] / baseline, 3),
        "peak_main_mb": round(result["peak_main_mb"], 1),
        "peak_total_mb": round(result["peak_total_mb"], 1),
        "long_trajectory_frames": args.long,
        "long_frames_per_s": round(long["frames_per_s"], 1),
        "long_peak_main_mb": round(long["peak_main_mb"], 1),
        "long_peak_total_mb": round(long["peak_total_mb"], 1),
        "target_frames_per_s": 1500,
    }))  # fmt: skip


if __name__ == "__main__":
    main()
