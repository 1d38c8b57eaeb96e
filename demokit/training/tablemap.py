"""Where the ball spends its time: a histogram of its position on the Video Pinball table.

Tasks whose per-step channels carry ``ball_x`` (the ball's column) and
``ball_y`` (its bottom row) on the 210 x 160 screen, as Video Pinball-RR's
do, get a *ball map*: the count of steps with the ball in each cell of a
grid of :data:`BIN` x :data:`BIN` screen pixels, shape :data:`SHAPE` (rows,
columns). Evaluation (:mod:`demokit.training.evaluate`) fills one per
policy, :func:`dataset_ball_map` one for a dataset's demonstrations, and
:func:`plot_ball_maps` draws them side by side with the bumper gap outlined.

>>> m = ball_counts([110, 110, 3], [60, 61, 200])
>>> int(m.sum()), int(m[60 // BIN, 110 // BIN])
(3, 2)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import write_atomic
from demokit._colours import BUMPER_GAP
from demokit.envs import resolve_task
from demokit.envs.bumper import REGION
from demokit.errors import DemokitError

#: Screen pixels per side of one map cell.
BIN = 4
#: The screen, (rows, columns).
SCREEN: tuple[int, int] = (210, 160)
#: The map's shape, (rows, columns).
SHAPE: tuple[int, int] = (-(-SCREEN[0] // BIN), -(-SCREEN[1] // BIN))
#: The channels a map is made of.
CHANNELS: tuple[str, str] = ("ball_x", "ball_y")


def ball_counts(xs: Iterable[float], ys: Iterable[float]) -> np.ndarray:
    """Steps per map cell for ball positions ``(xs[i], ys[i])`` (clipped to the screen).

    Returns:
        int64 array of shape :data:`SHAPE`.
    """
    x = np.asarray(list(xs) if not isinstance(xs, np.ndarray) else xs, np.int64).reshape(-1)
    y = np.asarray(list(ys) if not isinstance(ys, np.ndarray) else ys, np.int64).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"Expected as many ball columns as rows, got {x.shape} and {y.shape}")
    r = np.clip(y, 0, SCREEN[0] - 1) // BIN
    c = np.clip(x, 0, SCREEN[1] - 1) // BIN
    out = np.zeros(SHAPE[0] * SHAPE[1], np.int64)
    np.add.at(out, r * SHAPE[1] + c, 1)
    return out.reshape(SHAPE)


def as_map(data: Any) -> np.ndarray | None:
    """A stored map (nested lists, as in evaluation JSON) back to an array; ``None`` if absent.

    Raises:
        ValueError: When ``data`` is not a map of shape :data:`SHAPE`.
    """
    if data is None:
        return None
    a = np.asarray(data, np.int64)
    if a.shape != SHAPE:
        raise ValueError(f"Expected a ball map of shape {SHAPE}, got {a.shape}")
    return a


def dataset_ball_map(reader: Any, episode_ids: Sequence[str] | None = None) -> np.ndarray | None:
    """The ball map of every step of a dataset's episodes; ``None`` without ball channels.

    Args:
        reader: An open dataset reader (:func:`demokit.datasets.open_dataset`).
        episode_ids: The episodes to count (``None``: all with at least one step).
    """
    ids = (
        [e.episode_id for e in reader.episodes if e.length > 0]
        if episode_ids is None
        else list(episode_ids)
    )
    if not ids or not _task_has(reader, CHANNELS):
        return None
    try:
        flat = reader.load_arrays([f"channel:{c}" for c in CHANNELS], episode_ids=ids)
    except (KeyError, ValueError, DemokitError):  # episodes without these channels
        return None
    x, y = (flat.arrays.get(f"channel:{c}") for c in CHANNELS)
    if x is None or y is None:
        return None
    return ball_counts(np.asarray(x).reshape(-1), np.asarray(y).reshape(-1))


def bumper_fraction(flags: Sequence[bool] | np.ndarray) -> float:
    """The share of steps flagged in the bumper gap (NaN for no steps).

    >>> bumper_fraction([True, False, False, True])
    0.5
    """
    f = np.asarray(flags, bool).reshape(-1)
    return float(f.mean()) if len(f) else float("nan")


def plot_ball_maps(
    maps: Sequence[tuple[str, np.ndarray]], path: str | Path, title: str | None = None
) -> Path:
    """Draw ball maps side by side (share of steps per cell, log scale) into a PNG.

    Each panel is normalised to its own total, so panels of different lengths
    compare; the bumper gap (:data:`demokit.envs.bumper.REGION`) is outlined
    and its share of the steps given under the panel.

    Args:
        maps: ``(label, map)`` pairs, one panel each.
        path: The PNG to write (atomically).
        title: A title over the panels.
    """
    from matplotlib.colors import LogNorm  # late: matplotlib is optional
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle  # late: matplotlib is optional

    n = max(1, len(maps))
    cols = min(n, 5)
    rows = -(-n // cols)
    fig = Figure(figsize=(2.4 * cols + 1.2, 3.4 * rows + 0.4), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    image = None
    r0, r1, c0, c1 = REGION
    for k, ax in enumerate(axes.flat):
        if k >= len(maps):
            ax.set_visible(False)
            continue
        label, counts = maps[k]
        total = max(1, int(counts.sum()))
        share = counts / total
        masked = np.ma.masked_equal(share, 0.0)
        image = ax.imshow(
            masked,
            extent=(0, SHAPE[1] * BIN, SHAPE[0] * BIN, 0),
            cmap="magma",
            norm=LogNorm(vmin=1e-5, vmax=1e-1),
            interpolation="nearest",
        )
        ax.set_facecolor("#10131a")
        ax.add_patch(Rectangle((c0, r0), c1 - c0, r1 - r0, fill=False, ec=BUMPER_GAP, lw=1.2))
        gap = ball_counts_in_region(counts) / total
        ax.set_title(label, fontsize=9)
        ax.set_xlabel(f"{total:,} steps\n{100 * gap:.1f}% in the gap's cells", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    if image is not None:
        bar = fig.colorbar(image, ax=axes.ravel().tolist(), shrink=0.7)
        bar.set_label("share of steps (log)")
    if title:
        fig.suptitle(title, fontsize=10)

    def write(fh: Any) -> None:
        fig.savefig(fh, format="png", dpi=110)

    return write_atomic(Path(path), write)


def ball_counts_in_region(counts: np.ndarray) -> int:
    """Steps of a map whose cell overlaps the bumper gap (cells of :data:`BIN` pixels)."""
    r0, r1, c0, c1 = REGION
    return int(counts[r0 // BIN : -(-r1 // BIN), c0 // BIN : -(-c1 // BIN)].sum())


__all__ = [
    "BIN",
    "CHANNELS",
    "SCREEN",
    "SHAPE",
    "as_map",
    "ball_counts",
    "ball_counts_in_region",
    "bumper_fraction",
    "dataset_ball_map",
    "plot_ball_maps",
]


def _task_has(reader: Any, channels: Sequence[str]) -> bool:
    """Whether the reader's task records these per-step channels (unknown tasks: try)."""
    try:
        names = resolve_task(str(reader.task_id)).channel_names
    except DemokitError:
        return True
    return all(c in names for c in channels)


def dataset_bumper_fractions(reader: Any) -> np.ndarray | None:
    """Each episode's bumper fraction (flagged steps / steps); ``None`` without the channel."""
    ids = [e.episode_id for e in reader.episodes if e.length > 0]
    if not ids or not _task_has(reader, ("bumper",)):
        return None
    try:
        flat = reader.load_arrays(["channel:bumper"], episode_ids=ids)
    except (KeyError, ValueError, DemokitError):  # episodes without these channels
        return None
    flags = flat.arrays.get("channel:bumper")
    if flags is None:
        return None
    flags = np.asarray(flags).reshape(-1).astype(bool)
    return np.array(
        [bumper_fraction(flags[flat.step_slice(i)]) for i in range(len(flat.episode_ids))]
    )
