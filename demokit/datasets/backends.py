"""The registry of storage backends, by name, and backend detection from a path.

A backend is a pair of classes: a :class:`~demokit.datasets.core.api.DatasetWriter`
and a :class:`~demokit.datasets.core.api.DatasetReader`, plus a test that says
whether a path holds a dataset of that backend. :func:`open_writer` and
:func:`open_dataset` in :mod:`demokit.datasets` go through this registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit.datasets.core.api import DatasetReader, DatasetWriter
from demokit.datasets.mcap import backend as mcap_backend
from demokit.errors import DatasetError


@dataclass(frozen=True)
class Backend:
    """One storage backend."""

    name: str
    #: ``writer(path, task_id, **options)``; the options are those named in ``options``.
    writer: Callable[..., DatasetWriter]
    reader: Callable[[Path], DatasetReader]
    is_dataset: Callable[[Path], bool]
    suffixes: tuple[str, ...] = ()
    description: str = ""
    #: Keyword options the writer takes (compression level, ...).
    options: tuple[str, ...] = ()
    #: ``members(path)``: every path the dataset at ``path`` is made of, the lock file
    #: aside (what replacing it with ``--force`` moves away); the path itself by default.
    members: Callable[[Path], list[Path]] = lambda path: [path]
    #: ``foreign_files(path)``: files in the dataset that demokit cannot show it wrote.
    foreign_files: Callable[[Path], list[Path]] = lambda path: []
    #: ``lock_path(path)``: the writer lock of the dataset at ``path``.
    lock_path: Callable[[Path], Path] = lambda path: path.with_name(f".{path.name}.lock")

    def open_writer(self, path: Path, task_id: str, **options: Any) -> DatasetWriter:
        """A writer on ``path``; options the backend does not take are refused."""
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise DatasetError(
                f"Expected writer options of the {self.name} backend in {sorted(self.options)}, "
                f"got {', '.join(map(repr, unknown))}; check the spelling or leave them out"
            )
        return self.writer(path, task_id, **options)


_BACKENDS: dict[str, Backend] = {}


def register_backend(backend: Backend) -> None:
    """Add (or replace) a backend under its name."""
    _BACKENDS[backend.name] = backend


def backend_names() -> tuple[str, ...]:
    """The registered backend names (``mcap``, ``hdf5``)."""
    _ensure_builtin()
    return tuple(_BACKENDS)


def get_backend(name: str) -> Backend:
    """The backend called ``name``; raises DatasetError listing the known ones."""
    _ensure_builtin()
    try:
        return _BACKENDS[name]
    except KeyError:
        raise DatasetError(f"Expected a backend in {sorted(_BACKENDS)}, got {name!r}") from None


def backend_for_new_path(path: Path) -> Backend:
    """The backend a new dataset at ``path`` gets from its suffix (default ``mcap``)."""
    _ensure_builtin()
    for b in _BACKENDS.values():
        if path.suffix.lower() in b.suffixes:
            return b
    return _BACKENDS["mcap"]


def existing_backend(path: Path) -> Backend | None:
    """The backend of the dataset at ``path``, ``None`` when nothing there is a dataset."""
    _ensure_builtin()
    if not path.exists():
        return None
    return next((b for b in _BACKENDS.values() if b.is_dataset(path)), None)


def detect_backend(path: Path) -> Backend:
    """The backend of the existing dataset at ``path``.

    Raises:
        DatasetError: ``path`` does not exist or holds no demokit dataset.
    """
    _ensure_builtin()
    if not path.exists():
        raise DatasetError(f"Expected a dataset at {path}, got no such file or directory")
    for b in _BACKENDS.values():
        if b.is_dataset(path):
            return b
    if mcap_backend.lost_manifest(path):
        raise DatasetError(
            f"Expected a demokit dataset at {path}, got a folder of episode files without its "
            f"manifest.json; rebuild it with: demokit verify --repair {path}"
        )
    raise DatasetError(
        f"Expected a demokit dataset at {path} (a directory with manifest.json, or a .h5 file), "
        "got something else; check the path"
    )


def _ensure_builtin() -> None:
    if "mcap" in _BACKENDS:
        return
    from demokit.datasets.hdf5 import backend as hdf5_backend  # late: start-up of demokit --help

    register_backend(
        Backend(
            name="mcap",
            writer=mcap_backend.McapDatasetWriter,
            reader=mcap_backend.McapDatasetReader,
            is_dataset=mcap_backend.is_dataset,
            suffixes=(),
            description="a directory: manifest.json, index.jsonl, one .mcap file per episode",
            options=mcap_backend.McapDatasetWriter.options,
            foreign_files=mcap_backend.foreign_files,
            lock_path=mcap_backend.lock_path,
        )
    )
    register_backend(
        Backend(
            name="hdf5",
            writer=hdf5_backend.Hdf5DatasetWriter,
            reader=hdf5_backend.Hdf5DatasetReader,
            is_dataset=hdf5_backend.is_dataset,
            suffixes=(".h5", ".hdf5"),
            description="one .h5 file: flat arrays, an episode index, a group per episode",
            options=hdf5_backend.Hdf5DatasetWriter.options,
            members=hdf5_backend.members,
            foreign_files=hdf5_backend.foreign_files,
            lock_path=hdf5_backend.lock_path,
        )
    )
