"""The ``mcap`` backend: a directory with a manifest, an index and one MCAP file per episode.

Layout of a dataset directory::

    manifest.json      format, backend, schema version, task id (written once, atomically)
    index.jsonl        one line per finished episode (metadata, length, returns, checksum, file)
    columns.cache      every episode's arrays in one file, for fast reads (a checked cache,
                       written by reads; see :mod:`demokit.datasets.mcap._columns`)
    episodes/<id>.mcap one episode each (see :mod:`demokit.datasets.mcap._filewriter`)
    .lock              held (flock) by the one open writer

The episode files are the truth; the index is a cache that makes listing
cheap. A file without an index line is either a finished episode whose line
was lost in a crash (its end marker says so) or an interrupted one, which is
salvaged up to its last flush and marked ``salvaged``.
"""

from __future__ import annotations

import logging
import os
import re
import stat
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir, write_atomic
from demokit._safe import inside, parse_json_object
from demokit.datasets.core._checksum import arrays_checksum
from demokit.datasets.core._files import (
    atomic_write_json,
    drop_torn_line,
    read_json_lines,
    write_all,
    writer_active,
)
from demokit.datasets.core._index import info_from_dict, info_of_episode, info_to_json
from demokit.datasets.core._rowcheck import FIELDS, row_differences, row_problem
from demokit.datasets.core._specs import Layout, array_of
from demokit.datasets.core._writer import StoreWriter, check_level
from demokit.datasets.core.api import (
    DatasetReader,
    EpisodeInfo,
    FlatArrays,
    Problem,
    Recovery,
    VerifyReport,
)
from demokit.datasets.core.schema import (
    SCHEMA_VERSION,
    Episode,
    check_episode_id,
    check_manifest,
)
from demokit.datasets.mcap import _columns
from demokit.datasets.mcap._columns import Identity
from demokit.datasets.mcap._filewriter import McapEpisodeSink, RenderFactory, write_episode_file
from demokit.datasets.mcap._records import ZSTD_LEVEL
from demokit.datasets.mcap._scanner import (
    Scan,
    episode_from_scan,
    info_from_end,
    read_layout,
    read_rows,
    render_problem,
    scan_file,
    start_episode_id,
    written_by_demokit,
)
from demokit.errors import DatasetError, IntegrityError

log = logging.getLogger(__name__)

BACKEND = "mcap"
FORMAT = "demokit-dataset"
MANIFEST = "manifest.json"
INDEX = "index.jsonl"
EPISODES = "episodes"
LOCK = ".lock"
SUFFIX = ".mcap"


def is_dataset(path: Path) -> bool:
    """Whether ``path`` is an mcap dataset directory."""
    return (path / MANIFEST).is_file()


#: The temporary file of an atomic write (:func:`demokit._atomic.write_atomic`).
_ATOMIC_TMP = re.compile(r"\.(manifest\.json|index\.jsonl|columns\.cache)\.[a-z0-9_]{8}\.tmp")
#: A damaged manifest or index kept by repair (:func:`demokit.datasets.tools.repair._aside`).
_DAMAGED = re.compile(r"(manifest\.json|index\.jsonl)\.damaged-\d{8}T\d{6}(-\d+)?")


def lost_manifest(path: Path) -> bool:
    """Whether ``path`` is a folder of demokit episode files without its ``manifest.json``."""
    episodes = path / EPISODES
    if not path.is_dir() or (path / MANIFEST).exists() or not episodes.is_dir():
        return False
    return any(episodes.glob("*" + SUFFIX))


def lock_path(path: Path) -> Path:
    """The writer lock of the dataset folder ``path``."""
    return path / LOCK


def foreign_files(path: Path) -> list[Path]:
    """The files of an mcap dataset folder that demokit cannot show it wrote (sorted).

    demokit's own are: the manifest, the index, the lock and the columns cache; the
    temporary files of their atomic writes and the damaged copies repair keeps (by
    their exact names); under ``episodes/`` the files the index names, the episode files (and their
    ``.tmp`` files) whose start marker names the episode of their file name, and the
    ``.broken`` files recovery moved aside. A link is never demokit's.

    Raises:
        DatasetError: An index row names a file outside the dataset.
    """
    out: list[Path] = []
    for p in sorted(path.iterdir()):
        plain = p.is_file() and not p.is_symlink()
        if plain and (
            p.name in (MANIFEST, INDEX, LOCK, _columns.NAME)
            or _ATOMIC_TMP.fullmatch(p.name)
            or _DAMAGED.fullmatch(p.name)
        ):
            continue
        if p.name == EPISODES and p.is_dir() and not p.is_symlink():
            out.extend(_foreign_episode_files(path))
            continue
        out.append(p)
    return out


def _foreign_episode_files(path: Path) -> list[Path]:
    """:func:`foreign_files` under ``episodes/``."""
    try:
        rows = read_index(path)
    except (IntegrityError, DatasetError):
        rows = []  # a damaged index proves nothing: the files speak for themselves
    named = {info.location for info in rows if _row_path(path, info)}  # (folder: no link)
    out: list[Path] = []
    for e in sorted((path / EPISODES).iterdir()):
        if e.is_symlink() or not e.is_file():
            out.append(e)
        elif e.name in named or e.name.endswith(SUFFIX + ".broken"):
            continue
        elif not (
            e.name.endswith((SUFFIX, SUFFIX + ".tmp"))
            and written_by_demokit(e, e.name.removesuffix(".tmp"))
        ):
            out.append(e)
    return out


def read_manifest(path: Path) -> dict[str, Any]:
    """The manifest of an mcap dataset, validated (see :func:`.schema.check_manifest`).

    Raises:
        DatasetError: The manifest is unreadable, not JSON (or too deep, too long), not
            a demokit manifest, of another schema version, or has a field of the wrong
            type (a task id that is not a task name, ...).
    """
    file = path / MANIFEST
    repair = f"rebuild it from the episode files with: demokit verify --repair {path}"
    try:
        data = file.read_bytes()
    except OSError as exc:
        raise DatasetError(
            f"Expected a readable {MANIFEST} in {path}, got {exc}; {repair}"
        ) from exc
    try:
        manifest = parse_json_object(data, str(file))
    except DatasetError as exc:
        raise DatasetError(f"{str(exc).split('; ')[0]}; {repair}") from None
    return check_manifest(manifest, str(file), FORMAT, BACKEND, repair)


def read_index(path: Path) -> list[EpisodeInfo]:
    """The rows of an mcap dataset's index (a torn last line is left out).

    Raises:
        IntegrityError: A line is not UTF-8 JSON, or not an index row (the message
            names its line and says how to rebuild the index).
    """
    rows, bad = read_index_checked(path)
    if bad:
        raise IntegrityError(bad[0][1])
    return rows


def read_index_checked(path: Path) -> tuple[list[EpisodeInfo], list[tuple[int, str]]]:
    """The sound rows of an mcap dataset's index, and ``(line, message)`` for each other line.

    A message says what is wrong with the line and how to rebuild the index.
    """
    file = path / INDEX
    repair = f"rebuild the index from the episode files with: demokit verify --repair {path}"
    lines, bad = read_json_lines(file)
    out: list[EpisodeInfo] = []
    damaged = [(k, f"{message.split('; ')[0]}; {repair}") for k, message in bad]
    for k, row in lines:
        try:
            out.append(info_from_dict(row))
        except IntegrityError as exc:
            damaged.append((k, f"{exc} in line {k} of {file}; {repair}"))
    return out, sorted(damaged)


def episode_path(path: Path, location: str, what: str) -> Path:
    """The episode file at ``location`` (a name read from the index) of the dataset at ``path``.

    Both the ``episodes/`` folder and the file must stay inside the dataset after
    resolving symlinks: a crafted row (``../../victim.txt``, an absolute path, a link
    to a file outside) is refused before anything is opened or removed.

    Raises:
        DatasetError: ``location`` leads outside the dataset's ``episodes/`` folder.
    """
    _check_folder(path)
    return _entry(path, location, what)


def _check_folder(path: Path) -> None:
    """Refuse an ``episodes/`` folder that leads outside the dataset (a link)."""
    inside(path, EPISODES, f"the {EPISODES} folder of {path}")


def _entry(path: Path, name: str, what: str) -> Path:
    """:func:`episode_path` once the folder is checked.

    A plain name (no separator, not ``.``/``..``) whose entry is no link cannot lead
    out of a checked folder: one ``lstat``. Anything else goes through ``inside``.
    """
    folder = path / EPISODES
    if name and name not in (".", "..") and "/" not in name and "\x00" not in name:
        try:
            if not stat.S_ISLNK(os.lstat(folder / name).st_mode):
                return folder / name
        except FileNotFoundError:
            return folder / name  # nothing there to follow
        except OSError:
            pass
    return inside(folder, name, what)


def _row_path(path: Path, info: EpisodeInfo) -> Path:
    """:func:`episode_path` of an index row (the folder checked when the dataset opened)."""
    return _entry(path, info.location, f"the row of episode {info.episode_id} in {path / INDEX}")


def _row_file(path: Path, folder: str, info: EpisodeInfo) -> bool:
    """Whether an index row's episode file is there (``Path.is_file`` of :func:`_row_path`).

    ``folder`` is the dataset's checked ``episodes/`` folder with a trailing separator.
    A plain name whose entry is a regular file takes one ``lstat``; anything else
    (a link, a name with a separator) goes through :func:`_row_path`.

    Raises:
        DatasetError: The row names a file outside the dataset.
    """
    name = info.location
    if name and name not in (".", "..") and "/" not in name and "\x00" not in name:
        try:
            mode = os.lstat(folder + name).st_mode
        except FileNotFoundError:
            return False
        except OSError:
            mode = stat.S_IFLNK  # (checked the slow way)
        if not stat.S_ISLNK(mode):
            return stat.S_ISREG(mode)
    return _row_path(path, info).is_file()


def _listed_path(path: Path, file: Path) -> Path:
    """:func:`episode_path` of a file found in ``episodes/`` (a link must not lead out)."""
    return _entry(path, file.name, f"the episode file {EPISODES}/{file.name}")


def episode_file_name(episode_id: str) -> str:
    """``<id>.mcap``; ids are plain file names (see :func:`.schema.check_episode_id`)."""
    return check_episode_id(episode_id) + SUFFIX


class McapDatasetWriter(StoreWriter):
    """Appends episodes to an mcap dataset directory (created if missing)."""

    backend = BACKEND
    #: The options :func:`demokit.datasets.open_writer` passes on.
    options = ("compression_level", "render")

    def _name_taken(self, episode_id: str) -> bool:
        """An episode file (or its cut-off ``.tmp``) of that id is in ``episodes/``: a new
        id goes past it rather than fail on it."""
        base = self.path / EPISODES / episode_file_name(episode_id)
        return any(os.path.lexists(f"{base}{end}") for end in ("", ".tmp"))

    def __init__(
        self,
        path: Path,
        task_id: str,
        compression_level: int = ZSTD_LEVEL,
        render: RenderFactory | None = None,
    ) -> None:
        """Open (or create) the dataset.

        Args:
            path: The dataset directory.
            task_id: The task of every episode.
            compression_level: zstd level of the episode chunks, 1 (fast, the default)
                to 22 (small).
            render: Draws each episode's frames into a ``/render`` topic
                (``foxglove.CompressedImage``) that demokit's readers skip; see
                :class:`~demokit.datasets.mcap._filewriter.FrameRenderer`.
        """
        self.compression_level = check_level(BACKEND, compression_level, 1, 22)
        self.render = render
        if path.exists() and not is_dataset(path) and (not path.is_dir() or any(path.iterdir())):
            raise DatasetError(
                f"Expected a demokit mcap dataset or a new path at {path}, got an existing "
                "path without a manifest; choose another path"
            )
        path.mkdir(parents=True, exist_ok=True)
        self._episodes = path / EPISODES
        self._episodes.mkdir(exist_ok=True)
        self._index: dict[str, EpisodeInfo] = {}
        #: The descriptor of index.jsonl, open for appending while the writer is (or -1).
        self._index_fd = -1
        self._index_path = path / INDEX
        try:
            super().__init__(path, task_id, lock_path(path))
        except BaseException:
            self._close_index()
            raise

    def _open_store(self) -> None:
        path, task_id = self.path, self.task_id
        if not is_dataset(path):
            atomic_write_json(
                path / MANIFEST,
                {
                    "format": FORMAT,
                    "backend": BACKEND,
                    "schema_version": SCHEMA_VERSION,
                    "task_id": task_id,
                    "created": time.time(),
                },
            )
        manifest = read_manifest(path)
        if manifest["task_id"] != task_id:
            raise DatasetError(
                f"Expected episodes of task {manifest['task_id']!r} in dataset {path}, got "
                f"task {task_id!r}; write this task to another dataset"
            )
        _check_folder(path)
        drop_torn_line(path / INDEX)  # a row cut off by a crash: its episode is taken in again
        for info in read_index(path):
            _row_path(path, info)  # a row naming a file outside is refused, never opened
            self._index[info.episode_id] = info
        self.recovered: list[Recovery] = self._recover()

    # Recovery ---------------------------------------------------------------
    def _recover(self) -> list[Recovery]:
        ep_dir = self.path / EPISODES
        out: list[Recovery] = []
        for tmp in sorted(ep_dir.glob("*" + SUFFIX + ".tmp")):
            # a whole-episode write cut off before its os.replace; only one that shows
            # it is demokit's (its start marker names the episode of its name) is removed
            if written_by_demokit(tmp, tmp.name.removesuffix(".tmp")):
                tmp.unlink()
        indexed = {info.location for info in self._index.values()}
        for f in sorted(ep_dir.glob("*" + SUFFIX)):
            if f.name in indexed:
                continue
            try:
                _listed_path(self.path, f)
            except DatasetError as exc:  # a link that leads outside: moved aside, not followed
                broken = f.with_name(f.name + ".broken")
                f.replace(broken)
                out.append(Recovery(f.name, None, "dropped", f"{exc}; moved to {broken.name}"))
                continue
            if f.stat().st_size == 0:  # nothing in it says whose it is: it stays
                continue
            scan = scan_file(f)
            if scan.end is None and not scan.step_count and written_by_demokit(f, f.name):
                # its writer stopped before its first steps were flushed
                f.unlink()
                out.append(Recovery(f.name, None, "dropped", "episode file without steps: removed"))
                continue
            try:
                if scan.end is not None and not scan.damage:
                    info = info_from_end(scan, f.name)
                    self._append_index(info)
                    out.append(Recovery(f.name, info.episode_id, "indexed", "finished episode"))
                    continue
                episode = episode_from_scan(scan, salvage=True)
                info = write_episode_file(
                    f, episode, Layout.of_episode(episode), episode.checksum()
                )
                self._append_index(info)
                why = scan.damage or "no end marker"
                msg = f"interrupted episode salvaged with {episode.length} steps ({why})"
                out.append(Recovery(f.name, info.episode_id, "salvaged", msg))
            except (IntegrityError, DatasetError) as exc:
                broken = f.with_name(f.name + ".broken")
                f.replace(broken)
                eid = start_episode_id(scan)
                out.append(Recovery(f.name, eid, "dropped", f"{exc}; moved to {broken.name}"))
        for r in out:
            log.warning("recovered %s (%s): %s", r.location, r.outcome, r.message)
        if out:
            fsync_dir(ep_dir)
        return out

    def _append_index(self, info: EpisodeInfo) -> None:
        """Append the episode's row and have it fsynced (a torn last row is ignored).

        The file stays open from row to row: opening it for every episode cost as
        much as the rest of the row. Each row is one ``write`` of the whole line.
        """
        if self._index_fd < 0:
            flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC
            self._index_fd = os.open(self._index_path, flags, 0o666)
        write_all(self._index_fd, [(info_to_json(info) + "\n").encode()], self._index_path)
        self._syncer.add_file(self._index_fd, self._index_path)
        self._index[info.episode_id] = info

    def _close_index(self) -> None:
        fd, self._index_fd = self._index_fd, -1
        if fd >= 0:
            os.close(fd)

    def close(self) -> None:
        try:
            super().close()
        finally:
            self._close_index()

    # Writing ----------------------------------------------------------------
    def _finished_ids(self) -> set[str]:
        return set(self._index)

    def _has(self, episode_id: str) -> bool:
        return episode_id in self._index

    def _count(self) -> int:
        return len(self._index)

    def _target(self, episode_id: str) -> Path:
        # A file of that name without an index row (one left by a failed close) makes
        # the sink's exclusive create fail with an error that names it.
        return self._episodes / episode_file_name(episode_id)

    def _sink(self, target: Path) -> McapEpisodeSink:
        sink = McapEpisodeSink(target, self.compression_level, self.render)
        sink.flush_start = True  # a kill before the first steps leaves a file shown ours
        return sink

    def _keep(self, info: EpisodeInfo, target: Path, layout: Layout) -> None:
        self._append_index(replace(info, location=target.name))

    def _add(self, episode: Episode, target: Path) -> EpisodeInfo:
        layout = Layout.of_episode(episode)
        info = write_episode_file(
            target,
            episode,
            layout,
            episode.checksum(),
            self.compression_level,
            self._syncer,
            self.render,
        )
        self._syncer.add_dir(target.parent)
        self._append_index(info)
        return info

    def _remove(self, episode_ids: list[str]) -> None:
        """Remove finished episodes: their index rows first (atomically), then their files.

        A crash between the two leaves files without rows, which the next writer takes
        in again from their end markers: the dataset as it was.
        """
        gone = set(episode_ids)
        keep = [info for eid, info in self._index.items() if eid not in gone]
        self._close_index()  # the new index replaces the file it appends to
        self._syncer.forget({self._index_path})  # (its rows are all in the new one)
        write_atomic(self.path / INDEX, "".join(info_to_json(i) + "\n" for i in keep))
        _check_folder(self.path)
        for eid in episode_ids:
            _row_path(self.path, self._index.pop(eid)).unlink(missing_ok=True)
        fsync_dir(self.path / EPISODES)

    def __repr__(self) -> str:
        n = len(self._index)
        return f"McapDatasetWriter({str(self.path)!r}, task={self.task_id!r}, episodes={n})"


def _cacheable(layout: Layout) -> bool:
    """Whether episodes of ``layout`` go in the columns cache (not frames: they are large)."""
    return not layout.specs["observations"].is_frame


class _CacheCheck:
    """Which episodes the columns cache holds as they are now (each checked once)."""

    def __init__(
        self,
        columns: _columns.Columns | None,
        folder: str,
        skip: Mapping[str, Any],
        verified: bool = False,
    ) -> None:
        self.columns = columns
        self.folder = folder
        #: Also require the file's SHA-256 to be the recorded one (a verified read).
        self.verified = verified
        self._skip = skip  # episodes never taken from the cache (salvaged in memory)
        self._found: dict[str, int] = {}

    def position(self, info: EpisodeInfo) -> int:
        """The episode's place in the cache, or -1 unless it holds it for ``info`` and its file."""
        eid = info.episode_id
        found = self._found.get(eid)
        if found is None:
            found = self._found[eid] = self._look(info)
        return found

    def _look(self, info: EpisodeInfo) -> int:
        k = self.listed(info)
        if k < 0:
            return -1
        columns = self.columns
        assert columns is not None
        if self.verified and _columns.file_digest(self.folder + info.location) != (
            columns.entries[k].digest
        ):
            return -1  # (its file is then decoded and checked, as without a cache)
        # The arrays must give the episode's checksum with its row's metadata: a cache
        # crafted to pass the other checks is still never served.
        if arrays_checksum(columns.layout, columns.episode_arrays(k), info.metadata) != (
            info.checksum
        ):
            return -1
        return k

    def listed(self, info: EpisodeInfo) -> int:
        """The episode's place in the cache if it lists it for ``info`` and its file, or -1."""
        columns = self.columns
        k = -1 if columns is None else columns.position.get(info.episode_id, -1)
        if k < 0 or info.episode_id in self._skip:
            return -1
        assert columns is not None
        e = columns.entries[k]
        if (e.location, e.checksum, e.length) != (info.location, info.checksum, info.length):
            return -1
        # (the name is the index row's, checked when the dataset opened)
        if _columns.identity(self.folder + info.location) != e.identity:
            return -1
        return k

    def holds_all(self, infos: Sequence[EpisodeInfo]) -> bool:
        """Whether the cache holds every one of ``infos`` as it is now."""
        return all(self.position(info) >= 0 for info in infos)

    def in_order(self, ids: Sequence[str]) -> bool:
        """Whether ``ids`` are the cache's episodes, all of them, in its order."""
        columns = self.columns
        return columns is not None and ids == [e.episode_id for e in columns.entries]


class McapDatasetReader(DatasetReader):
    """Reads an mcap dataset directory; interrupted episodes appear salvaged (read-only)."""

    backend = BACKEND
    #: :meth:`verify` compares every field of each index row with its file.
    verify_checks_rows = True

    def __init__(self, path: Path) -> None:
        self.path = path
        manifest = read_manifest(path)
        self.task_id = str(manifest["task_id"])
        self.manifest = manifest
        self.problems: list[Problem] = []
        #: Harmless findings of opening (for verify's notes).
        self.notes: list[str] = []
        self._salvaged: dict[str, Episode] = {}
        infos: dict[str, EpisodeInfo] = {}
        ep_dir = path / EPISODES
        _check_folder(path)
        folder = os.path.join(path, EPISODES, "")
        for info in read_index(path):
            if _row_file(path, folder, info):  # a row naming a file outside is refused
                infos[info.episode_id] = info
            else:
                self.problems.append(
                    Problem("missing", f"episode file {info.location} is missing",
                            info.episode_id, info.location)
                )  # fmt: skip
        indexed = {i.location for i in infos.values()}
        live = writer_active(lock_path(path))
        listed = os.listdir(ep_dir) if ep_dir.is_dir() else []
        listed = sorted(n for n in listed if n.endswith(SUFFIX))
        for name in listed:
            if name in indexed:
                continue
            f = ep_dir / name
            _listed_path(path, f)  # a link leading outside is refused, not followed
            self._adopt(f, infos, live)
        self._infos = list(infos.values())
        self._by_id = {i.episode_id: i for i in self._infos}

    def _adopt(self, f: Path, infos: dict[str, EpisodeInfo], live: bool) -> None:
        """Take in a file the index does not list (left by a crashed writer).

        While a writer is live, a file without an end marker is the episode being
        recorded: it is left out rather than salvaged.
        """
        try:
            empty = f.stat().st_size == 0
            scan = None if empty else scan_file(f)
        except FileNotFoundError:  # an open episode discarded as we looked
            return
        if scan is None:
            if not live:  # (while a writer is live: the episode it is starting)
                self.notes.append(
                    f"{EPISODES}/{f.name} is an empty file: it holds no episode (a "
                    "recording by an earlier version, interrupted before its first bytes, "
                    "or not demokit's), so nothing is lost; demokit keeps what it cannot "
                    "prove it wrote: delete it yourself"
                )
            return
        try:
            if scan.end is not None and not scan.damage:
                info = info_from_end(scan, f.name)
            elif live:
                return
            else:
                episode = episode_from_scan(scan, salvage=True)
                info = info_of_episode(episode, episode.checksum(), f.name)
                self._salvaged[info.episode_id] = episode
                self.problems.append(
                    Problem("interrupted",
                            f"interrupted episode salvaged in memory with {episode.length} steps "
                            f"({scan.damage or 'no end marker'}); open a writer to keep it",
                            info.episode_id, f.name)
                )  # fmt: skip
            if info.episode_id not in infos:
                infos[info.episode_id] = info
        except (IntegrityError, DatasetError) as exc:
            eid = start_episode_id(scan)
            self.problems.append(Problem("unreadable", str(exc), eid, f.name))

    @property
    def episodes(self) -> Sequence[EpisodeInfo]:
        return self._infos

    def _rows_by_id(self) -> Mapping[str, EpisodeInfo]:
        return self._by_id

    def _scan(self, info: EpisodeInfo, want_frames: bool = True) -> Scan:
        return scan_file(
            self.path / EPISODES / info.location, want_frames=want_frames, expect=info.metadata
        )

    def load_episode(self, episode_id: str, verify: bool | None = None) -> Episode:
        info = self._info(episode_id)
        if episode_id in self._salvaged:
            return self._salvaged[episode_id]
        episode = _named(episode_from_scan(self._scan(info)), info)
        if self._verifying(verify):
            self.check_checksum(episode, info)
        return episode

    def _load_rows(self, info: EpisodeInfo, name: str, start: int, stop: int) -> np.ndarray:
        eid = info.episode_id
        if eid not in self._salvaged:
            rows = info.length + 1 if name == "observations" else info.length
            found = read_rows(self.path / EPISODES / info.location, name, start, stop, rows)
            if found is not None:
                return found
        # An interrupted file, or one without its summary: read it whole.
        episode = self.load_episode(eid, verify=False)
        return array_of(episode, name, f"episode {eid} of {self.path}")[start:stop]

    def _episode_layout(self, info: EpisodeInfo) -> Layout | None:
        if info.episode_id in self._salvaged:
            return Layout.of_episode(self._salvaged[info.episode_id])
        return read_layout(self.path / EPISODES / info.location)

    def load_arrays(
        self,
        names: Sequence[str] = ("observations", "actions", "proxy_rewards", "true_rewards"),
        episode_ids: Sequence[str] | None = None,
        verify: bool | None = None,
    ) -> FlatArrays:
        """See :meth:`DatasetReader.load_arrays`.

        A read takes each episode from the columns cache (:mod:`._columns`) when
        the cache holds it for the episode's index row and its file as it is now,
        and the cached arrays give the episode's checksum; a verified read also
        reads the file and requires its SHA-256 to be the one recorded. Other
        episodes are read from their files; those whose arrays match their checksum
        are then written into the cache.
        """
        ids = list(self.episode_ids if episode_ids is None else episode_ids)
        infos = [self._info(i) for i in ids]
        check = self._verifying(verify)
        columns = _columns.read_columns(self.path)
        if columns is not None and not all(n in columns.layout.specs for n in names):
            columns = None  # (an unknown name is refused by the episode files' path)
        folder = os.path.join(self.path, EPISODES, "")
        cached = _CacheCheck(columns, folder, self._salvaged, check)
        if columns is not None and cached.in_order(ids) and cached.holds_all(infos):
            arrays = {n: columns.arrays[n] for n in names}  # every episode, in the cache's order
            return FlatArrays(tuple(ids), columns.offsets.copy(), arrays)
        parts: dict[str, list[np.ndarray]] = {n: [] for n in names}
        lengths = []
        fresh: dict[str, tuple[Identity, Episode, Layout]] = {}
        want_frames = "observations" in names or check
        building = os.access(self.path, os.W_OK)  # (reads fill the cache in where they may)
        for info in infos:
            eid = info.episode_id
            k = cached.position(info)
            if k >= 0:
                assert columns is not None
                lengths.append(info.length)
                for n in names:
                    parts[n].append(columns.rows(k, n))
                continue
            if eid in self._salvaged:
                ep = self._salvaged[eid]
            else:
                before = _columns.identity(folder + info.location) if building else None
                scan = self._scan(info, want_frames)
                ep = _named(episode_from_scan(scan, frames=want_frames), info)
                if check:
                    self._check_arrays(ep, scan.layout, info)
                layout = scan.layout
                if before is not None and layout is not None and _cacheable(layout):
                    fresh[eid] = (before, ep, layout)
            lengths.append(ep.length)
            for n in names:
                parts[n].append(array_of(ep, n, f"episode {eid}"))
        offsets = np.zeros(len(ids) + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        arrays = {n: _concat(n, p) for n, p in parts.items()}
        if fresh:
            self._update_columns(columns, cached, fresh)
        return FlatArrays(tuple(ids), offsets, arrays)

    def _check_arrays(self, episode: Episode, layout: Layout | None, info: EpisodeInfo) -> None:
        """:meth:`check_checksum` of an episode decoded from its file under ``layout``."""
        if layout is None:
            self.check_checksum(episode, info)
            return
        arrays = {n: array_of(episode, n, info.episode_id) for n in layout.specs}
        if arrays_checksum(layout, arrays, episode.metadata) != info.checksum:
            self.check_checksum(episode, info)  # (raises, naming both checksums)

    def _update_columns(
        self,
        columns: _columns.Columns | None,
        cached: _CacheCheck,
        fresh: Mapping[str, tuple[Identity, Episode, Layout]],
    ) -> None:
        """Write the columns cache anew when episodes read from their files can go in it.

        It then holds, in index order, every episode it held that is still valid and
        every one just read whose file did not change while it was read and whose
        arrays match its checksum, with the SHA-256 of the file's bytes.
        """
        layout = None if columns is None else columns.layout
        folder = cached.folder
        keep: list[tuple[_columns.Entry, Mapping[str, np.ndarray]]] = []
        added = 0
        for info in self._infos:
            eid = info.episode_id
            if eid in self._salvaged:
                continue
            if eid in fresh:
                before, ep, ep_layout = fresh[eid]
                layout = ep_layout if layout is None else layout
                if ep_layout != layout:
                    continue
                arrays = {n: array_of(ep, n, eid) for n in layout.specs}
                if arrays_checksum(layout, arrays, ep.metadata) != info.checksum:
                    continue  # (damaged: never cached; a verified read names it)
                file = folder + info.location
                digest = _columns.file_digest(file)
                if digest is None or _columns.identity(file) != before:
                    continue  # changed while it was read
                entry = _columns.Entry(
                    eid, info.location, info.checksum, info.length, before, digest
                )
                keep.append((entry, arrays))
                added += 1
            elif columns is not None and layout == columns.layout:
                k = cached.position(info)
                if k >= 0:
                    keep.append((columns.entries[k], columns.episode_arrays(k)))
        if added and layout is not None:
            _columns.write_columns(self.path, layout, keep)

    def verify(self, progress: Callable[[int, int], None] | None = None) -> VerifyReport:
        problems = list(self.problems)
        for k, info in enumerate(self._infos):
            if info.episode_id not in self._salvaged:
                problems.extend(verify_file(self.path / EPISODES / info.location, info))
            if progress is not None:
                progress(k + 1, len(self._infos))
        notes = (*self.notes, *self._verify_columns())
        return VerifyReport(self.path, len(self._infos), tuple(problems), notes)

    def _verify_columns(self) -> list[str]:
        """Notes on the columns cache: arrays it lists that miss their checksum (never served)."""
        columns = _columns.read_columns(self.path)
        if columns is None:
            return []
        cached = _CacheCheck(columns, os.path.join(self.path, EPISODES, ""), self._salvaged)
        bad = [i.episode_id for i in self._infos if cached.listed(i) >= 0 > cached.position(i)]
        if not bad:
            return []
        return [
            f"{_columns.NAME} holds arrays of {len(bad)} episode(s) that do not give their "
            f"checksum ({', '.join(bad[:3])}{', ...' if len(bad) > 3 else ''}); a read never "
            "serves them and writes the cache anew"
        ]

    def close(self) -> None:
        self._salvaged.clear()

    def __repr__(self) -> str:
        return f"McapDatasetReader({str(self.path)!r}, task={self.task_id!r}, episodes={len(self)})"


def verify_file(path: Path, info: EpisodeInfo) -> list[Problem]:
    """Problems of one episode file compared to its index row (empty when sound)."""
    eid, loc = info.episode_id, path.name
    scan = scan_file(path, want_rendered=True)
    out: list[Problem] = []
    if scan.damage:
        kind = "truncated" if scan.damage.startswith("truncated") else "checksum"
        out.append(Problem(kind, f"{loc}: {scan.damage}", eid, loc))
        return out
    if scan.end is None:
        out.append(Problem("interrupted", f"{loc}: no end marker", eid, loc))
        return out
    if scan.file_damage:
        kind = "truncated" if "cut off" in scan.file_damage else "checksum"
        out.append(Problem(kind, f"{loc}: {scan.file_damage}", eid, loc))
    try:
        episode = episode_from_scan(scan)
    except (IntegrityError, DatasetError) as exc:
        out.append(Problem("unreadable", f"{loc}: {exc}", eid, loc))
        return out
    actual = episode.checksum()
    fields = FIELDS
    if actual != info.checksum and actual != scan.end.get("checksum"):  # the data changed
        out.append(
            Problem("checksum",
                    f"{loc}: checksum {actual[:12]} differs from the stored {info.checksum[:12]}",
                    eid, loc)
        )  # fmt: skip
        fields = tuple(f for f in FIELDS if f != "checksum")
    found = row_differences(info, info_of_episode(episode, actual, loc), fields)
    if found:
        out.append(row_problem(info, found, loc))
    rendered = render_problem(scan, episode.length)
    if rendered is not None:
        out.append(Problem("render", f"{loc}: {rendered}", eid, loc))
    return out


def _named(episode: Episode, info: EpisodeInfo) -> Episode:
    if episode.episode_id != info.episode_id:
        raise IntegrityError(
            f"Expected episode {info.episode_id} in {info.location}, got {episode.episode_id}"
        )
    if episode.length != info.length:
        raise IntegrityError(
            f"Expected {info.length} steps in episode {info.episode_id} ({info.location}) as its "
            f"index says, got {episode.length}; run demokit verify"
        )
    return episode


def _concat(name: str, parts: list[np.ndarray]) -> np.ndarray:
    if not parts:
        return np.empty((0,))
    try:
        return np.concatenate(parts)
    except ValueError as exc:
        raise DatasetError(
            f"Expected {name} of one shape in every episode, got {[p.shape[1:] for p in parts]}"
        ) from exc
