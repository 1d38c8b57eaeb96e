"""Video files of episodes: MP4 (H.264, through ffmpeg) and animated GIF.

:func:`write_video` encodes frames with imageio: MP4 through the ffmpeg binary
that the ``imageio-ffmpeg`` wheel ships (nothing is downloaded), GIF through
Pillow. The file appears complete or not at all: frames go to a temporary
file in the same folder, which replaces the target only once encoding ended.

:func:`video` is ``demokit video``: one stored episode, drawn with
:class:`~demokit.views.frames.EpisodeFrames`, one video frame per kept
observation (the reset frame and one per step).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit._optional import require_package
from demokit._options import setting
from demokit._paths import FILE_MARK, check_output_file
from demokit.datasets import open_dataset
from demokit.datasets.core.episode_ids import load_named_episode
from demokit.envs import resolve_task
from demokit.errors import ConfigError
from demokit.views.frames import EpisodeFrames, frame_indices

#: Most frames of one GIF (Pillow holds them all in memory before writing).
MAX_GIF_FRAMES = 5000
#: Suffixes :func:`write_video` understands.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".gif")


def check_video_path(path: str | os.PathLike[str]) -> Path:
    """``path`` as a Path, if its suffix is one of :data:`VIDEO_SUFFIXES`.

    Raises:
        ConfigError: On another suffix.
    """
    p = Path(path)
    if p.suffix.lower() not in VIDEO_SUFFIXES:
        raise ConfigError(
            f"Expected a video file name ending in .mp4 or .gif, got {str(p)!r}; "
            "e.g. --out episode.mp4"
        )
    return p


class VideoSink:
    """A video file being written, one frame at a time (.mp4 or .gif).

    Frames go to a temporary file in the target's folder; :meth:`close`
    replaces the target with it, :meth:`discard` (or leaving a ``with`` block
    with an exception) removes it, so the target is complete or untouched.

    Args:
        path: The file to write.
        fps: Playback frame rate (> 0).

    Raises:
        ConfigError: On a bad suffix or fps.
        MissingDependencyError: Without imageio or Pillow (``demokit[video]``).
    """

    def __init__(self, path: str | os.PathLike[str], fps: float) -> None:
        self.path = check_video_path(path)
        if not (float(fps) > 0 and np.isfinite(fps)):
            raise ConfigError(f"Expected a video frame rate > 0, got {fps}")
        self.fps = float(fps)
        self.frames = 0
        self.gif = self.path.suffix.lower() == ".gif"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.stem}.", suffix=self.path.suffix.lower(), dir=self.path.parent
        )
        os.close(fd)
        self._tmp = Path(tmp)
        self._writer: Any = None
        self._images: list[Any] = []
        self._palette: Any = None
        self._done = False
        try:
            if self.gif:
                self._image = require_package("PIL.Image", "video")
            else:
                iio = require_package("imageio.v2", "video")
                require_package("imageio_ffmpeg", "video")
                self._writer = iio.get_writer(
                    self._tmp,
                    format="FFMPEG",
                    fps=self.fps,
                    codec="libx264",
                    pixelformat="yuv420p",
                    macro_block_size=2,
                    quality=7,
                    ffmpeg_log_level="error",
                    output_params=["-metadata", f"comment={FILE_MARK}"],
                )
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise

    def append(self, frame: np.ndarray) -> None:
        """Add one ``(H, W, 3)`` uint8 frame (every frame of a file has the same size)."""
        rgb = np.asarray(frame, np.uint8)
        if self.gif:
            # Pillow writes a GIF in one go: the frames (a byte per pixel) wait in memory.
            if len(self._images) >= MAX_GIF_FRAMES:
                raise ConfigError(
                    f"Expected at most {MAX_GIF_FRAMES} frames in a GIF, got more; keep "
                    "fewer with --every N, or write an .mp4"
                )
            im = self._image.fromarray(rgb)
            if self._palette is None:  # one palette for every frame, from the first
                self._palette = im.quantize(colors=255, dither=0)
            self._images.append(im.quantize(palette=self._palette, dither=0))
        else:
            self._writer.append_data(rgb)
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and put it in place; returns its path."""
        if self._done:
            return self.path
        try:
            if self.frames == 0:
                raise ConfigError(f"Expected at least one frame to write to {self.path}, got none")
            if self.gif:
                self._images[0].save(
                    self._tmp,
                    format="GIF",
                    save_all=True,
                    append_images=self._images[1:],
                    duration=max(20, round(1000.0 / self.fps)),
                    loop=0,
                    optimize=False,
                    comment=FILE_MARK.encode(),
                )
                self._images.clear()
            else:
                self._writer.close()
            os.chmod(self._tmp, 0o644)
            os.replace(self._tmp, self.path)
        except BaseException:
            self.discard()
            raise
        self._done = True
        fsync_dir(self.path.parent)
        return self.path

    def discard(self) -> None:
        """Stop writing and remove the temporary file; the target is left as it was."""
        if self._done:
            return
        self._done = True
        self._images.clear()
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoSink:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def write_video(
    frames: Iterable[np.ndarray],
    path: str | os.PathLike[str],
    fps: float,
    progress: Callable[[int], None] | None = None,
) -> int:
    """Encode ``(H, W, 3)`` uint8 frames of one size into ``path`` (.mp4 or .gif).

    Args:
        frames: The frames, in order (an iterator is consumed as it is encoded).
        path: The file to write; replaced atomically.
        fps: Playback frame rate (> 0).
        progress: Called with the number of frames written so far.

    Returns:
        The number of frames written.

    Raises:
        ConfigError: On a bad suffix, a bad fps or no frames.
        MissingDependencyError: Without imageio (``demokit[video]``).
    """
    with VideoSink(path, fps) as sink:
        for frame in frames:
            sink.append(frame)
            if progress is not None:
                progress(sink.frames)
    return sink.frames


@dataclass(frozen=True)
class VideoConfig:
    """Settings of ``demokit video``.

    Attributes:
        dataset: The dataset (an mcap folder or a .h5 file).
        episode: The episode id.
        out: The video file (.mp4 or .gif).
        fps: Playback frame rate; ``None`` = the rate the episode was played at
            (its target fps, else the task's default) divided by ``every``.
        every: Keep every ``every``-th frame (the last frame is always kept).
        scale: Size factor of the frames (1 = the recorder window's view).
        caption: Draw the id, step and returns so far under the view.
        force: Replace ``out`` even if demokit did not write it (a video demokit wrote
            is replaced without it; see :mod:`demokit._paths`).
    """

    dataset: Path = setting(help="A dataset: an mcap directory or a .h5 file.")
    episode: str = setting(help="The episode id (see: demokit stats --episodes).")
    out: Path = setting(help="The video file: .mp4 (H.264) or .gif.")
    fps: float | None = setting(
        None, help="Playback rate.", shown="the rate it was played at, / --every"
    )
    every: int = setting(1, help="Keep every N-th frame (the last is kept).")
    scale: float = setting(1.0, help="Frame size factor (1 = the recorder's view).")
    caption: bool = setting(True, help="Show the id, step and both returns under the view.")
    force: bool = setting(False, help="Replace OUT even if demokit did not write it.")

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))

        out = check_output_file(check_video_path(self.out), "--out", self.force)
        object.__setattr__(self, "out", out)
        if self.fps is not None and not float(self.fps) > 0:
            raise ConfigError(f"Expected --fps > 0, got {self.fps}")
        if int(self.every) < 1:
            raise ConfigError(f"Expected --every >= 1, got {self.every}")
        if not (0 < float(self.scale) <= 8):
            raise ConfigError(f"Expected --scale in (0, 8], got {self.scale}")


@dataclass(frozen=True)
class VideoResult:
    """What :func:`video` wrote."""

    path: Path
    frames: int
    size: tuple[int, int]
    fps: float
    method: str


def played_fps(target_fps: float | None, task_id: str) -> float:
    """The rate an episode was played at: its target fps, else the task's default."""
    if target_fps:
        return float(target_fps)

    return float(resolve_task(task_id).default_fps)


def video(config: VideoConfig, progress: Callable[[int, int], None] | None = None) -> VideoResult:
    """Write one stored episode as a video (see the module docstring).

    Raises:
        DatasetError: The dataset cannot be read or has no such episode.
        ConfigError: On bad settings.
    """
    with open_dataset(config.dataset) as reader:
        episode = load_named_episode(reader, config.episode)
    fps = config.fps or played_fps(episode.metadata.target_fps, episode.metadata.task_id) / max(
        1, int(config.every)
    )
    total = len(frame_indices(episode.length, config.every))
    if config.out.suffix.lower() == ".gif" and total > MAX_GIF_FRAMES:
        raise ConfigError(
            f"Expected at most {MAX_GIF_FRAMES} frames in a GIF, got {total} for episode "
            f"{config.episode}; keep fewer with --every {total // MAX_GIF_FRAMES + 1}, "
            "or write an .mp4"
        )
    with EpisodeFrames(episode, scale=config.scale, caption=config.caption) as frames:
        n = write_video(
            frames.iter_rgb(config.every),
            config.out,
            fps,
            None if progress is None else (lambda done: progress(done, total)),
        )
        return VideoResult(config.out, n, frames.size, float(fps), frames.method)
