"""How much a second worker slows the bare Video Pinball-RR loop, by kind of worker.

The store hashes and compresses every recorded frame beside the recording
loop. This runs the bare emulator loop (frameskip 1, as in human play) in
short windows, with a worker switched off and on in turn (12 windows each),
and reports the median speed with the worker on over the median with it off,
for each kind of worker:

- ``thread_long_hashing``: a thread that runs SHA-256 over a 32 MB buffer at a
  time (hashlib releases the GIL for the whole call);
- ``thread_frame_hashing``: a thread that runs SHA-256 over 100 KB pieces, a
  frame each (the GIL is given up and taken back for every piece);
- ``process_frame_hashing``: a child process doing the same (an interpreter of
  its own: no GIL shared);
- ``thread_python``: a thread that runs plain Python (holds the GIL).

A ratio well below 1 beside a worker that releases the GIL means the cores
share resources (for example two hyper-threads of one core), which caps the
recording ratio however the store's work is split. Alternating windows keeps
changes in the machine's speed out of the ratios.

Usage: ``python benchmarks/bench_recorder_contention.py [--window N]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from demokit.envs import make_task

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

WINDOWS = 12
BUFFER = np.random.default_rng(0).integers(0, 255, size=32 << 20, dtype=np.uint8).tobytes()


def _long_hashing() -> None:
    hashlib.sha256(BUFFER).digest()


def _frame_hashing() -> None:
    frame = memoryview(BUFFER)[: 210 * 160 * 3]
    for _ in range(50):
        hashlib.sha256(frame).digest()


def _python() -> None:
    x = 0
    while x < 100_000:
        x += 1


def _worker(job: Callable[[], None], state: Any) -> None:
    """Run ``job`` while ``state`` is 1, idle while 0, stop at -1."""
    while state.value >= 0:
        if state.value == 1:
            job()
        else:
            time.sleep(0.001)


class _Flag:
    """A ``multiprocessing.Value`` look-alike for threads."""

    def __init__(self) -> None:
        self.value = 0


def _ratio(env: Any, job: Callable[[], None], in_process: bool, window: int) -> float:
    if in_process:
        ctx = multiprocessing.get_context("fork")
        state: Any = ctx.Value("i", 0, lock=False)
        worker: Any = ctx.Process(target=_worker, args=(job, state), daemon=True)
    else:
        state = _Flag()
        worker = threading.Thread(target=_worker, args=(job, state), daemon=True)
    worker.start()
    rates: dict[int, list[float]] = {0: [], 1: []}
    step = 0
    try:
        for _ in range(WINDOWS):
            for on in (0, 1):
                state.value = on
                time.sleep(0.02)  # let the worker settle into the new state
                t = time.perf_counter()
                for _ in range(window):
                    _, _, terminated, truncated, _ = env.step(step % 9)
                    step += 1
                    if terminated or truncated:
                        env.reset()
                rates[on].append(window / (time.perf_counter() - t))
    finally:
        state.value = -1
        worker.join()
    return float(np.median(rates[1]) / np.median(rates[0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=int, default=600, help="emulator steps per window")
    a = ap.parse_args()
    env = make_task("pinball-rr")
    env.reset(seed=0)
    t = time.perf_counter()
    for i in range(a.window):  # warm up, and the bare rate for the record
        env.step(i % 9)
    bare = a.window / (time.perf_counter() - t)
    ratios = {
        "thread_long_hashing": _ratio(env, _long_hashing, False, a.window),
        "thread_frame_hashing": _ratio(env, _frame_hashing, False, a.window),
        "process_frame_hashing": _ratio(env, _frame_hashing, True, a.window),
        "thread_python": _ratio(env, _python, False, a.window),
    }
    env.close()
    print(
        json.dumps(
            {
                "benchmark": "recorder_contention",
                "machine": machine(),
                "load_average_1min": round(os.getloadavg()[0], 2),
                "window_steps": a.window,
                "bare_steps_per_s": round(bare),
                "ratio_beside": {k: round(v, 3) for k, v in ratios.items()},
            }
        )
    )


if __name__ == "__main__":
    main()
