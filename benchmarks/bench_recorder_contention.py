"""How much a second, GIL-free worker slows the bare Video Pinball-RR loop.

The recorder hands hashing and compression of frames to a background thread.
On a 2-core machine that thread can only be free if the emulator loop does
not slow down when the other core works. This measures the bare emulator loop
(frameskip 1, as in human play) alone, then beside a thread that only runs
SHA-256 over a large buffer (hashlib releases the GIL), then beside a thread
that spins in Python (holds the GIL), and prints the ratios as one JSON
object. A ratio well below 1 with the GIL-free worker means the cores share
resources (for example two hyper-threads of one core), which caps the
recording ratio however the store's work is split.

Usage: ``python benchmarks/bench_recorder_contention.py [--steps N]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import threading
import time
from collections.abc import Callable

import numpy as np

from demokit.envs import make_task


def _loop_rate(steps: int) -> Callable[[], float]:
    env = make_task("pinball-rr")
    env.reset(seed=0)

    def run() -> float:
        t = time.perf_counter()
        for i in range(steps):
            _, _, terminated, truncated, _ = env.step(i % 9)
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - t)

    return run


def _beside(work: Callable[[threading.Event], None], run: Callable[[], float]) -> float:
    stop = threading.Event()
    thread = threading.Thread(target=work, args=(stop,), daemon=True)
    thread.start()
    try:
        return run()
    finally:
        stop.set()
        thread.join()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    a = ap.parse_args()
    run = _loop_rate(a.steps)
    run()  # warm up
    buf = np.random.default_rng(0).integers(0, 255, size=32 << 20, dtype=np.uint8).tobytes()

    def hash_work(stop: threading.Event) -> None:
        while not stop.is_set():
            hashlib.sha256(buf).digest()

    def spin_work(stop: threading.Event) -> None:
        x = 0
        while not stop.is_set():
            x += 1

    bare = run()
    with_hash = _beside(hash_work, run)
    with_spin = _beside(spin_work, run)
    bare_again = run()
    base = (bare + bare_again) / 2
    print(
        json.dumps(
            {
                "benchmark": "recorder_contention",
                "cpus": os.cpu_count(),
                "load_average_1min": round(os.getloadavg()[0], 2),
                "steps": a.steps,
                "bare_steps_per_s": round(base),
                "ratio_beside_gil_free_hashing": round(with_hash / base, 3),
                "ratio_beside_gil_holding_python": round(with_spin / base, 3),
            }
        )
    )


if __name__ == "__main__":
    main()
