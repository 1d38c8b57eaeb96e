"""A writer to be killed in the middle of an hdf5 merge, at a chosen phase.

Run as ``python -m tests.datasets.kill_merge PATH PHASE``. Writes and merges two
episodes, streams three more (printing ``done <episode id>`` after each), then
merges them and stops (prints ``stop`` and sleeps) at ``PHASE``:

- ``append``: h5py has appended everything, nothing is durable yet;
- ``apply``: the undo file is complete and one changed page of the file's
  original bytes has been written over, the others not;
- ``applied``: every changed page is written, the undo file not yet removed.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from demokit.datasets.hdf5 import _undo as _hdf5undo
from demokit.datasets.hdf5.backend import Hdf5DatasetWriter
from tests.datasets.conftest import TASK, make_episode, stream_episode

#: Episodes in the main file before the merge that is cut off, and in that merge.
BEFORE, MERGED = 2, 3


def episode_id(k: int) -> str:
    return f"ep-{k:06d}"


def _stop() -> None:
    print("stop", flush=True)
    time.sleep(120)


def main() -> None:
    path, phase = Path(sys.argv[1]), sys.argv[2]
    writer = Hdf5DatasetWriter(path, TASK)
    for k in range(BEFORE):
        stream_episode(writer, make_episode(episode_id(k), length=40, seed=k))
    writer.merge()
    for k in range(BEFORE, BEFORE + MERGED):
        stream_episode(writer, make_episode(episode_id(k), length=40, seed=k))
        print(f"done {episode_id(k)}", flush=True)
    commit = _hdf5undo.PagedFile.commit
    pwrite = os.pwrite

    def cut_commit(self: _hdf5undo.PagedFile, undo: Any, folder: Path) -> None:
        if phase == "append":
            _stop()
        written = 0

        def cut_pwrite(fd: int, data: Any, offset: int) -> int:
            nonlocal written
            if offset < self.base:  # a changed page written over the original bytes
                if written == 1:
                    _stop()
                written += 1
            return pwrite(fd, data, offset)

        os.pwrite = cut_pwrite if phase == "apply" else pwrite
        commit(self, undo, folder)
        os.pwrite = pwrite
        if phase == "applied":
            _stop()

    _hdf5undo.PagedFile.commit = cut_commit  # type: ignore[method-assign]
    writer.merge()
    print("merged", flush=True)


if __name__ == "__main__":
    main()
