"""The timeline of a ``demokit browse`` episode page: per-step data and a frame sprite.

A page shows one cursor position ``t`` (``0 <= t <= T``) at a time: frame and
observation ``t`` (the reset state, then the state after each step), and the
step taken from it (action ``t``, rewards ``t``, channels ``t``; none at
``t = T``), with the returns over the first ``t`` steps. The per-step arrays
are embedded whole, so every readout is the stored value of that step; only
the frames are subsampled: at most ``frames`` of them (every k-th, the last
always kept) go into one JPEG sprite sheet, and the page shows the kept frame
nearest the cursor.

>>> frame_plan(10, 4)
[0, 4, 8, 10]
>>> nearest([0, 4, 8, 10], 6)
4
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit.views.frames import EpisodeFrames, ViewCanvas, frame_indices

#: Most frames of one episode in its sprite sheet, unless ``--frames`` says otherwise.
DEFAULT_FRAMES = 32
#: JPEG quality of the sprite sheets.
JPEG_QUALITY = 75
#: Arrays with more values a step than this are left out of the page (named there).
PLOT_WIDTH_LIMIT = 16
#: Arrays with at most this many values a step get a plot for each (each its own scale).
SPLIT_WIDTH = 3

#: Colours of the lines of one plot, in order (the proxy, true, implicit order of
#: the reward plots matches the report's and stats' reading of them).
LINE_COLOURS = (
    "#1f77b4", "#2ca02c", "#d62728", "#9467bd", "#ff7f0e", "#8c564b",
    "#e377c2", "#17becf", "#bcbd22", "#7f7f7f",
)  # fmt: skip


def frame_plan(length: int, frames: int) -> list[int]:
    """The frames kept of an episode of ``length`` steps: every k-th, at most ``frames``.

    The first and the last frame are kept (one frame: the first); ``frames == 0`` keeps none.
    """
    if frames <= 0:
        return []
    if frames == 1 or length == 0:
        return [0]
    return frame_indices(length, max(1, math.ceil(length / (frames - 1))))


def nearest(kept: Sequence[int], t: int) -> int:
    """The kept frame nearest ``t`` (the earlier one on a tie); what the page does too."""
    i = bisect.bisect_left(kept, t)
    if i == 0:
        return kept[0]
    if i == len(kept):
        return kept[-1]
    before, after = kept[i - 1], kept[i]
    return before if t - before <= after - t else after


def exact_values(values: np.ndarray) -> list[Any]:
    """A stored array as JSON numbers that read back as the stored values.

    float32 values are written in their shortest float32 form (``0.1``, not
    ``0.10000000149011612``), booleans as 0/1; non-finite values become ``None``.
    """
    arr = np.asarray(values)
    if arr.dtype == np.bool_:
        return arr.astype(np.int8).tolist()
    if np.issubdtype(arr.dtype, np.integer):
        return arr.tolist()
    if arr.dtype == np.float32 or arr.dtype == np.float16:
        out: list[Any] = [float(str(v)) for v in arr.reshape(-1)]
    else:
        out = np.asarray(arr, np.float64).tolist()
    return [v if math.isfinite(v) else None for v in out]


def _columns(key: str, label: str, values: np.ndarray) -> list[dict[str, Any]]:
    """The series of one array, one per value of a row; a series' key names its readout."""
    arr = np.asarray(values)
    rows = arr.reshape(len(arr), int(np.prod(arr.shape[1:], dtype=np.int64)))
    if rows.shape[1] == 1 and arr.ndim == 1:
        return [{"key": key, "label": label, "values": exact_values(rows[:, 0])}]
    return [
        {"key": f"{key}[{j}]", "label": f"{label}[{j}]", "values": exact_values(rows[:, j])}
        for j in range(rows.shape[1])
    ]


def is_image(observations_row_shape: Sequence[int]) -> bool:
    """Observations of this row shape are pictures (Pinball's frames), not a vector to plot."""
    return len(observations_row_shape) >= 2


def step_data(
    arrays: Mapping[str, np.ndarray],
    action_names: Sequence[str],
    kept: Sequence[int],
    sprite: Mapping[str, Any] | None,
) -> dict[str, Any]:
    """The JSON of one episode's timeline from its stored arrays.

    Args:
        arrays: ``actions``, ``proxy_rewards``, ``true_rewards``, ``terminated``,
            ``truncated``, ``timestamps``, ``channel:<name>`` for each channel, and
            ``observations`` when they are a vector (left out when they are frames).
        action_names: Names of the task's discrete action indices.
        kept: The frames in the sprite sheet (empty: none).
        sprite: The sheet's file name, frame size and columns, or ``None``.
    """
    length = len(arrays["actions"])
    rewards: dict[str, Any] = {
        "id": "rewards",
        "title": "reward of the step",
        "rows": "steps",
        "series": [
            {"key": "proxy_rewards", "label": "proxy U",
             "values": exact_values(arrays["proxy_rewards"])},
            {"key": "true_rewards", "label": "true U*",
             "values": exact_values(arrays["true_rewards"])},
            {"key": "implicit_rewards", "label": "implicit I", "derived": "implicit"},
        ],
    }  # fmt: skip
    returns: dict[str, Any] = {
        "id": "returns",
        "title": "return over the steps before",
        "rows": "frames",
        "series": [
            {"key": "proxy_so_far", "label": "proxy U so far", "derived": "cumsum"},
            {"key": "true_so_far", "label": "true U* so far", "derived": "cumsum"},
            {"key": "implicit_so_far", "label": "implicit I so far", "derived": "cumsum"},
        ],
    }
    flags: list[dict[str, Any]] = []
    plots: list[dict[str, Any]] = []
    skipped: list[str] = []
    named = [("actions", "action", "steps")]
    if "observations" in arrays:
        named.insert(0, ("observations", "observation", "frames"))
    named += [(k, k.split(":", 1)[1], "steps") for k in sorted(arrays) if k.startswith("channel:")]
    for key, label, rows in named:
        arr = np.asarray(arrays[key])
        width = int(np.prod(arr.shape[1:], dtype=np.int64))
        if width > PLOT_WIDTH_LIMIT or not (
            np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_
        ):
            skipped.append(label)
            continue
        title = label if key in ("observations", "actions") else f"channel {label}"
        series = _columns(key, label, arr)
        group = [series] if len(series) > SPLIT_WIDTH else [[s] for s in series]
        for part in group:
            plot_id = key.replace(":", "-") + (part[0]["key"][len(key) :] if len(group) > 1 else "")
            plot: dict[str, Any] = {
                "id": plot_id,
                "rows": rows,
                "bool": arr.dtype == np.bool_,
                "series": part,
            }
            plot["title"] = title + (part[0]["key"][len(key) :] if len(group) > 1 else "")
            (flags if plot["bool"] else plots).append(plot)
    plots = [rewards, returns, *flags, *plots]  # event flags (Pinball's bumper) near the rewards
    for plot in plots:
        for k, s in enumerate(plot["series"]):
            s["colour"] = LINE_COLOURS[k % len(LINE_COLOURS)]
    ends = [
        {"key": name, "label": name, "values": exact_values(arrays[name])}
        for name in ("terminated", "truncated", "timestamps")
    ]
    return {
        "length": length,
        "plots": plots,
        "flags": ends,
        "action_names": list(action_names),
        "action_index": "channel:action_index" in arrays,
        "kept": list(kept),
        "sprite": None if sprite is None else dict(sprite),
        "unplotted": skipped,
    }


def write_sprite(images: Sequence[np.ndarray], path: Path) -> dict[str, Any]:
    """Lay ``images`` (same size) out in a grid and write it as one JPEG.

    Returns:
        The sheet's ``src`` (file name), frame ``width`` and ``height`` and ``columns``.
    """
    image_mod = require_package("PIL.Image", "video")
    h, w = images[0].shape[:2]
    cols = max(1, math.ceil(math.sqrt(len(images) * h / w)))
    rows = math.ceil(len(images) / cols)
    sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, cols)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = im
    image_mod.fromarray(sheet).save(path, "JPEG", quality=JPEG_QUALITY, optimize=True)
    return {"src": path.name, "width": w, "height": h, "columns": cols}


def episode_frames(
    reader: Any,
    episode: Any,
    episode_id: str,
    kept: Sequence[int],
    scale: float,
    simulators: Any,
) -> list[np.ndarray]:
    """The kept frames of one episode, drawn with the recorder's view.

    Args:
        reader: The dataset.
        episode: The loaded episode when its observations are a vector (drawn with
            :class:`~demokit.views.frames.EpisodeFrames`, which rebuilds Hopper's
            state), or ``None`` when they are stored frames: then only the kept
            rows are read.
        episode_id: Its id.
        kept: The frames to draw.
        scale: Size factor (1 = the recorder's view).
        simulators: Tasks to borrow.
    """
    if episode is not None:
        with EpisodeFrames(episode, scale, simulators=simulators) as frames:
            return [frames.rgb(t) for t in kept]
    first = reader.load_range(episode_id, "observations", kept[0], kept[0] + 1)
    canvas = ViewCanvas(reader.task_id, tuple(first.shape[1:]), scale)
    out = []
    for t in kept:  # a stored frame is drawn from itself alone, as replay draws it
        rows = first if t == kept[0] else reader.load_range(episode_id, "observations", t, t + 1)
        out.append(canvas.rgb(None, rows[0]))
    return out
