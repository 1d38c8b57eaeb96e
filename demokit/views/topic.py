"""Frames drawn while an episode is written, for an mcap file's ``/render`` topic.

``demokit record --render`` and ``demokit convert --render`` hand
:class:`TopicRenderers` to the mcap writer: each episode's frames are drawn
with the task's view (:class:`~demokit.views.frames.EpisodeFrames`, as
``demokit video`` draws them), a batch of steps at a time, encoded as PNG and
stored as ``foxglove.CompressedImage`` messages beside the steps (see
:mod:`demokit.datasets.mcap._filewriter`). One frame per observation: the reset
frame, then one per step, each at its step's time.

PNG, one frame a step, at the view's size: the views are flat colours, which
PNG keeps exactly in about a third of JPEG's bytes (``python
docs/img/make_foxglove_picture.py --measure`` prints the numbers), and a frame
a step lets Foxglove's cursor land on any step.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.errors import ConfigError
from demokit.views.frames import EpisodeFrames, Simulators
from demokit.views.keymaps import default_keymap

#: The encoding of the rendered frames (``foxglove.CompressedImage.format``).
IMAGE_FORMAT = "png"
#: Zlib level of the PNG frames (Pillow's default).
PNG_LEVEL = 6


def encode_png(rgb: np.ndarray, level: int = PNG_LEVEL) -> bytes:
    """An ``(H, W, 3)`` uint8 frame as PNG bytes."""
    image = require_package("PIL.Image", "video")
    out = io.BytesIO()
    image.fromarray(np.ascontiguousarray(rgb, np.uint8)).save(out, "PNG", compress_level=level)
    return out.getvalue()


def check_renderable(task_id: str) -> None:
    """Refuse a task whose episodes already carry their frames (Video Pinball-RR).

    Raises:
        ConfigError: On such a task.
        MissingDependencyError: Without pygame or Pillow (``demokit[video]``).
    """
    if default_keymap(task_id).play.frames == "stored":
        raise ConfigError(
            f"Expected a task drawn from its state for --render (Mountain Car-RR, Hopper-RR), "
            f"got {task_id}, whose episodes store their frames already (the /observation "
            "topic, foxglove.RawImage); drop --render"
        )
    require_package("pygame", "video")
    require_package("PIL.Image", "video")


class _EpisodeRenderer:
    """One episode's frames, drawn batch by batch (see ``FrameRenderer``)."""

    image_format = IMAGE_FORMAT

    def __init__(self, metadata: EpisodeMetadata, obs0: np.ndarray, simulators: Simulators) -> None:
        self._metadata = metadata
        self._last = np.asarray(obs0)
        self._simulators = simulators
        self._drawn = False

    def frames(self, arrays: Mapping[str, np.ndarray] | None) -> list[bytes]:
        # The batch as an episode that starts at the observation before it: frame t of
        # that piece is the batch's step t (the reset frame when nothing is drawn yet).
        n = 0 if arrays is None else len(arrays["actions"])
        if arrays is None:
            steps: dict[str, Any] = {k: np.empty((0,)) for k in _STEP_ARRAYS}
            channels: dict[str, np.ndarray] = {}
            observations = self._last[None]
        else:
            steps = {k: arrays[k] for k in _STEP_ARRAYS}
            channels = {
                k.removeprefix("channel:"): v for k, v in arrays.items() if k.startswith("channel:")
            }
            observations = np.concatenate([self._last[None], arrays["observations"]])
        piece = Episode(
            observations=observations, metadata=self._metadata, channels=channels, **steps
        )
        first = 0 if not self._drawn else 1
        with EpisodeFrames(piece, simulators=self._simulators) as drawn:
            out = [encode_png(drawn.rgb(t)) for t in range(first, n + 1)]
        self._last = observations[-1]
        self._drawn = True
        return out

    def close(self) -> None:
        """Nothing to release: the simulators belong to :class:`TopicRenderers`."""


_STEP_ARRAYS = ("actions", "proxy_rewards", "true_rewards", "terminated", "truncated", "timestamps")


class TopicRenderers:
    """The ``render`` option of an mcap writer: a frame drawer for each episode.

    Call it with an episode's metadata and reset observation for that episode's
    ``FrameRenderer``. Close it (or use it as a context manager) to close the
    simulator Hopper-RR's frames are drawn with.

    Args:
        task_id: The task of the episodes (checked with :func:`check_renderable`).
    """

    def __init__(self, task_id: str) -> None:
        check_renderable(task_id)
        self._simulators = Simulators()

    def __call__(self, metadata: EpisodeMetadata, obs0: np.ndarray) -> _EpisodeRenderer:
        return _EpisodeRenderer(metadata, obs0, self._simulators)

    def close(self) -> None:
        """Close the simulators made for drawing."""
        self._simulators.close()

    def __enter__(self) -> TopicRenderers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
