"""The episode store: one schema, two backends (``mcap`` and ``hdf5``), one interface.

>>> import tempfile, numpy as np
>>> from demokit.datasets import open_writer, open_dataset, EpisodeMetadata
>>> path = tempfile.mkdtemp() + "/demo"
>>> with open_writer(path, "demokit/MountainCarRR-v0") as w:
...     meta = EpisodeMetadata(w.next_episode_id(), "demokit/MountainCarRR-v0")
...     with w.begin_episode(meta, np.zeros(2, np.float32)) as ep:
...         for t in range(3):
...             ep.step(2, np.full(2, t, np.float32), -1.0, 0.0, False, t == 2)
>>> with open_dataset(path) as ds:
...     ds.episodes[0].length, ds.load_arrays(["actions"])["actions"].tolist()
(3, [2, 2, 2])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from demokit.datasets.backends import (
    backend_for_new_path,
    backend_names,
    detect_backend,
    existing_backend,
    get_backend,
)
from demokit.datasets.core.api import (
    DatasetReader,
    DatasetWriter,
    EpisodeInfo,
    EpisodeWriter,
    FlatArrays,
    Problem,
    Recovery,
    VerifyReport,
)
from demokit.datasets.core.schema import STATUSES, Episode, EpisodeMetadata, episode_checksum
from demokit.errors import DatasetError


def open_dataset(path: str | Path, verify: bool = False) -> DatasetReader:
    """Open the dataset at ``path`` for reading, whatever its backend.

    Args:
        path: The dataset.
        verify: Check every episode's checksum as it is loaded (the reader's
            :attr:`~DatasetReader.verify_reads`): damage raises
            :class:`~demokit.errors.IntegrityError` instead of reaching the caller.

    Raises:
        DatasetError: ``path`` is not a demokit dataset.
    """
    p = Path(path)
    reader = detect_backend(p).reader(p)
    reader.verify_reads = bool(verify)
    return reader


def open_writer(
    path: str | Path, task_id: str, backend: str | None = None, **backend_options: Any
) -> DatasetWriter:
    """Open the dataset at ``path`` for appending episodes of ``task_id``; create it if missing.

    Args:
        path: A directory (``mcap``) or a ``.h5``/``.hdf5`` file (``hdf5``).
        task_id: The task every episode of the dataset belongs to.
        backend: ``"mcap"`` or ``"hdf5"``; by default from an existing dataset, else from
            the path's suffix (``.h5``/``.hdf5`` -> hdf5, anything else -> mcap).
        **backend_options: Passed to the backend's writer: ``compression_level`` (both:
            zstd 1-22 for mcap chunks, gzip 0-9 for hdf5 frames; 1 by default), and for
            hdf5 ``merge_bytes`` and ``merge_growth`` (see
            :class:`~demokit.datasets.hdf5.backend.Hdf5DatasetWriter`).

    Raises:
        DatasetError: The dataset holds another task, another writer has it open, the
            path exists and is not a dataset of the asked backend, or an option is one
            the backend does not take (or out of its range).
    """
    p = Path(path)
    found = existing_backend(p)
    if backend is not None:
        b = get_backend(backend)
        if found is not None and found is not b:
            _raise_backend_mismatch(p, backend, found.name)
    else:
        b = found or backend_for_new_path(p)
    return b.open_writer(p, task_id, **backend_options)


def _raise_backend_mismatch(path: Path, asked: str, found: str) -> None:

    raise DatasetError(
        f"Expected a {asked} dataset at {path}, got a {found} dataset; "
        f"open it without backend= or convert it with: demokit convert {path} DST"
    )


__all__ = [
    "STATUSES",
    "DatasetReader",
    "DatasetWriter",
    "Episode",
    "EpisodeInfo",
    "EpisodeMetadata",
    "EpisodeWriter",
    "FlatArrays",
    "Problem",
    "Recovery",
    "VerifyReport",
    "backend_names",
    "episode_checksum",
    "get_backend",
    "open_dataset",
    "open_writer",
]
