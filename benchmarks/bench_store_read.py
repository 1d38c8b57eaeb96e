"""Read throughput: a whole dataset into flat training arrays (``load_arrays``).

Builds low-dimensional datasets (11-float observations, 200 episodes of 1,000
steps by default) in both backends and times ``open_dataset`` +
``load_arrays(["observations", "actions", "proxy_rewards", "true_rewards"])``,
reporting steps/s (for mcap, read from the columns cache an earlier read wrote;
``first_read_steps_per_s``: with the cache removed before each read, which then
writes it). Also times reading a frames dataset (210x160x3 uint8; never cached).

Baselines in the same run: ``np.concatenate`` of the same arrays already in
memory (the copy any loader makes) and, for hdf5, ``h5py`` reading the flat
datasets directly. ``ratio`` is store/baseline.

Run: ``python benchmarks/bench_store_read.py [--episodes 200] [--length 1000]``;
prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TASK = "demokit/bench-v0"
NAMES = ["observations", "actions", "proxy_rewards", "true_rewards"]
TARGETS = {"mcap": 200_000, "hdf5": 1_000_000}


def episodes(count: int, length: int, obs_shape: tuple[int, ...], dtype: str) -> list[Any]:
    from demokit.datasets import Episode, EpisodeMetadata

    rng = np.random.default_rng(0)
    out = []
    for k in range(count):
        if dtype == "uint8":
            obs = np.zeros((length + 1, *obs_shape), np.uint8)
            obs[:, 100:110, (k * 7) % 150 : (k * 7) % 150 + 6] = 200
        else:
            obs = rng.normal(size=(length + 1, *obs_shape)).astype(dtype)
        out.append(
            Episode(
                observations=obs,
                actions=rng.integers(0, 3, length),
                proxy_rewards=-np.ones(length),
                true_rewards=rng.normal(size=length),
                terminated=np.zeros(length, bool),
                truncated=np.zeros(length, bool),
                timestamps=np.arange(length) / 30.0,
                metadata=EpisodeMetadata(f"ep-{k:06d}", TASK),
                channels={"position": rng.normal(size=length)},
            )
        )
    return out


def best_of(fn: Any, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    from demokit.datasets import open_dataset, open_writer

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--length", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=3000, help="frames in the frames case")
    args = parser.parse_args()
    results: dict[str, Any] = {
        "benchmark": "store_read",
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-read-"))
    try:
        cases = {
            "obs11": (episodes(args.episodes, args.length, (11,), "float32"), True),
            "frames": (episodes(args.frames // 500, 500, (210, 160, 3), "uint8"), False),
        }
        for name, (eps, targeted) in cases.items():
            steps = sum(e.length for e in eps)

            def concat(eps: list[Any] = eps) -> None:
                for n in NAMES:
                    np.concatenate([getattr(e, n) for e in eps])

            base = best_of(concat)
            for backend in ("mcap", "hdf5"):
                path = tmp / (f"{name}.h5" if backend == "hdf5" else name)
                with open_writer(path, TASK, backend=backend) as w:
                    for e in eps:
                        w.add_episode(e)

                def load(path: Path = path, steps: int = steps) -> None:
                    with open_dataset(path) as ds:
                        flat = ds.load_arrays(NAMES)
                        assert len(flat["actions"]) == steps

                t = best_of(load)
                row: dict[str, Any] = {}
                if backend == "mcap":  # the read that writes the columns cache, and the next
                    cache = path / "columns.cache"

                    def cold(load: Any = load, cache: Path = cache) -> None:
                        cache.unlink(missing_ok=True)
                        load()

                    row["first_read_steps_per_s"] = round(steps / best_of(cold))
                    load()
                row |= {
                    "steps": steps,
                    "episodes": len(eps),
                    "steps_per_s": round(steps / t),
                    "concat_baseline_steps_per_s": round(steps / base),
                    "ratio_to_concat": round(base / t, 3),
                }
                if backend == "hdf5":
                    import h5py

                    def raw(path: Path = path) -> None:
                        with h5py.File(path, "r") as f:
                            for n in NAMES:
                                f[f"data/{n}"][()]

                    h = best_of(raw)
                    row["h5py_baseline_steps_per_s"] = round(steps / h)
                    row["ratio_to_h5py"] = round(h / t, 3)
                if targeted:
                    row["target_steps_per_s"] = TARGETS[backend]
                    row["meets_target"] = steps / t >= TARGETS[backend]
                results[f"{backend}_{name}"] = row
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
