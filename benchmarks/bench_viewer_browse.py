"""``demokit browse`` on a large dataset: seconds to write the whole site, and its size.

Records up to 40 scripted episodes of ``--task`` (Hopper-RR by default), then
repeats them under new ids until the dataset holds ``--episodes`` (3,835 by
default), in ``--backend`` (mcap by default: it is written fastest), and times
:func:`demokit.viewer.browse.browse` with the default settings (every episode
listed and given a page with its timeline, ``--frames`` frames at most each)
or with ``--previews N`` episodes given frames.

Baseline in the same run: reading what the site shows, the index and every
episode's reward arrays (``load_arrays(["proxy_rewards", "true_rewards"])``),
which no browser of the data can skip. ``ratio`` is browse/baseline.

Run: ``python benchmarks/bench_viewer_browse.py [--task mountaincar-rr] [--episodes 300]
[--frames 32] [--previews N]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def build(path: Path, count: int, task: str) -> int:
    """A dataset of ``count`` episodes (up to 40 recorded ones, repeated); its steps."""
    from demokit.datasets import open_dataset, open_writer
    from demokit.recorder.record import RecordConfig, record

    seed_path = path.with_name("seed")
    record(RecordConfig(task, out=seed_path, agent="scripted", episodes=min(40, count), seed=0))
    with open_dataset(seed_path) as reader:
        seeds = [reader.load_episode(e) for e in reader.episode_ids]
        task_id = reader.task_id
    steps = 0
    with open_writer(path, task_id) as writer:
        for k in range(count):
            ep = seeds[k % len(seeds)]
            writer.add_episode(ep.with_metadata(episode_id=f"ep-{k:06d}"))
            steps += ep.length
    return steps


def main() -> None:
    from demokit.datasets import open_dataset
    from demokit.viewer.browse import BrowseConfig, browse
    from demokit.viewer.timeline import DEFAULT_FRAMES

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3835)
    parser.add_argument("--task", default="hopper-rr")
    parser.add_argument("--previews", type=int, default=None, help="default: all")
    parser.add_argument("--frames", type=int, default=DEFAULT_FRAMES)
    parser.add_argument("--backend", choices=("mcap", "hdf5"), default="mcap")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-browse-"))
    try:
        path = root / ("demos.h5" if args.backend == "hdf5" else "demos")
        steps = build(path, args.episodes, args.task)
        t0 = time.perf_counter()
        with open_dataset(path) as reader:
            reader.load_arrays(["proxy_rewards", "true_rewards"], reader.episode_ids)
        baseline = time.perf_counter() - t0
        t0 = time.perf_counter()
        cfg = BrowseConfig(path, root / "site", previews=args.previews, frames=args.frames)
        res = browse(cfg)
        seconds = time.perf_counter() - t0
        files = [f for f in (root / "site").rglob("*") if f.is_file()]
        size = sum(f.stat().st_size for f in files)
        frames = sum(f.stat().st_size for f in files if f.suffix == ".jpg")
        print(
            json.dumps(
                {
                    "benchmark": "viewer_browse",
                    "task": args.task,
                    "backend": args.backend,
                    "episodes": res.episodes,
                    "steps": steps,
                    "with_frames": res.previews,
                    "frames": args.frames,
                    "seconds": round(seconds, 2),
                    "baseline_read_seconds": round(baseline, 3),
                    "ratio": round(seconds / baseline, 1),
                    "site_megabytes": round(size / 1e6, 1),
                    "frames_megabytes": round(frames / 1e6, 1),
                    "load_average_1min": os.getloadavg()[0],
                    "machine": machine(),
                },
                indent=2,
            )
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
