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
from demokit.datasets.schema import SCHEMA_VERSION, check_schema_version
from demokit.errors import DatasetError, IntegrityError

BACKEND = "hdf5"
FORMAT = "demokit-dataset"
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
    attrs = f.attrs
    if attrs.get("format") != FORMAT or attrs.get("backend") != BACKEND:
        raise DatasetError(
            f"Expected a demokit hdf5 dataset at {path}, got an HDF5 file without demokit "
            "attributes; choose another path"
        )
    version, task_id = (plain(attrs.get(k)) for k in ("schema_version", "task_id"))
    check_schema_version(version, str(path))
    if not isinstance(task_id, str) or not task_id:
        raise IntegrityError(f"Expected a task_id (a task name) in {path}, got {task_id!r}")
    return task_id


def plain(value: Any) -> Any:
    """An attribute as a plain Python value (bytes decoded, numpy scalars unwrapped)."""
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    return value.item() if isinstance(value, np.generic) else value


def array_path(name: str) -> str:
    if name.startswith("channel:"):
        return "data/channels/" + name[len("channel:") :]
    return "data/" + name


def create_empty(path: Path, task_id: str) -> None:
    tmp = path.with_name(f".{path.name}.new-{os.getpid()}.tmp")
    with h5py_module().File(tmp, "w", locking=False) as f:
        f.attrs["format"] = FORMAT
        f.attrs["backend"] = BACKEND
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["task_id"] = task_id
        f.attrs["layout"] = ""
        f.attrs["created"] = time.time()
        init_index(f)
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def init_index(f: Any) -> None:
    h5py = h5py_module()
    g = f.require_group("index")
    s = h5py.string_dtype()
    g.create_dataset("episode_id", (0,), dtype=s, maxshape=(None,), chunks=(1024,))
    g.create_dataset("info", (0,), dtype=s, maxshape=(None,), chunks=(256,))
    g.create_dataset("step_offset", data=np.zeros(1, np.int64), maxshape=(None,), chunks=(1024,))
    f.require_group("episodes")


def fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
