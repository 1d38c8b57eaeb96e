"""A writer to be killed: streams synthetic episodes forever, reporting each finished one.

Run as ``python -m tests.datasets.kill_writer BACKEND PATH [images]``. Prints ``ready``
once the dataset is open and ``done <episode id>`` (flushed) after each
finished episode. Flushes every 20 ms so kills land between and during
flushes; the hdf5 writer merges after every episode so kills land in merges too.
"""

from __future__ import annotations

import sys
from pathlib import Path

from demokit.datasets import Episode
from demokit.datasets.core import _streaming
from demokit.datasets.hdf5.backend import Hdf5DatasetWriter
from demokit.datasets.mcap.backend import McapDatasetWriter
from tests.datasets.conftest import TASK, make_episode, stream_episode

EPISODE_LENGTH = 300
#: Frames big enough for the compressed-frame paths of both backends.
IMAGE = {"obs_shape": (96, 64, 3), "obs_dtype": "uint8"}


def episode(k: int, images: bool) -> Episode:
    """The ``k``-th episode the killed writer streams."""
    kwargs = IMAGE if images else {}
    return make_episode(f"ep-{k:06d}", length=EPISODE_LENGTH, seed=k, **kwargs)  # type: ignore[arg-type]


def main() -> None:
    backend, path = sys.argv[1], Path(sys.argv[2])
    images = sys.argv[3:] == ["images"]
    _streaming.FLUSH_INTERVAL_S = 0.02
    writer = Hdf5DatasetWriter(path, TASK) if backend == "hdf5" else McapDatasetWriter(path, TASK)
    print("ready", flush=True)
    while True:
        # The writer's own next id: it skips a file an earlier kill left before the
        # episode's first step (kept, since nothing proves it is demokit's).
        ep = episode(int(writer.next_episode_id().split("-")[1]), images)
        stream_episode(writer, ep, pace=0.0005)
        if isinstance(writer, Hdf5DatasetWriter):
            writer.merge()  # kills land in merges too
        print(f"done {ep.episode_id}", flush=True)


if __name__ == "__main__":
    main()
