"""The hdf5 dataset file: its root attributes, its index and the helpers that open it.

Shared by the backend's reader and writer (:mod:`demokit.datasets.hdf5_backend`)
and the merge (:mod:`demokit.datasets._hdf5merge`); the layout of the file is
described there.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit.errors import DatasetError, IntegrityError

BACKEND = "hdf5"
FORMAT = "demokit-dataset"
#: The version new hdf5 files get. ``"2"``: no group per episode (the index locates
#: every episode's rows); ``"1"`` files also hold ``/episodes/<id>`` groups of views.
FILE_VERSION = "2"
#: The versions this demokit reads (and appends to, keeping their version).
READABLE_VERSIONS = ("1", "2")
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def h5py_module() -> Any:
    """h5py, imported when first needed."""
    import h5py

    return h5py


def journal_dir(path: Path) -> Path:
    """The journal folder next to a dataset file: ``NAME.h5.journal``."""
    return path.with_name(path.name + ".journal")


def lock_path(path: Path) -> Path:
    """The writer's lock file next to a dataset file: ``NAME.h5.lock``."""
    return path.with_name(path.name + ".lock")


def is_dataset(path: Path) -> bool:
    """Whether ``path`` is a demokit hdf5 file (checks the signature, not the contents)."""
    if not path.is_file():
        return False
    try:
        with open(path, "rb") as f:
            return f.read(8) == _HDF5_SIGNATURE
    except OSError:
        return False


def open_h5(path: Path, mode: str = "r") -> Any:
    """The HDF5 file at ``path``, or IntegrityError if it is damaged."""
    h5py = h5py_module()
    try:
        return h5py.File(path, mode, rdcc_nbytes=64 << 20, locking=False)
    except OSError as exc:
        raise IntegrityError(
            f"Expected a readable HDF5 file at {path}, got {str(exc).splitlines()[0]}; "
            "the file is damaged or truncated (restore it, or re-convert it from its source)"
        ) from exc


def check_root(f: Any, path: Path) -> str:
    """The task id of a demokit hdf5 file, after checking its root attributes."""
    attrs = f.attrs
    if attrs.get("format") != FORMAT or attrs.get("backend") != BACKEND:
        raise DatasetError(
            f"Expected a demokit hdf5 dataset at {path}, got an HDF5 file without demokit "
            "attributes; choose another path"
        )
    version, task_id = (plain(attrs.get(k)) for k in ("schema_version", "task_id"))
    if version not in READABLE_VERSIONS:
        raise DatasetError(
            f"Expected schema_version in {list(READABLE_VERSIONS)} in {path}, got {version!r}; "
            "this dataset was written by another version of demokit: read it with that version"
        )
    if not isinstance(task_id, str) or not task_id:
        raise IntegrityError(f"Expected a task_id (a task name) in {path}, got {task_id!r}")
    return task_id


def plain(value: Any) -> Any:
    """An attribute as a plain Python value (bytes decoded, numpy scalars unwrapped)."""
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    return value.item() if isinstance(value, np.generic) else value


def file_version(f: Any) -> str:
    """The schema version of an open (checked) dataset file: ``"1"`` or ``"2"``."""
    return str(plain(f.attrs.get("schema_version")))


def array_path(name: str) -> str:
    """Where array ``name`` (``actions``, ``channel:<name>``...) lies in the file."""
    if name.startswith("channel:"):
        return "data/channels/" + name[len("channel:") :]
    return "data/" + name


def create_empty(path: Path, task_id: str, version: str = FILE_VERSION) -> None:
    """A new dataset file without episodes (through a temporary file and ``os.replace``)."""
    tmp = path.with_name(f".{path.name}.new-{os.getpid()}.tmp")
    with h5py_module().File(tmp, "w", locking=False) as f:
        f.attrs["format"] = FORMAT
        f.attrs["backend"] = BACKEND
        f.attrs["schema_version"] = version
        f.attrs["task_id"] = task_id
        f.attrs["layout"] = ""
        f.attrs["created"] = time.time()
        init_index(f, version)
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def init_index(f: Any, version: str) -> None:
    """The empty index datasets (and, in version 1 files, the episodes group)."""
    h5py = h5py_module()
    g = f.require_group("index")
    s = h5py.string_dtype()
    g.create_dataset("episode_id", (0,), dtype=s, maxshape=(None,), chunks=(1024,))
    g.create_dataset("info", (0,), dtype=s, maxshape=(None,), chunks=(256,))
    g.create_dataset("step_offset", data=np.zeros(1, np.int64), maxshape=(None,), chunks=(1024,))
    if version == "1":
        f.require_group("episodes")


def fsync_file(path: Path) -> None:
    """fsync the file at ``path``."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
