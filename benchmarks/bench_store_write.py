"""Write throughput of the episode store through the per-step API.

Streams one episode per case through ``begin_episode`` / ``step`` / ``finish``
(closing the writer included, so the hdf5 merge is counted) and reports
steps/s of wall time and per CPU second (all threads; less sensitive to
other load on the machine). Cases: 2-float and 11-float observations
(Mountain Car, Hopper shapes) and 210x160x3 uint8 frames (Video Pinball; real
emulator frames when ale-py is installed).

Baselines measured in the same run on the same data: the bare libraries doing
the least a store must do -- ``mcap.Writer.add_message`` of pre-packed step
bytes (one message per step, zstd chunks), and ``h5py`` writing the
pre-built arrays in one go (frames gzip-1 in 1-frame chunks). ``ratio`` is
store/baseline; ``target`` is the goal in steps/s. ``sha256_mb_per_s`` is the
machine's SHA-256 speed on one thread: the store hashes every frame for the
episode's checksum, so a 100.8 kB frame costs 100.8 kB at that speed, on
whichever thread hashes it.

Run: ``python benchmarks/bench_store_write.py [--steps 200000] [--frames 3000]``;
prints one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import shutil
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

TASK = "demokit/bench-v0"
TARGETS = {
    "mcap": {"lowdim": 30_000, "frames": 3_000},
    "hdf5": {"lowdim": 100_000, "frames": 3_000},
}


def pinball_frames(n: int) -> np.ndarray:
    """Real Video Pinball frames when ale-py is there, else a synthetic table."""
    try:
        from demokit.envs.bumper import emulator_samples

        frames, _ = emulator_samples(n, seed=0)
        return frames
    except Exception:
        rng = np.random.default_rng(0)
        base = np.zeros((210, 160, 3), np.uint8)
        base[:, :, 2] = 60
        base[20:190:10] = 160
        out = np.repeat(base[None], n, axis=0)
        for i in range(n):
            y, x = rng.integers(0, 200), rng.integers(0, 150)
            out[i, y : y + 4, x : x + 2] = 255
        return out


def _cpu() -> float:
    """CPU seconds of this process, all its threads included."""
    return time.process_time()


def timed(fn: Any) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), _cpu()
    fn()
    return time.perf_counter() - w0, _cpu() - c0


def store_case(path: Path, observations: np.ndarray, n: int) -> tuple[float, float]:
    from demokit.datasets import EpisodeMetadata, open_writer

    pool = len(observations)
    channels = {"position": 0.25, "bumper": False}

    def run() -> None:
        with open_writer(path, TASK) as w:
            ep = w.begin_episode(EpisodeMetadata("ep-0", TASK), observations[0])
            step = ep.step
            for t in range(n):
                step(t % 3, observations[t % pool], -1.0, 0.5, False, t == n - 1, channels)
            ep.finish()

    return timed(run)


def mcap_baseline(path: Path, observations: np.ndarray, n: int) -> tuple[float, float]:
    from mcap.writer import CompressionType, Writer

    frames = observations.ndim > 2
    packer = struct.Struct("<dqdd??" + ("" if frames else f"{observations.shape[1]}f"))
    pool = len(observations)
    rows = observations.reshape(pool, -1).tolist() if not frames else None
    blobs = [o.tobytes() for o in observations] if frames else None

    def run() -> None:
        with open(path, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start()
            sid = w.register_schema("s", "", b"")
            ch = w.register_channel("/step", "", sid)
            img = w.register_channel("/obs", "", sid)
            for t in range(n):
                now = time.time_ns()
                if blobs is not None:
                    w.add_message(img, now, blobs[t % pool], now)
                    data = packer.pack(0.0, t % 3, -1.0, 0.5, False, False)
                else:
                    data = packer.pack(0.0, t % 3, -1.0, 0.5, False, False, *rows[t % pool])  # type: ignore[index]
                w.add_message(ch, now, data, now)
            w.finish()

    return timed(run)


def hdf5_baseline(path: Path, observations: np.ndarray, n: int) -> tuple[float, float]:
    import h5py

    reps = -(-n // len(observations))
    obs = np.concatenate([observations] * reps)[: n + 1]

    def run() -> None:
        with h5py.File(path, "w") as f:
            kw: dict[str, Any] = {}
            if obs.ndim > 2:
                kw = {"chunks": (1, *obs.shape[1:]), "compression": "gzip", "compression_opts": 1}
            f.create_dataset("observations", data=obs, **kw)
            f.create_dataset("actions", data=np.arange(n) % 3)
            for name in ("proxy", "true", "position", "timestamps"):
                f.create_dataset(name, data=np.zeros(n))
            for name in ("terminated", "truncated", "bumper"):
                f.create_dataset(name, data=np.zeros(n, bool))

    return timed(run)


def sha256_rate(megabytes: int = 64) -> int:
    """MB/s of ``hashlib.sha256`` on one thread (the best of three)."""
    data = np.random.default_rng(0).integers(0, 256, megabytes << 20, np.uint8).tobytes()
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        hashlib.sha256(data).digest()
        best = min(best, time.perf_counter() - t)
    return round(len(data) / best / 1e6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="steps per low-dim case")
    parser.add_argument("--frames", type=int, default=3_000, help="steps of the frames case")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cases = {
        "obs2": (rng.normal(size=(1024, 2)).astype(np.float32), args.steps, "lowdim"),
        "obs11": (rng.normal(size=(1024, 11)).astype(np.float32), args.steps, "lowdim"),
        "frames": (pinball_frames(256), args.frames, "frames"),
    }
    results: dict[str, Any] = {
        "benchmark": "store_write",
        "machine": machine(),
        # Every array of an episode is hashed for its checksum; with frames this
        # machine's SHA-256 speed bounds the write rate (one thread per array).
        "sha256_mb_per_s": sha256_rate(),
    }
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-"))
    try:
        for name, (obs, n, kind) in cases.items():
            for backend in ("mcap", "hdf5"):
                path = tmp / (f"{name}.h5" if backend == "hdf5" else name)
                wall, cpu = store_case(path, obs, n)
                base = mcap_baseline if backend == "mcap" else hdf5_baseline
                b_wall, b_cpu = base(tmp / f"{name}-{backend}.baseline", obs, n)
                size = (
                    sum(p.stat().st_size for p in path.rglob("*"))
                    if path.is_dir()
                    else path.stat().st_size
                )
                target = TARGETS[backend][kind]
                results[f"{backend}_{name}"] = {
                    "steps": n,
                    "steps_per_s": round(n / wall),
                    "steps_per_cpu_s": round(n / cpu),
                    "baseline_steps_per_s": round(n / b_wall),
                    "baseline_steps_per_cpu_s": round(n / b_cpu),
                    "ratio": round(b_wall / wall, 3),
                    "target_steps_per_s": target,
                    "meets_target": n / wall >= target,
                    "bytes_per_step": round(size / n, 1),
                }
                shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
