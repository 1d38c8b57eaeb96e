"""Rebuild a dataset's own bookkeeping from its episode files (``demokit verify --repair``).

The episode files are the truth; the manifest and the index are what demokit
writes beside them. Repair rebuilds those from the episodes:

- an mcap folder whose ``manifest.json`` is missing, unreadable or not a JSON
  object (or has no task id) gets a new one, with the task its episodes name;
- index rows that are not index rows, or that name a missing episode file, are
  left out of a new ``index.jsonl``;
- then the dataset is opened for writing, which takes in what a crashed writer
  left: finished episodes without an index row, interrupted ones (salvaged),
  and undecodable files (moved aside as ``.broken``). For an hdf5 file this
  merges its journal.

Repair touches only demokit's own files. A replaced manifest or index is kept
beside the new one as ``<name>.damaged-<time>``; no episode file is deleted. A
manifest of another tool, or of another schema version, is refused, not replaced.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demokit._atomic import write_atomic
from demokit._safe import parse_json
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core._files import WriterLock, atomic_write_json
from demokit.datasets.core._index import info_to_json
from demokit.datasets.core._rowcheck import episode_return, row_differences
from demokit.datasets.core._specs import build_episode
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import SCHEMA_VERSION
from demokit.datasets.mcap._scanner import info_from_end, scan_file
from demokit.datasets.mcap.backend import (
    BACKEND,
    EPISODES,
    FORMAT,
    INDEX,
    LOCK,
    MANIFEST,
    SUFFIX,
    McapDatasetWriter,
    episode_path,
    lost_manifest,
    read_index_checked,
    read_manifest,
)
from demokit.errors import DatasetError, IntegrityError


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_dataset` did: one line per change (empty when nothing was wrong)."""

    path: Path
    actions: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.actions)


def repair_dataset(path: str | Path) -> RepairReport:
    """Rebuild the manifest and index of the dataset at ``path`` from its episode files.

    Args:
        path: An mcap dataset folder (also one that lost its manifest) or an ``.h5`` file.

    Returns:
        What was changed.

    Raises:
        DatasetError: ``path`` is no dataset, its manifest belongs to another tool or
            schema version, its episodes name no task or several, or another writer
            has it open.
    """
    from demokit.datasets.hdf5 import backend as hdf5_backend  # late: start-up of demokit --help

    p = Path(path)
    if hdf5_backend.is_dataset(p):
        fixed = hdf5_backend.repair_file(p)  # a cut-off merge undone, a damaged index rebuilt
        with open_dataset(p) as reader:
            task_id = reader.task_id
        with open_writer(p, task_id, backend="hdf5") as writer:
            recovered = writer.recovered
        done = [f"{r.location}: {r.outcome}: {r.message}" for r in recovered]
        return RepairReport(p, (*fixed, *done, *_repair_hdf5_rows(p)))
    if not p.is_dir() or not ((p / MANIFEST).exists() or lost_manifest(p)):
        raise DatasetError(
            f"Expected a demokit dataset to repair at {p} (a folder with episodes/*.mcap, or "
            "a .h5 file), got something else; check the path"
        )
    actions: list[str] = []
    lock = WriterLock(p / LOCK, p)
    try:
        task_id = _repair_manifest(p, actions)
        _repair_index(p, actions)
    finally:
        lock.release()
    writer = McapDatasetWriter(p, task_id)
    try:
        for r in writer.recovered:
            actions.append(f"{r.location}: {r.outcome}: {r.message}")
    finally:
        writer.close()
    return RepairReport(p, tuple(actions))


def _aside(file: Path) -> Path:
    """Move a damaged file of demokit's aside (kept, never deleted); returns where."""
    target = file.with_name(f"{file.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}")
    k = 1
    while target.exists():
        target = file.with_name(f"{file.name}.damaged-{time.strftime('%Y%m%dT%H%M%S')}-{k}")
        k += 1
    file.replace(target)
    return target


def _repair_manifest(path: Path, actions: list[str]) -> str:
    """The dataset's task id, after rebuilding a missing or damaged manifest."""
    file = path / MANIFEST
    why = "missing"
    if file.exists():
        try:
            return str(read_manifest(path)["task_id"])
        except DatasetError as exc:
            why = str(exc).split(";")[0]
            data = _json_or_none(file)
            if isinstance(data, dict):
                if data.get("format") not in (None, FORMAT) or data.get("backend") not in (
                    None,
                    BACKEND,
                ):
                    raise DatasetError(
                        f"Expected a demokit manifest in {file}, got another tool's "
                        f"(format={data.get('format')!r}); not replaced: repair refuses it"
                    ) from None
                if data.get("schema_version") not in (None, SCHEMA_VERSION):
                    raise DatasetError(
                        f"Expected schema_version {SCHEMA_VERSION!r} in {file}, got "
                        f"{data.get('schema_version')!r}; not replaced: read the dataset with "
                        "the demokit version that wrote it"
                    ) from None
    tasks, created = _episode_tasks(path)
    if not tasks:
        raise DatasetError(
            f"Expected episode files in {path / EPISODES} to rebuild {MANIFEST} from, got none "
            "readable; nothing was changed"
        )
    if len(tasks) > 1:
        raise DatasetError(
            f"Expected the episodes of {path} to name one task, got {sorted(tasks)}; nothing "
            "was changed: move the episodes of each task to a dataset of their own"
        )
    task_id = next(iter(tasks))
    kept = ""
    if file.exists():
        kept = f"; the old one is kept as {_aside(file).name}"
    atomic_write_json(
        file,
        {
            "format": FORMAT,
            "backend": BACKEND,
            "schema_version": SCHEMA_VERSION,
            "task_id": task_id,
            "created": created,
            "repaired": time.time(),
        },
    )
    actions.append(f"{MANIFEST}: rebuilt for task {task_id} ({why}){kept}")
    return task_id


def _json_or_none(file: Path) -> object:
    try:
        return parse_json(file.read_bytes(), str(file))
    except (OSError, DatasetError):
        return None


def _episode_tasks(path: Path) -> tuple[set[str], float]:
    """The task ids the episode files name, and their earliest start time."""
    tasks: set[str] = set()
    created = time.time()
    for f in sorted((path / EPISODES).glob("*" + SUFFIX)):
        try:
            scan = scan_file(f, want_frames=False)
            meta = scan.metadata()
        except (OSError, ValueError, KeyError, IntegrityError, DatasetError):
            continue  # the writer moves it aside as .broken when it opens the dataset
        tasks.add(meta.task_id)
        if meta.start_time:
            created = min(created, float(meta.start_time))
    return tasks, created


def _repair_index(path: Path, actions: list[str]) -> None:
    """Leave out index lines that are damaged, name a missing episode file, or disagree
    with their file's end marker; the writer then takes those files in again from their
    end markers (the row the file gives)."""
    file = path / INDEX
    if not file.exists():
        return
    rows, bad = read_index_checked(path)
    kept: list[EpisodeInfo] = []
    missing = outside = 0
    disagree: list[str] = []
    for info in rows:
        try:  # a row naming a file outside the dataset is left out, the file never opened
            episode = episode_path(path, info.location, f"{INDEX} of {path}")
        except DatasetError:
            outside += 1
            continue
        if "/" in info.location or not episode.is_file():
            missing += 1
            continue
        found = _disagreement(episode, info)
        if found:
            disagree.append(f"{info.episode_id} ({'; '.join(found)})")
        else:
            kept.append(info)
    if not bad and not missing and not outside and not disagree:
        return
    old = _aside(file)
    write_atomic(file, "".join(info_to_json(info) + "\n" for info in kept))
    parts = []
    if bad:
        lines = ", ".join(str(k) for k, _ in bad[:10]) + (" ..." if len(bad) > 10 else "")
        parts.append(f"{len(bad)} damaged lines (line {lines})")
    if missing:
        parts.append(f"{missing} rows of missing episode files")
    if outside:
        parts.append(f"{outside} rows naming a path outside the dataset")
    if disagree:
        parts.append(
            f"{len(disagree)} rows that disagreed with their episode files, taken in again "
            f"from the files: {', '.join(disagree[:5])}" + (" ..." if len(disagree) > 5 else "")
        )
    actions.append(
        f"{INDEX}: rebuilt without {' and '.join(parts)}, {len(kept)} rows kept; the old one "
        f"is kept as {old.name}"
    )


def _disagreement(file: Path, info: EpisodeInfo) -> list[str]:
    """How an index row differs from the row its file's end marker gives (empty: agrees, or
    the file has no sound end marker to rebuild the row from)."""
    try:
        scan = scan_file(file, want_frames=False)
        if scan.end is None or scan.damage:
            return []
        return row_differences(info, info_from_end(scan, file.name))
    except (OSError, ValueError, KeyError, IntegrityError, DatasetError):
        return []


def _repair_hdf5_rows(path: Path) -> list[str]:
    """Rebuild the rows of ``/index/info`` that disagree with their episodes' rows.

    A row's length is its ``step_offset`` span, its returns the sums of its rewards,
    its location its row. Only a row whose episode has the row's checksum (arrays
    and metadata as stored) is rebuilt: the other rows' episodes are damaged, which
    ``verify`` reports. The file is rewritten (a new file, then ``os.replace``).
    """
    from demokit.datasets.hdf5 import _file as _hdf5file  # late: start-up of demokit --help
    from demokit.datasets.hdf5._merge import rebuild_without  # late: start-up of demokit --help

    fixes: dict[int, EpisodeInfo] = {}
    said: list[str] = []
    unsure: list[str] = []
    lock = WriterLock(_hdf5file.lock_path(path), path)
    try:
        with _hdf5file.open_h5(path) as f:
            layout = _hdf5file.read_layout(f, path)
            if layout is None:
                return []
            index = _hdf5file.read_index(f, path, layout)  # (checked: ids, offsets, rows)
            groups = _hdf5file.file_version(f) == "1"
            offsets = index.offsets
            proxy = np.asarray(f[_hdf5file.array_path("proxy_rewards")][()])
            true = np.asarray(f[_hdf5file.array_path("true_rewards")][()])
            for k, info in enumerate(index.infos):
                a, b = int(offsets[k]), int(offsets[k + 1])
                where = f"episodes/{info.episode_id}" if groups else f"index row {k}"
                actual = EpisodeInfo(
                    info.metadata,
                    b - a,
                    episode_return(proxy[a:b]),
                    episode_return(true[a:b]),
                    info.checksum,
                    where,
                )
                found = row_differences(info, actual)
                if not found:
                    continue
                arrays = {
                    n: f[_hdf5file.array_path(n)][a + k : b + k + 1]
                    if n == "observations"
                    else f[_hdf5file.array_path(n)][a:b]
                    for n in layout.specs
                }
                try:
                    same = build_episode(info.metadata, arrays, layout).checksum() == info.checksum
                except (IntegrityError, DatasetError, ValueError):
                    same = False
                if same:
                    fixes[k] = actual
                    said.append(f"{info.episode_id} ({'; '.join(found)})")
                else:
                    unsure.append(info.episode_id)
        if fixes:
            rebuild_without(path, set(), fixes)
    except (OSError, KeyError, ValueError, DatasetError):
        return []  # (the reader reports a file this damaged)
    finally:
        lock.release()
    out = []
    if said:
        out.append(
            f"{path.name}: /index/info: {len(said)} rows rebuilt from their episodes: "
            + ", ".join(said[:5])
            + (" ..." if len(said) > 5 else "")
        )
    if unsure:
        out.append(
            f"{path.name}: /index/info: {len(unsure)} rows disagree with episodes whose "
            f"checksum fails too, not rebuilt (the episodes are damaged): {', '.join(unsure[:5])}"
        )
    return out


def format_repair(report: RepairReport) -> str:
    """One line per change, or a line saying there was nothing to repair."""
    if not report.changed:
        return f"repair: nothing to repair in {report.path}"
    return "\n".join(f"repaired {line}" for line in report.actions)


__all__ = ["RepairReport", "format_repair", "lost_manifest", "repair_dataset"]
