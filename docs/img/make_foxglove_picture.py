"""Draw what Foxglove shows of an mcap episode recorded with ``--render``; measure the topic.

Run from the repository root: ``python docs/img/make_foxglove_picture.py``. It records one
scripted Hopper-RR and one Mountain Car-RR episode with ``--render`` in a temporary folder,
reads each episode file back -- the ``/render`` frames decoded by demokit's image decoder,
the ``/step`` messages by the ``mcap`` package and protobuf, from the schema stored in the
file, as Foxglove decodes them -- and lays out one frame beside a plot of a channel over
time, with the cursor at that frame's time, the way Foxglove's Image and Plot panels show
them (``foxglove-hopper.png``, ``foxglove-mountaincar.png``). It is a drawing made from the
file, not a screenshot of Foxglove.

``python docs/img/make_foxglove_picture.py --measure`` prints JSON instead: episode file
bytes without and with ``--render``, recording time of both, and bytes and encoding time
a frame for PNG (zlib level 6, what ``--render`` writes, and level 1) and JPEG (quality 80)
of the same frames.
"""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from demokit.cli import main as demokit
from demokit.datasets import open_dataset
from demokit.datasets.mcap._records import RENDER_TOPIC, STEP_TOPIC
from demokit.datasets.mcap._scanner import rendered_frames

HERE = Path(__file__).resolve().parent
#: Per task: the seed, the /step field plotted and its label.
TASKS = {
    "hopper-rr": (2, "ankle_angle", "ankle angle (rad)"),
    "mountaincar-rr": (0, "position", "car position"),
}
BG, PANEL, BAR, TEXT, DIM, ACCENT = "#15151a", "#1e1e24", "#27272f", "#e4e4ea", "#9a9aa6", "#6f3be8"


def record(task: str, out: Path, *extra: str, episodes: int = 1) -> float:
    """Record scripted episodes; returns the seconds it took."""
    seed = TASKS[task][0]
    args = ["record", task, "--agent", "scripted", "--episodes", str(episodes)]
    start = time.perf_counter()
    if demokit([*args, "--seed", str(seed), "--out", str(out), *extra]) != 0:
        raise SystemExit(f"demokit {' '.join(args)} failed")
    return time.perf_counter() - start


def episode_files(dataset: Path) -> list[Path]:
    with open_dataset(dataset) as ds:
        return [dataset / "episodes" / info.location for info in ds.episodes]


def step_field(path: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Log times (s) and one field of the file's /step messages, decoded as Foxglove does."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    times, values = [], []
    step_class: Any = None
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=[STEP_TOPIC]):
            if step_class is None:
                assert schema is not None
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                step_class = message_factory.GetMessageClass(
                    pool.FindMessageTypeByName(schema.name)
                )
            times.append(message.log_time * 1e-9)
            values.append(getattr(step_class.FromString(message.data), name))
    return np.asarray(times), np.asarray(values, np.float64)


def picture(task: str, file: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, field, label = TASKS[task]
    frames = rendered_frames(file)
    times, values = step_field(file, field)
    t0 = frames[0][0]
    cursor = round(0.6 * (len(frames) - 1))
    at, frame = frames[cursor]
    end = max(times[-1], at) - t0

    fig = plt.figure(figsize=(12.8, 5.6), dpi=100, facecolor=BG)
    grid = fig.add_gridspec(2, 2, height_ratios=[14, 1], width_ratios=[1, 1.15],
                            left=0.01, right=0.99, top=0.9, bottom=0.05,
                            wspace=0.06, hspace=0.22)  # fmt: skip
    fig.text(0.01, 0.955, f"{file.name}   (drawn from the file's topics, not a Foxglove "
             "screenshot)", color=DIM, fontsize=10, va="center")  # fmt: skip

    image = fig.add_subplot(grid[0, 0])
    image.imshow(frame)
    image.set_xticks([]), image.set_yticks([])
    for side in image.spines.values():
        side.set_color(BAR)
    image.set_title(f"Image   {RENDER_TOPIC}   (foxglove.CompressedImage, frame {cursor})",
                    color=TEXT, fontsize=10, loc="left", backgroundcolor=BAR)  # fmt: skip

    plot = fig.add_subplot(grid[0, 1], facecolor=PANEL)
    plot.plot(times - t0, values, color="#4e98e2", lw=1.6, label=f"{STEP_TOPIC}.{field}")
    plot.axvline(at - t0, color=ACCENT, lw=1.2)
    plot.set_xlim(0, end)
    plot.set_xlabel("time since the episode start (s)", color=DIM, fontsize=9)
    plot.set_ylabel(label, color=DIM, fontsize=9)
    plot.tick_params(colors=DIM, labelsize=8)
    plot.grid(color=BAR, lw=0.6)
    for side in plot.spines.values():
        side.set_color(BAR)
    legend = plot.legend(loc="upper left", fontsize=9, facecolor=PANEL, edgecolor=BAR)
    for text in legend.get_texts():
        text.set_color(TEXT)
    plot.set_title(f"Plot   {STEP_TOPIC}.{field}", color=TEXT, fontsize=10, loc="left",
                   backgroundcolor=BAR)  # fmt: skip

    bar = fig.add_subplot(grid[1, :], facecolor=BAR)
    bar.set_xlim(0, end)
    bar.set_ylim(0, 1)
    bar.axvspan(0, at - t0, color="#3a3a46")
    bar.axvline(at - t0, color=ACCENT, lw=2)
    bar.set_yticks([])
    bar.tick_params(colors=DIM, labelsize=8)
    bar.text(0.005, 0.5, f"{at - t0:.3f} s / {end:.3f} s", transform=bar.transAxes,
             color=TEXT, fontsize=9, va="center")  # fmt: skip
    for side in bar.spines.values():
        side.set_visible(False)
    fig.savefig(png, facecolor=BG)
    plt.close(fig)
    print(f"wrote {png}")


def measure(work: Path) -> dict[str, Any]:
    from PIL import Image

    out: dict[str, Any] = {}
    for task in TASKS:
        plain, rendered = work / f"{task}-plain", work / f"{task}-render"
        seconds = record(task, plain, episodes=3)
        seconds_render = record(task, rendered, "--render", episodes=3)
        frames = [f for file in episode_files(rendered) for _, f in rendered_frames(file)]
        formats: dict[str, Any] = {}
        choices: list[tuple[str, dict[str, Any]]] = [
            ("png", {"format": "PNG", "compress_level": 6}),
            ("png_level_1", {"format": "PNG", "compress_level": 1}),
            ("jpeg", {"format": "JPEG", "quality": 80}),
        ]
        for name, options in choices:
            sizes = []
            start = time.perf_counter()
            for frame in frames:
                buf = io.BytesIO()
                Image.fromarray(frame).save(buf, **options)
                sizes.append(len(buf.getvalue()))
            formats[name] = {
                "bytes_per_frame": round(float(np.mean(sizes))),
                "encode_ms_per_frame": round((time.perf_counter() - start) / len(frames) * 1e3, 2),
            }
        bytes_plain = sum(f.stat().st_size for f in episode_files(plain))
        bytes_render = sum(f.stat().st_size for f in episode_files(rendered))
        out[task] = {
            "episodes": 3,
            "frames": len(frames),
            "frame_size": list(frames[0].shape[1::-1]),
            "file_bytes": bytes_plain,
            "file_bytes_render": bytes_render,
            "render_bytes_per_frame": round((bytes_render - bytes_plain) / len(frames)),
            "record_s": round(seconds, 2),
            "record_s_render": round(seconds_render, 2),
            "formats": formats,
        }
    return out


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if "--measure" in sys.argv[1:]:
            print(json.dumps(measure(work), indent=2))
            return
        for task in TASKS:
            record(task, work / task, "--render", "--fps", "60")  # times as a person's play
            file = episode_files(work / task)[0]
            picture(task, file, HERE / f"foxglove-{task.removesuffix('-rr')}.png")


if __name__ == "__main__":
    main()
