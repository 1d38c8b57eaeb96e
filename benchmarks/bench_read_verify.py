"""What verifying reads costs: load_arrays with and without ``verify=True``.

Writes a Mountain Car-RR-shaped dataset (random arrays of the recorder's
layout: 2 float32 observations, int64 actions, a position channel) in both
backends, and a small frame dataset (210x160x3 uint8 observations) in hdf5,
then times, in one run, alternating rounds of:

- ``plain``: ``load_arrays(["observations", "actions"])`` (what ``fit`` reads);
- ``verified``: the same with ``verify=True`` (every array of each episode
  read and its SHA-256 checksum recomputed).

For mcap both come from the columns cache that the first read writes (a
verified read also hashes each episode file's bytes, see the format spec in
docs/datasets.md); ``mountaincar_mcap_files`` removes the cache before each
read, so every episode file is decoded (and the cache written again).

Reports the median seconds of each and their ratio per dataset. CPU time
(``time.process_time``) is used, which other work on a busy machine disturbs
less than wall time; the load average is printed.

Usage: python benchmarks/bench_read_verify.py [--episodes N] [--rounds R]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

TASK = "demokit/MountainCarRR-v0"


def write(path: Path, episodes: int, length: int, frames: bool) -> None:
    from demokit.datasets import Episode, EpisodeMetadata, open_writer

    rng = np.random.default_rng(0)
    with open_writer(path, TASK) as w:
        for k in range(episodes):
            if frames:
                obs = rng.integers(0, 256, (length + 1, 210, 160, 3), dtype=np.uint8)
            else:
                obs = rng.normal(size=(length + 1, 2)).astype(np.float32)
            w.add_episode(
                Episode(
                    observations=obs,
                    actions=rng.integers(0, 3, length),
                    proxy_rewards=rng.normal(size=length),
                    true_rewards=-np.ones(length),
                    terminated=np.zeros(length, bool),
                    truncated=np.eye(1, length, length - 1, dtype=bool)[0],
                    timestamps=np.arange(length, dtype=np.float64),
                    metadata=EpisodeMetadata(f"ep-{k:06d}", TASK, seed=k),
                    channels={"position": rng.normal(size=length)},
                )
            )


def timed(path: Path, verify: bool) -> float:
    from demokit.datasets import open_dataset

    if path.name == "mc_files":
        (path / "columns.cache").unlink(missing_ok=True)
    with open_dataset(path) as ds:
        start = time.process_time()
        ds.load_arrays(["observations", "actions"], verify=verify)
        return time.process_time() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        sets = {
            "mountaincar_hdf5": (Path(tmp) / "mc.h5", args.episodes, 200, False),
            "mountaincar_mcap": (Path(tmp) / "mc", args.episodes, 200, False),
            "mountaincar_mcap_files": (Path(tmp) / "mc_files", args.episodes, 200, False),
            "frames_hdf5": (Path(tmp) / "frames.h5", 4, 250, True),
        }
        for name, (path, n, length, frames) in sets.items():
            write(path, n, length, frames)
            plain, verified = [], []
            for _ in range(args.rounds):
                plain.append(timed(path, False))
                verified.append(timed(path, True))
            p, v = statistics.median(plain), statistics.median(verified)
            rows[name] = {
                "episodes": n,
                "steps": n * length,
                "plain_s": round(p, 4),
                "verified_s": round(v, 4),
                "ratio": round(v / p, 2),
            }
    print(json.dumps({"datasets": rows, "load_average": [round(x, 2) for x in os.getloadavg()]}))


if __name__ == "__main__":
    main()
