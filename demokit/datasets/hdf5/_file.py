"""The hdf5 dataset file: its root attributes, its index and the helpers that open it.

Shared by the backend's reader and writer (:mod:`demokit.datasets.hdf5.backend`)
and the merge (:mod:`demokit.datasets.hdf5._merge`); the layout of the file is
described there.
"""

from __future__ import annotations

import glob
import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit._processes import process_alive
from demokit._safe import parse_json_object
from demokit.datasets.core._index import info_from_dict
from demokit.datasets.core._specs import ArraySpec, Layout
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import check_episode_id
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


def temporary_path(path: Path, purpose: str) -> Path:
    """Where this process writes a new version of the dataset file ``path`` before
    ``os.replace``: ``.<name>.<purpose>-<pid>.tmp`` beside it (see :func:`leftovers`)."""
    return path.with_name(f".{path.name}.{purpose}-{os.getpid()}.tmp")


def leftovers(path: Path) -> list[Path]:
    """The temporary files of :func:`temporary_path` beside ``path`` whose process is gone.

    Only names demokit makes (``new``, ``rebuild``, ``repair``) count, and only plain
    files whose process no longer runs: a user's file that merely looks alike (another
    purpose, no pid) is left alone, and so is the file of a process still running.
    """
    pattern = re.compile(re.escape(f".{path.name}.") + r"(new|rebuild|repair)-([0-9]+)\.tmp")
    out = []
    for candidate in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        found = pattern.fullmatch(candidate.name)
        if found is None or candidate.is_symlink() or not candidate.is_file():
            continue
        if not process_alive(int(found[2])):
            out.append(candidate)
    return sorted(out)


def create_empty(path: Path, task_id: str, version: str = FILE_VERSION) -> None:
    """A new dataset file without episodes (through a temporary file and ``os.replace``)."""
    tmp = temporary_path(path, "new")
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


#: The most episodes an index may list (checked before its rows are read).
MAX_EPISODES = 10_000_000


def _damaged(path: Path, what: str, got: str) -> IntegrityError:
    return IntegrityError(
        f"Expected {what} in {path}, got {got}; the file is damaged: run "
        f"`demokit verify --repair {path}` (it rebuilds what the file allows), or restore "
        "it from a backup"
    )


def read_layout(f: Any, path: Path) -> Layout | None:
    """The layout the root attribute ``layout`` of a dataset file gives (None: no episodes
    were stored yet), checked (:meth:`Layout.from_json`)."""
    try:
        value = plain(f.attrs.get("layout", ""))
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise _damaged(path, "a readable layout attribute", repr(exc)) from None
    if isinstance(value, bytes | str) and not value:
        return None
    if not isinstance(value, str):
        raise _damaged(path, "a layout attribute of JSON text", f"{type(value).__name__}")
    return Layout.from_json(value, f"the layout attribute of {path}")


@dataclass(frozen=True)
class Index:
    """The index of a dataset file, checked (:func:`read_index`)."""

    episode_ids: list[str]
    #: N + 1 offsets: episode i has steps ``[offsets[i], offsets[i + 1])``.
    offsets: np.ndarray
    #: The index rows.
    infos: list[EpisodeInfo]


def index_arrays(f: Any, path: Path) -> tuple[Any, Any, Any]:
    """The index datasets ``episode_id``, ``step_offset`` and ``info`` of a dataset file,
    after checking their presence, type and shape (cheap: nothing is read).

    Raises:
        IntegrityError: One is missing, not an array of its type, or their lengths
            disagree (N ids, N rows, N + 1 offsets).
    """
    h5py = h5py_module()
    found = []
    for name, kind in (("episode_id", "strings"), ("step_offset", "integers"), ("info", "strings")):
        try:
            ds = f.get(f"index/{name}")
        except (OSError, KeyError, TypeError, ValueError):
            ds = None
        if not isinstance(ds, h5py.Dataset):
            raise _damaged(path, f"an index array /index/{name}", "none")
        if kind == "strings":
            ok = h5py.check_string_dtype(ds.dtype) is not None
        else:
            ok = ds.dtype.kind in "iu"
        if ds.ndim != 1 or not ok:
            raise _damaged(path, f"/index/{name} of {kind}", f"{ds.dtype} of shape {ds.shape}")
        found.append(ds)
    ids, offsets, infos = found
    n = ids.shape[0]
    if n > MAX_EPISODES or infos.shape[0] != n or offsets.shape[0] != n + 1:
        raise _damaged(
            path,
            "N episode ids, N index rows and N + 1 step offsets",
            f"{n}, {infos.shape[0]} and {offsets.shape[0]}",
        )
    return ids, offsets, infos


def read_index(f: Any, path: Path, layout: Layout | None) -> Index:
    """The index of an open dataset file, checked against itself and its arrays.

    The offsets start at 0; each index row is one (:func:`info_from_dict`) and names
    the episode id of its row; ids are valid and unique; every array of ``layout``
    holds as many rows as the last offset gives (there are no episodes without a
    layout). An episode whose offsets disagree with its row's length is found when
    it is read (and by verify).

    Raises:
        IntegrityError: Any of that does not hold (one line, saying what).
    """
    ids_ds, offsets_ds, infos_ds = index_arrays(f, path)
    try:
        ids = ids_ds.asstr()[()].tolist()
        offsets = np.asarray(offsets_ds[()], np.int64)
        rows = infos_ds.asstr()[()].tolist()
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise _damaged(path, "a readable index", repr(exc)) from None
    n = len(ids)
    if offsets[0] != 0:
        raise _damaged(path, "step offsets that start at 0", str(offsets[0]))
    for eid in ids:
        try:
            check_episode_id(eid)
        except IntegrityError as exc:
            raise _damaged(path, "valid episode ids in /index/episode_id", str(exc)) from None
    if len(set(ids)) != n:
        raise _damaged(path, "unique episode ids in /index/episode_id", "repeated ones")
    infos = []
    for i, row in enumerate(rows):
        where = f"row {i} of /index/info"
        try:
            info = info_from_dict(parse_json_object(row, f"{where} of {path}"))
        except DatasetError as exc:
            raise _damaged(path, f"an index row in {where}", str(exc)) from None
        if info.episode_id != ids[i]:
            raise _damaged(path, f"{where} to describe episode {ids[i]}", info.episode_id)
        infos.append(info)
    if layout is None and n:
        raise _damaged(path, f"a layout attribute for its {n} episodes", "none")
    steps = int(offsets[-1])
    specs = layout.specs if layout is not None else {}
    for name, spec in specs.items():
        want = steps + n if name == "observations" else steps
        try:
            ds = f.get(array_path(name))
        except (OSError, KeyError, TypeError, ValueError):
            ds = None
        if not isinstance(ds, h5py_module().Dataset) or ds.shape[1:] != spec.shape:
            got = "none" if ds is None else f"{getattr(ds, 'shape', type(ds).__name__)}"
            raise _damaged(path, f"an array /{array_path(name)} of rows {spec.shape}", got)
        if ds.shape[0] != want:
            raise _damaged(path, f"{want} rows in /{array_path(name)}", f"{ds.shape[0]}")
    return Index(ids, offsets, infos)


def layout_of_arrays(f: Any) -> Layout:
    """The layout the arrays under ``/data`` have (their dtypes and row shapes)."""
    h5py = h5py_module()
    specs: dict[str, ArraySpec] = {}
    data = f.get("data")
    if isinstance(data, h5py.Group):
        channels = data.get("channels")
        found = [(n, data[n]) for n in data if n != "channels"]
        if isinstance(channels, h5py.Group):
            found += [(f"channel:{n}", channels[n]) for n in channels]
        for name, ds in found:
            if isinstance(ds, h5py.Dataset) and ds.ndim:
                specs[name] = ArraySpec.from_json([ds.dtype.str, list(ds.shape[1:])], name)
    return Layout(specs)


def _rebuilt_index(f: Any, path: Path) -> tuple[list[str], list[int], list[str]]:
    """Episode ids, step offsets and index rows from what outlives a damaged index: the
    episode groups of a schema 1 file, else the index rows (``/index/info``)."""
    h5py = h5py_module()
    groups = f.get("episodes")
    rows: list[str] = []
    if file_version(f) == "1" and isinstance(groups, h5py.Group):
        found = []
        for eid in groups:
            g = groups[eid]
            text = plain(g.attrs.get("info", ""))
            found.append((int(plain(g.attrs.get("step_start", -1))), str(text)))
        rows = [text for _, text in sorted(found)]
    else:
        ds = f.get("index/info")
        if isinstance(ds, h5py.Dataset) and ds.ndim == 1 and h5py.check_string_dtype(ds.dtype):
            rows = ds.asstr()[()].tolist()
    infos = []
    for i, row in enumerate(rows):
        where = f"index row {i} of {path}"
        try:
            infos.append(info_from_dict(parse_json_object(row, where)))
        except DatasetError as exc:
            raise _unrepairable(path, str(exc).split(";")[0]) from None
    offsets = [0]
    for info in infos:
        offsets.append(offsets[-1] + info.length)
    return [i.episode_id for i in infos], offsets, rows


def _unrepairable(path: Path, why: str) -> IntegrityError:
    return IntegrityError(
        f"Expected an index that can be rebuilt from what {path} holds, got {why}; "
        "restore the file from a backup, or convert it again from its source"
    )


def repair_index(path: Path) -> list[str]:
    """Rebuild a dataset file's layout attribute and index arrays if they are damaged.

    The layout comes from the arrays under ``/data``; the index from the episode
    groups (schema 1) or the index rows. The repaired copy replaces the file only if
    it passes :func:`read_index`, and the damaged file is kept beside it as
    ``NAME.h5.damaged-<time>``; the caller holds the writer's lock.

    Returns:
        What was rebuilt (empty when nothing was wrong).

    Raises:
        IntegrityError: The index is damaged and cannot be rebuilt.
    """
    with open_h5(path) as f:
        check_root(f, path)
        try:
            read_index(f, path, read_layout(f, path))
            return []
        except DatasetError as exc:
            damage = str(exc).split(";")[0]
    tmp = temporary_path(path, "repair")
    try:
        shutil.copyfile(path, tmp)
        with h5py_module().File(tmp, "r+", locking=False) as f:
            try:
                layout = read_layout(f, path)
            except DatasetError:
                layout = None
            ids, offsets, rows = _rebuilt_index(f, path)
            if layout is None and (ids or f.get("data") is not None):
                try:
                    layout = layout_of_arrays(f)
                except DatasetError as exc:
                    raise _unrepairable(path, str(exc).split(";")[0]) from None
                f.attrs["layout"] = layout.to_json()
            if "index" in f:
                del f["index"]
            init_index(f, "2")  # (the groups, in a schema 1 file, stay as they are)
            g = f["index"]
            g["episode_id"].resize((len(ids),))
            g["episode_id"][:] = ids
            g["info"].resize((len(rows),))
            g["info"][:] = rows
            g["step_offset"].resize((len(offsets),))
            g["step_offset"][:] = offsets
            try:
                read_index(f, path, layout)
            except IntegrityError as exc:
                raise _unrepairable(path, str(exc).split(";")[0]) from None
        fsync_file(tmp)
        kept = path.with_name(f"{path.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}")
        try:
            os.link(path, kept)  # the damaged file kept beside, as repair keeps what it replaces
        except OSError:
            shutil.copyfile(path, kept)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return [
        f"{path.name}: rebuilt: {damage}; the index was rebuilt from the episodes' rows "
        f"(the damaged file is kept as {kept.name})"
    ]


def fsync_file(path: Path) -> None:
    """fsync the file at ``path``."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
