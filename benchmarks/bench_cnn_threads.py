"""The Pinball conv net on 1 and 2 torch threads: updates/s and the share of the CPU's limit.

For each thread count and batch size (512, the fit's default, and 32), in
interleaved rounds: Adam updates of :class:`demokit.training.models.AtariNet`
on random uint8 batches in memory (updates/s), and, right before, a 1024x1024
float32 matrix product with torch on the same threads (GFLOP/s), the
baseline. An update costs 3x the forward pass's 18.7 MFLOP per sample (counted
layer by layer); ``flop_fraction`` is the update's FLOP rate over the matrix
product's. ``ratio_2_to_1_threads`` is 2 threads' updates/s over 1 thread's,
per batch size: > 1 means the second thread pays. Fits use the default this
measures (:func:`demokit.training.fit.default_threads`).

Run: ``python benchmarks/bench_cnn_threads.py [--rounds 3]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _cnn import cnn_update
from _machine import machine, spread

#: Forward FLOPs per sample: conv 32@8x8/4, 64@4x4/2, 64@3x3/1, linear 512, output 9.
FORWARD_FLOP = (
    2 * 4 * 64 * 32 * 20 * 20 + 2 * 32 * 16 * 64 * 9 * 9 + 2 * 64 * 9 * 64 * 7 * 7
    + 2 * 3136 * 512 + 2 * 512 * 9
)  # fmt: skip
UPDATE_FLOP = 3 * FORWARD_FLOP


def matmul_gflops(seconds: float = 0.5) -> float:
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    a @ b
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        n += 1
    return n * 2 * 1024**3 / (time.perf_counter() - t0) / 1e9


def updates_per_s(batch: int, seconds: float) -> float:
    one = cnn_update(batch)
    n, t0 = 0, time.perf_counter()
    while n < 2 or time.perf_counter() - t0 < seconds:
        one()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=2.0, help="per measurement")
    a = ap.parse_args()
    rows: dict[tuple[int, int], dict[str, list[float]]] = {}
    for _ in range(a.rounds):
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for batch in (512, 32):
                r = rows.setdefault((threads, batch), {"ups": [], "gflops": [], "frac": []})
                g = matmul_gflops()
                u = updates_per_s(batch, a.seconds)
                r["ups"].append(u)
                r["gflops"].append(g)
                r["frac"].append(u * batch * UPDATE_FLOP / 1e9 / g)
    out: dict[str, Any] = {"benchmark": "cnn_threads", "machine": machine()}
    out["update_gflop_per_sample"] = round(UPDATE_FLOP / 1e9, 4)
    for (threads, batch), r in rows.items():
        out[f"threads_{threads}_batch_{batch}"] = {
            "updates_per_s": spread(r["ups"]),
            "baseline_matmul_gflops": spread(r["gflops"], 1),
            "flop_fraction": spread(r["frac"]),
        }
    for batch in (512, 32):
        two, one = rows[(2, batch)]["ups"], rows[(1, batch)]["ups"]
        out[f"ratio_2_to_1_threads_batch_{batch}"] = spread(
            [b / c for b, c in zip(two, one, strict=True)]
        )
    out["machine_after"] = machine()["load_average"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
