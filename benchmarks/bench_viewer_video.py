"""Video encode speed: frames per second of ``demokit video`` for MP4 and GIF.

Records one scripted Hopper-RR episode capped at ``--steps`` steps (and one
Mountain Car-RR episode), then times drawing its frames alone (the baseline,
in the same run) and drawing plus encoding them as MP4 (H.264 through the
ffmpeg binary of imageio-ffmpeg) and as GIF (Pillow). ``ratio`` is
encode-and-draw time over draw time.

Run: ``python benchmarks/bench_viewer_video.py``; prints one JSON object.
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


def main() -> None:
    from demokit.datasets import open_dataset
    from demokit.recorder.record import RecordConfig, record
    from demokit.views.frames import EpisodeFrames
    from demokit.views.video import write_video

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-video-"))
    out: dict[str, object] = {"benchmark": "viewer_video"}
    try:
        for task, name in (("hopper-rr", "hopper.h5"), ("mountaincar-rr", "mc")):
            path = root / name
            record(
                RecordConfig(task, out=path, agent="scripted", episodes=1, seed=1, skill=1.0,
                             max_steps=args.steps)
            )  # fmt: skip
            with open_dataset(path) as reader:
                episode = reader.load_episode(reader.episode_ids[0])
            row: dict[str, object] = {"frames": episode.length + 1}
            with EpisodeFrames(episode, caption=True) as frames:
                row["size"] = list(frames.size)
                t0 = time.perf_counter()
                for _ in frames.iter_rgb():
                    pass
                draw = time.perf_counter() - t0
                row["draw_fps"] = round(frames.count / draw, 1)
                for suffix in ("mp4", "gif"):
                    target = root / f"{name}.{suffix}"
                    t0 = time.perf_counter()
                    n = write_video(frames.iter_rgb(), target, 30.0)
                    seconds = time.perf_counter() - t0
                    row[f"{suffix}_fps"] = round(n / seconds, 1)
                    row[f"{suffix}_ratio"] = round(seconds / draw, 2)
                    row[f"{suffix}_kilobytes"] = round(target.stat().st_size / 1e3, 1)
            out[task] = row
        out["load_average_1min"] = os.getloadavg()[0]
        out["machine"] = machine()
        print(json.dumps(out, indent=2))
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
