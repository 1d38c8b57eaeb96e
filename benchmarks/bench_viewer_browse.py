"""``demokit browse`` on a large Hopper-RR dataset: seconds to write the whole site.

Records 40 scripted Hopper-RR episodes, then repeats them under new ids until
the dataset holds ``--episodes`` (3,835 by default), in ``--backend`` (mcap
by default: it is written fastest), and times
:func:`demokit.viewer.browse.browse` with the default settings (every episode
listed and given a page, 24 sampled previews).

Baseline in the same run: reading what the site shows, the index and every
episode's reward arrays (``load_arrays(["proxy_rewards", "true_rewards"])``),
which no browser of the data can skip. ``ratio`` is browse/baseline; the time
of the previews alone is reported too.

Run: ``python benchmarks/bench_viewer_browse.py [--episodes 3835] [--previews 24]``;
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

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def build(path: Path, count: int) -> int:
    """A Hopper dataset of ``count`` episodes (40 recorded ones, repeated); its steps."""
    from demokit.datasets import open_dataset, open_writer
    from demokit.recorder.record import RecordConfig, record

    seed_path = path.with_name("seed")
    record(RecordConfig("hopper-rr", out=seed_path, agent="scripted", episodes=40, seed=0))
    with open_dataset(seed_path) as reader:
        seeds = [reader.load_episode(e) for e in reader.episode_ids]
    steps = 0
    with open_writer(path, "demokit/HopperRR-v0") as writer:
        for k in range(count):
            ep = seeds[k % len(seeds)]
            writer.add_episode(ep.with_metadata(episode_id=f"ep-{k:06d}"))
            steps += ep.length
    return steps


def main() -> None:
    from demokit.datasets import open_dataset
    from demokit.viewer.browse import BrowseConfig, browse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3835)
    parser.add_argument("--previews", type=int, default=24)
    parser.add_argument("--backend", choices=("mcap", "hdf5"), default="mcap")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-browse-"))
    try:
        path = root / ("hopper.h5" if args.backend == "hdf5" else "hopper")
        steps = build(path, args.episodes)
        t0 = time.perf_counter()
        with open_dataset(path) as reader:
            reader.load_arrays(["proxy_rewards", "true_rewards"], reader.episode_ids)
        baseline = time.perf_counter() - t0
        stages: dict[str, float] = {}
        last = [time.perf_counter()]

        def progress(stage: str, done: int, total: int) -> None:
            now = time.perf_counter()
            stages[stage] = stages.get(stage, 0.0) + now - last[0]
            last[0] = now

        t0 = last[0] = time.perf_counter()
        res = browse(BrowseConfig(path, root / "site", previews=args.previews), progress)
        seconds = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in (root / "site").rglob("*") if f.is_file())
        print(
            json.dumps(
                {
                    "benchmark": "viewer_browse",
                    "backend": args.backend,
                    "episodes": res.episodes,
                    "steps": steps,
                    "previews": res.previews,
                    "seconds": round(seconds, 2),
                    "previews_seconds": round(stages.get("previews", 0.0), 2),
                    "baseline_read_seconds": round(baseline, 3),
                    "ratio": round(seconds / baseline, 1),
                    "site_megabytes": round(size / 1e6, 1),
                    "load_average_1min": os.getloadavg()[0],
                    "cpu_count": os.cpu_count(),
                },
                indent=2,
            )
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
