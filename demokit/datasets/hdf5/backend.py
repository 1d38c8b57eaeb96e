"""The ``hdf5`` backend: one ``.h5`` file with flat arrays and an episode index.

File layout::

    /                     attrs: format, backend, schema_version, task_id, layout (JSON)
    /data/observations    all episodes' observations back to back (T + 1 rows each)
    /data/<step array>    actions, proxy_rewards, true_rewards, terminated, truncated,
                          timestamps (T rows each)
    /data/channels/<name> per-step channels (T rows each)
    /index/episode_id     one row per episode, in storage order
    /index/step_offset    N + 1 offsets: episode i has steps [off[i], off[i+1])
                          and observations [off[i] + i, off[i+1] + i + 1)
    /index/info           JSON of each episode's index row (metadata, returns, checksum)
    /episodes/<id>        schema 1 files only: a group per episode (attrs info,
                          step_start, step_stop, obs_start, obs_stop, and virtual
                          datasets that view its rows of /data); new files are
                          schema 2, without them (see :mod:`demokit.datasets.hdf5._file`)

Frames (see :attr:`~demokit.datasets.core._specs.ArraySpec.is_frame`) are stored one frame
a chunk, gzip-compressed at level 1: readable by any h5py without plugins. The
journal deflates each frame while recording, so merging copies the compressed
chunks as they are.

Crash safety: episodes never stream into the main file. A writer streams each
episode onto the end of a journal segment next to it
(``<name>.journal/NNNNNN.jrnl``, many episodes a segment, see
:mod:`demokit.datasets.hdf5._journal`) and merges finished episodes into the main
file in batches (:mod:`demokit.datasets.hdf5._merge`): appended in place under
an undo file (:mod:`demokit.datasets.hdf5._undo`), then the merged segments are
removed. A reader sees the main file plus any finished journal episode not
merged yet, and salvages an interrupted one (status ``salvaged``); after a
merge cut off by a crash it reads the file as it was before it. The next
writer rolls such a merge back and merges everything again, salvaging
interrupted episodes for good.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import re
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, BinaryIO, TypeVar

import numpy as np

from demokit._atomic import fsync_dir
from demokit._safe import inside, parse_json
from demokit.datasets.core._files import WriterLock, writer_active
from demokit.datasets.core._index import info_of_episode, info_to_dict
from demokit.datasets.core._specs import (
    Layout,
    array_of,
    build_episode,
    check_episode_layout,
    unknown_array,
)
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
    Episode,
    check_episode_id,
)
from demokit.datasets.hdf5._file import (
    BACKEND,
    array_path,
    check_root,
    create_empty,
    file_version,
    is_dataset,
    journal_dir,
    leftovers,
    lock_path,
    open_h5,
    read_index,
    read_layout,
    repair_index,
)
from demokit.datasets.hdf5._journal import (
    DEFLATE_LEVEL,
    SEGMENT_BYTES,
    JournalScan,
    JournalSink,
    Segment,
    create_segment,
    holds_nothing,
    scan_journal,
    write_journal,
)
from demokit.datasets.hdf5._journal import SUFFIX as JOURNAL_SUFFIX
from demokit.datasets.hdf5._merge import Source, merge_into, rebuild_without
from demokit.datasets.hdf5._undo import StaleUndoError, open_as_before, roll_back, undo_path
from demokit.errors import DatasetError, IntegrityError

log = logging.getLogger(__name__)

#: Merge the journal into the main file when it holds this many bytes and at least as
#: much as the main file (and at close).
MERGE_BYTES = 256 << 20


def members(path: Path) -> list[Path]:
    """The file, its journal folder and its undo file (the lock file aside)."""
    return [path, journal_dir(path), undo_path(path)]


def foreign_files(path: Path) -> list[Path]:
    """Files in a dataset's journal folder that demokit did not write (sorted)."""
    jdir = journal_dir(path)
    if not jdir.exists():
        return []
    if not jdir.is_dir() or jdir.is_symlink():
        return [jdir]
    own = re.compile(r"[0-9]+" + re.escape(JOURNAL_SUFFIX) + r"(\.broken)?")  # create_segment
    return [
        p
        for p in sorted(jdir.iterdir())
        if p.is_symlink() or not (p.is_file() and own.fullmatch(p.name))
    ]


def _segment(path: Path, file: Path) -> Path:
    """A journal segment found in the journal folder of ``path``: it, and the folder, must
    not lead elsewhere through a link (raises a one-line DatasetError)."""
    jdir = journal_dir(path)
    inside(jdir.parent, jdir.name, f"the journal folder of {path}")
    return inside(jdir, file.name, f"the journal of {path}")


def repair_file(path: Path) -> list[str]:
    """What ``verify --repair`` does to an hdf5 file before it opens a writer on it.

    Under the writer's lock: a merge cut off by a crash is rolled back, and a damaged
    layout attribute or index is rebuilt (:func:`~demokit.datasets.hdf5._file.repair_index`).

    Returns:
        One line per change.

    Raises:
        DatasetError: The undo file does not belong to the file, or the index cannot be
            rebuilt (nothing is changed then), or another writer has the dataset open.
    """
    lock = WriterLock(lock_path(path), path)
    try:
        actions = []
        if roll_back(path):
            actions.append(
                f"{undo_path(path).name}: rolled back: a merge cut off by a crash was undone; "
                "its episodes are merged again from the journal"
            )
        return actions + repair_index(path)
    finally:
        lock.release()


class Hdf5DatasetWriter(StoreWriter):
    """Appends episodes to an hdf5 dataset file (created if missing), through a journal."""

    backend = BACKEND
    #: The options :func:`demokit.datasets.open_writer` passes on.
    options = ("compression_level", "merge_bytes", "merge_growth")

    def __init__(
        self,
        path: Path,
        task_id: str,
        compression_level: int = DEFLATE_LEVEL,
        merge_bytes: int = MERGE_BYTES,
        merge_growth: float = 1.0,
    ) -> None:
        """Open (or create) the dataset.

        Args:
            path: The ``.h5`` file.
            task_id: The task of every episode.
            compression_level: gzip level of frames (observations of 4 KiB or more a
                row), 0 to 9; 1, the default, is fast.
            merge_bytes: Merge the journal into the main file once it holds this much...
            merge_growth: ...and at least this fraction of the main file's size, so that
                appending many episodes copies the main file a logarithmic number of
                times, not once per batch. Everything is merged at :meth:`close`.
        """
        self.compression_level = check_level(BACKEND, compression_level, 0, 9)
        self.merge_bytes = merge_bytes
        self.merge_growth = merge_growth
        if path.exists() and not is_dataset(path):
            raise DatasetError(
                f"Expected a demokit hdf5 dataset or a new path at {path}, got another file; "
                "choose another path"
            )
        path.parent.mkdir(parents=True, exist_ok=True)
        #: Finished episodes in the journal, not merged yet: their index row, layout and
        #: where their frames lie in their segment.
        self._pending: dict[str, tuple[EpisodeInfo, Layout, JournalScan]] = {}
        self._open_sink: JournalSink | None = None
        self._pending_bytes = 0
        #: The segment new episodes go to, and every segment the next merge empties.
        self._segment: Segment | None = None
        self._segments: set[Path] = set()
        super().__init__(path, task_id, lock_path(path))

    def _open_store(self) -> None:
        path, task_id = self.path, self.task_id
        if not path.exists():
            create_empty(path, task_id)
        rolled_back = roll_back(path)  # a merge cut off by a kill: the file as before it
        with open_h5(path) as f:
            found = check_root(f, path)
            self._layout: Layout | None = read_layout(f, path)
            index = read_index(f, path, self._layout)
            self._main_ids = set(index.episode_ids)
            self._groups = file_version(f) == "1"  # a group of views per episode
        if found != task_id:
            raise DatasetError(
                f"Expected episodes of task {found!r} in dataset {path}, got task "
                f"{task_id!r}; write this task to another dataset"
            )
        self._jdir = journal_dir(path)
        inside(path.parent, self._jdir.name, f"the journal folder of {path}")  # not a link out
        self._jdir.mkdir(exist_ok=True)
        for leftover in leftovers(path):  # a killed rewrite's copy (its process is gone)
            leftover.unlink()
        undone = Recovery(undo_path(path).name, None, "rolled back",
                          "a merge that did not finish was undone; its episodes are merged "
                          "again from the journal")  # fmt: skip
        self.recovered: list[Recovery] = [undone] if rolled_back else []
        if rolled_back:
            log.warning("recovered %s (%s): %s", undone.location, undone.outcome, undone.message)
        self.recovered += self._recover()

    def _recover(self) -> list[Recovery]:
        """Take in what the journal holds: finished episodes, interrupted ones salvaged."""
        out: list[Recovery] = []
        scans: list[JournalScan] = []
        broken: set[Path] = set()  # a segment with a part that cannot be salvaged
        for f in sorted(self._jdir.glob("*" + JOURNAL_SUFFIX)):
            try:
                _segment(self.path, f)
            except DatasetError as exc:  # a link that leads elsewhere: moved aside, not read
                f.replace(f.with_name(f.name + ".broken"))
                out.append(Recovery(f.name, None, "dropped", f"{exc}; moved to {f.name}.broken"))
                continue
            self._segments.add(f)
            scans.extend(scan_journal(f))
        finished = {js.episode_id for js in scans if js.end is not None}
        salvaged: list[Episode] = []
        for js in scans:
            eid, name = js.episode_id, js.path.name
            if eid is not None and (eid in self._main_ids or eid in self._pending):
                continue  # merged before a crash, its segment not yet removed
            if js.end is not None and js.layout is not None:
                self._add_pending(js.end, js.layout, js)
                out.append(Recovery(name, eid, "indexed", "finished episode in the journal"))
                continue
            if eid is not None and eid in finished:
                continue  # a cut-off try of an episode finished later: superseded
            try:
                episode = js.episode(salvage=True)
            except IntegrityError as exc:
                broken.add(js.path)
                out.append(Recovery(name, eid, "dropped", f"{exc}; moved to {name}.broken"))
                continue
            salvaged.append(episode)
            out.append(
                Recovery(name, eid, "salvaged",
                         f"interrupted episode salvaged with {episode.length} steps "
                         f"({js.damage or 'no end marker'})")
            )  # fmt: skip
        for ep in salvaged:
            self._journal_episode(ep)
        self._segments -= broken
        self.merge()
        for f in sorted(broken):  # its salvageable episodes are in the main file now
            f.replace(f.with_name(f.name + ".broken"))
        empty = [  # set aside by earlier versions, which did so with segments cut off empty
            f
            for f in sorted(self._jdir.glob("*" + JOURNAL_SUFFIX + ".broken"))
            if f.name.split(".")[0].isdigit() and f.is_file() and holds_nothing(f)
        ]
        for f in empty:
            f.unlink()
            out.append(Recovery(f.name, None, "dropped", "empty journal segment removed"))
        if broken or empty:
            fsync_dir(self._jdir)
        for r in out:
            log.warning("recovered %s (%s): %s", r.location, r.outcome, r.message)
        return out

    def _add_pending(self, info: EpisodeInfo, layout: Layout, scan: JournalScan) -> None:
        if layout is not self._layout:
            self._layout = check_episode_layout(layout, self._layout, info.episode_id)
        self._pending[info.episode_id] = (info, layout, scan)
        self._pending_bytes += scan.size

    # Writing ----------------------------------------------------------------
    def _finished_ids(self) -> set[str]:
        return self._main_ids | set(self._pending)

    def _has(self, episode_id: str) -> bool:
        return episode_id in self._main_ids or episode_id in self._pending

    def _count(self) -> int:
        return len(self._main_ids) + len(self._pending)

    def _target(self, episode_id: str) -> Path:
        check_episode_id(episode_id)
        return self._current_segment().path

    def _current_segment(self) -> Segment:
        """The segment a new episode goes to: a new one when none is open, or it is full."""
        seg = self._segment
        if seg is None or not seg.usable or seg.pos >= SEGMENT_BYTES:
            self._close_segment()
            seg = self._segment = create_segment(self._jdir)
            self._segments.add(seg.path)
            self._syncer.add_dir(self._jdir)
        return seg

    def _close_segment(self) -> None:
        seg, self._segment = self._segment, None
        if seg is not None:
            seg.close()
            if not seg.usable:  # it ends with an episode left for the next writer to salvage
                self._segments.discard(seg.path)

    def _sink(self, target: Path) -> JournalSink:
        self._open_sink = JournalSink(self._current_segment(), self.compression_level)
        return self._open_sink

    def _layout_hint(self) -> Layout | None:
        return self._layout

    def _keep(self, info: EpisodeInfo, target: Path, layout: Layout) -> None:
        # No merge here: a recording loop must not wait on one between episodes. The
        # journal is as safe as the main file; close() (or merge()) folds it in.
        sink, self._open_sink = self._open_sink, None
        assert sink is not None
        self._add_pending(self._located(info, target), layout, sink.scan)

    def _journal_episode(self, episode: Episode) -> EpisodeInfo:
        layout = check_episode_layout(Layout.of_episode(episode), self._layout, episode.episode_id)
        seg = self._current_segment()
        info = self._located(info_of_episode(episode, episode.checksum(), ""), seg.path)
        scan = write_journal(seg, episode, layout, info, self.compression_level, self._syncer)
        self._add_pending(info, layout, scan)
        return info

    def _add(self, episode: Episode, target: Path) -> EpisodeInfo:
        info = self._journal_episode(episode)
        self._maybe_merge()
        return info

    def _maybe_merge(self) -> None:
        main = self.path.stat().st_size
        if self._pending_bytes >= max(self.merge_bytes, self.merge_growth * main):
            self.merge()

    def merge(self) -> None:
        """Merge every finished journal episode into the main file now.

        The journal's segments are removed after it, but for the one that holds an
        episode being recorded (removed by the next merge).
        """
        if self._open is None:
            self._close_segment()
        if self._pending:
            with contextlib.ExitStack() as files:
                opened: dict[Path, BinaryIO] = {}  # each segment read through one handle
                sources = []
                for info, layout, js in self._pending.values():
                    if js.end is None or js.damage:
                        raise IntegrityError(
                            f"Expected a finished episode in journal {js.path.name}, got "
                            f"{js.damage or 'no end marker'}; reopen the dataset to recover"
                        )
                    if js.path not in opened:
                        opened[js.path] = files.enter_context(open(js.path, "rb"))
                    batches = js.batches(deflated_rows=True, file=opened[js.path])
                    sources.append(Source(info, layout, batches, js.path))
                merge_into(self.path, sources)
            self._main_ids.update(self._pending)
            self._pending.clear()
            self._pending_bytes = 0
        doomed = self._segments - ({self._segment.path} if self._segment is not None else set())
        if doomed:  # in the main file now: readers skip their episodes till they go
            self._syncer.forget(doomed)
            for seg in sorted(doomed):
                self._syncer.remove(seg)
            self._segments -= doomed

    def _remove(self, episode_ids: list[str]) -> None:
        """Remove finished episodes: the journal is merged, then the main file is rewritten
        without them (a new file, then ``os.replace``)."""
        if any(eid in self._pending for eid in episode_ids):
            self.merge()
        rebuild_without(self.path, set(episode_ids))
        self._main_ids -= set(episode_ids)

    def _located(self, info: EpisodeInfo, segment: Path) -> EpisodeInfo:
        """The index row with its location: the episode's group in a schema 1 file, else its
        journal segment (until the merge gives it its index row)."""
        where = f"episodes/{info.episode_id}" if self._groups else segment.name
        return replace(info, location=where)

    def _close_store(self) -> None:
        self.merge()
        self._sync()  # the merged segments removed
        if self._jdir.exists() and not any(self._jdir.iterdir()):
            self._jdir.rmdir()

    def __repr__(self) -> str:
        return f"Hdf5DatasetWriter({str(self.path)!r}, task={self.task_id!r})"


class Hdf5DatasetReader(DatasetReader):
    """Reads an hdf5 dataset file plus any episodes still in its journal."""

    backend = BACKEND

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: Any = None
        self._view: Any = None
        self._open()

    def _open(self) -> None:
        """Read the main file's index and the journal; again if a merge raced with us."""
        for attempt in range(5):
            try:
                self._open_once()
                return
            except (FileNotFoundError, _FileChanged):  # a merge went on while we read
                if attempt == 4:
                    raise IntegrityError(
                        f"Expected {self.path} to hold still while it is opened, got a writer "
                        "merging into it again and again; open it again"
                    ) from None
                time.sleep(0.05)

    def _open_once(self) -> None:
        path = self.path
        self.close()
        undo = undo_path(path)
        since = time.monotonic()
        while undo.exists() and writer_active(lock_path(path)):  # a merge is under way
            if time.monotonic() - since > MERGE_WAIT_S:
                raise DatasetError(
                    f"Expected the writer of {path} to finish its merge, got one still going "
                    f"after {MERGE_WAIT_S:.0f} s; open the dataset again once it has"
                )
            time.sleep(0.02)
        stamp = _stamp(path)
        stale: StaleUndoError | None = None
        if undo.exists() or undo.is_symlink():  # a merge cut off: the file as it was before
            try:
                self._f, self._view = open_as_before(path, rdcc_nbytes=64 << 20)
            except StaleUndoError as exc:  # not this file's: read the file as it is
                stale = exc
                log.warning("%s", exc)
            except OSError as exc:
                raise IntegrityError(
                    f"Expected a readable HDF5 file at {path}, got {exc}; the file is damaged"
                ) from exc
        if self._f is None:
            self._f = open_h5(path)
        self._stamp = stamp
        try:
            self.task_id = check_root(self._f, path)
            self._groups = file_version(self._f) == "1"  # a group of views per episode
            self.layout: Layout | None = read_layout(self._f, path)
            index = read_index(self._f, path, self.layout)
        except DatasetError:
            self.close()
            self._check_still()  # (a merge under way, not damage: read again)
            raise
        except (OSError, KeyError, ValueError) as exc:
            self.close()
            self._check_still()
            raise IntegrityError(
                f"Expected a readable demokit index in {path}, got {exc!r}; the file is damaged"
            ) from exc
        self._offsets = index.offsets
        self._infos: list[EpisodeInfo] = index.infos
        self._check_still()
        self._row = {info.episode_id: i for i, info in enumerate(self._infos)}
        self.problems: list[Problem] = []
        if stale is not None:
            self.problems.append(Problem("mismatch", str(stale), None, undo.name))
        if self._view is not None:
            name = undo_path(path).name
            self.problems.append(
                Problem("interrupted",
                        f"a merge into {path.name} did not finish ({name}: a kill, a crash or "
                        "a failed write such as a full disk); the file is read as it was "
                        "before it, with the journal; run demokit verify "
                        "--repair (or open a writer) to roll it back for good", None, name)
            )  # fmt: skip
        self._journal: dict[str, JournalScan] = {}
        self._salvaged: dict[str, Episode] = {}
        self._read_journal()
        self._all = self._infos + [self._journal_info(eid) for eid in self._journal]
        self._by_id = {i.episode_id: i for i in self._all}

    def _read_journal(self) -> None:
        jdir = journal_dir(self.path)
        if not jdir.is_dir():
            return
        live = writer_active(lock_path(self.path))
        files = [_segment(self.path, f) for f in sorted(jdir.glob("*" + JOURNAL_SUFFIX))]
        scans = [js for f in files for js in scan_journal(f)]
        finished = {js.episode_id for js in scans if js.end is not None}
        for js in scans:
            eid, name = js.episode_id, js.path.name
            if eid is None:
                self.problems.append(
                    Problem("unreadable", f"journal {name}: {js.damage}", None, name)
                )
                continue
            if eid in self._row:
                continue
            if js.end is not None:
                self._journal[eid] = js
                continue
            if live or eid in finished:
                continue  # the episode being recorded right now, or one superseded
            try:
                self._salvaged[eid] = js.episode(salvage=True)
                self._journal[eid] = js
                self.problems.append(
                    Problem("interrupted",
                            f"interrupted episode in journal {name} salvaged in memory with "
                            f"{self._salvaged[eid].length} steps; open a writer to keep it",
                            eid, name)
                )  # fmt: skip
            except IntegrityError as exc:
                self.problems.append(Problem("unreadable", str(exc), eid, name))

    def _journal_info(self, eid: str) -> EpisodeInfo:
        js = self._journal[eid]
        if js.end is not None:  # (v1 files: its group-to-be; else where it is now)
            return js.end if js.end.location else replace(js.end, location=js.path.name)
        ep = self._salvaged[eid]
        return info_of_episode(ep, ep.checksum(), js.path.name)

    @property
    def episodes(self) -> Sequence[EpisodeInfo]:
        return self._all

    def _rows_by_id(self) -> Mapping[str, EpisodeInfo]:
        return self._by_id

    def _check_still(self) -> None:
        """Raise _FileChanged if the main file changed since it was opened (a merge)."""
        if _stamp(self.path) != self._stamp:
            raise _FileChanged

    def _following(self, call: Callable[[], _T]) -> _T:
        """``call()``, opened again and repeated if a merge changed the file under it."""
        for attempt in range(5):
            try:
                return call()
            except (FileNotFoundError, _FileChanged):
                if attempt == 4:
                    raise IntegrityError(
                        f"Expected {self.path} to hold still while it is read, got a writer "
                        "merging into it again and again; read it again"
                    ) from None
                self._open()
        raise AssertionError("unreachable")

    def _read(self, name: str, sl: slice) -> np.ndarray:
        """Rows of an array of the main file (_FileChanged if a merge changed the file)."""
        self._check_still()
        try:
            ds = self._f[array_path(name)]
        except KeyError:
            names = list(self.layout.specs) if self.layout else []
            raise unknown_array(name, f"dataset {self.path}", names) from None
        try:
            rows = np.asarray(ds[sl])
        except OSError as exc:
            self._check_still()  # (a merge, not damage)
            raise IntegrityError(
                f"Expected readable rows {sl.start}:{sl.stop} of {name} in {self.path}, got {exc}"
            ) from exc
        self._check_still()
        return rows

    def _slices(self, i: int) -> tuple[slice, slice]:
        a, b = int(self._offsets[i]), int(self._offsets[i + 1])
        return slice(a, b), slice(a + i, b + i + 1)

    def load_episode(self, episode_id: str, verify: bool | None = None) -> Episode:
        return self._following(lambda: self._load_episode(episode_id, verify))

    def _load_episode(self, episode_id: str, verify: bool | None) -> Episode:
        info = self._info(episode_id)
        if episode_id in self._journal:
            if episode_id in self._salvaged:
                return self._salvaged[episode_id]
            episode = self._journal[episode_id].episode()  # (gone: merged since we opened)
            if self._verifying(verify):
                self.check_checksum(episode, info)
            return episode
        assert self.layout is not None
        steps, obs = self._slices(self._row[episode_id])
        if steps.stop - steps.start != info.length:
            raise IntegrityError(
                f"Expected {info.length} steps in episode {episode_id} of {self.path.name}, got "
                f"{steps.stop - steps.start} in its index; the index is damaged"
            )
        arrays = {
            n: self._read(n, obs if n == "observations" else steps) for n in self.layout.specs
        }
        episode = build_episode(info.metadata, arrays, self.layout)
        if self._verifying(verify):
            self.check_checksum(episode, info)
        return episode

    def _load_rows(self, info: EpisodeInfo, name: str, start: int, stop: int) -> np.ndarray:
        return self._following(lambda: self._rows_of(info, name, start, stop))

    def _rows_of(self, info: EpisodeInfo, name: str, start: int, stop: int) -> np.ndarray:
        eid = info.episode_id
        if eid not in self._row:  # still in the journal: small, read whole
            episode = self._load_episode(eid, verify=False)
            return array_of(episode, name, f"episode {eid} of {self.path}")[start:stop]
        row = self._row[eid]
        steps, obs = self._slices(row)
        if steps.stop - steps.start != info.length:
            raise IntegrityError(
                f"Expected {info.length} steps in episode {eid} of {self.path.name}, got "
                f"{steps.stop - steps.start} in its index; the index is damaged"
            )
        if self.layout is None or name not in self.layout.specs:
            self._read(name, slice(0, 0))  # raises the unknown-name error
        base = obs.start if name == "observations" else steps.start
        return self._read(name, slice(base + start, base + stop))

    def load_arrays(
        self,
        names: Sequence[str] = ("observations", "actions", "proxy_rewards", "true_rewards"),
        episode_ids: Sequence[str] | None = None,
        verify: bool | None = None,
    ) -> FlatArrays:
        return self._following(lambda: self._load_arrays(names, episode_ids, verify))

    def _load_arrays(
        self, names: Sequence[str], episode_ids: Sequence[str] | None, verify: bool | None
    ) -> FlatArrays:
        ids = list(self.episode_ids if episode_ids is None else episode_ids)
        for eid in ids:
            self._info(eid)
        check = self._verifying(verify)
        asked = list(names)
        if check and self.layout is not None:  # a checksum needs every array
            names = [*asked, *(n for n in self.layout.specs if n not in asked)]
        main = [eid for eid in ids if eid in self._row]
        rows = [self._row[eid] for eid in main]
        parts: dict[str, list[np.ndarray]] = {n: [] for n in asked}
        lengths: list[int] = []
        # Main-file episodes, as runs of consecutive rows (one read per run and array).
        order = list(range(len(ids)))
        pieces: dict[int, dict[str, np.ndarray]] = {}
        for run in _runs(rows):
            first, last = run[0], run[-1]
            s0, s1 = int(self._offsets[first]), int(self._offsets[last + 1])
            data = {}
            for n in names:
                sl = slice(s0 + first, s1 + last + 1) if n == "observations" else slice(s0, s1)
                data[n] = self._read(n, sl)
            for r in run:
                a, b = int(self._offsets[r]) - s0, int(self._offsets[r + 1]) - s0
                if b - a != self._infos[r].length:
                    raise IntegrityError(
                        f"Expected {self._infos[r].length} steps in episode "
                        f"{self._infos[r].episode_id} of {self.path.name}, got {b - a} in its "
                        "index; the index is damaged"
                    )
                pieces[r] = {
                    n: v[a + (r - first) : b + (r - first) + 1] if n == "observations" else v[a:b]
                    for n, v in data.items()
                }
                if check and self.layout is not None:
                    info = self._infos[r]
                    self.check_checksum(build_episode(info.metadata, pieces[r], self.layout), info)
        for k in order:
            eid = ids[k]
            if eid in self._row:
                piece = pieces[self._row[eid]]
                lengths.append(self._infos[self._row[eid]].length)
            else:
                ep = self._load_episode(eid, verify=check)
                lengths.append(ep.length)
                piece = {n: ep.get_array(n) for n in asked}
            for n in asked:
                parts[n].append(piece[n])
        offsets = np.zeros(len(ids) + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        arrays = {}
        for n, p in parts.items():
            if len(p) == 1:
                arrays[n] = p[0]
            elif p:
                arrays[n] = np.concatenate(p)
            else:
                arrays[n] = np.empty((0,))
        return FlatArrays(tuple(ids), offsets, arrays)

    def verify(self, progress: Callable[[int, int], None] | None = None) -> VerifyReport:
        problems = list(self.problems)
        for k, info in enumerate(self._infos):
            if progress is not None:
                progress(k, len(self._all))
            if self._groups:
                problems.extend(self._check_group(k, info))
            try:
                ep = self.load_episode(info.episode_id)
                actual = ep.checksum()
            except (IntegrityError, DatasetError, OSError) as exc:
                problems.append(Problem("unreadable", str(exc), info.episode_id, info.location))
                continue
            if actual != info.checksum:
                problems.append(
                    Problem("checksum",
                            f"{self.path.name}:{info.location}: checksum {actual[:12]} differs "
                            f"from the stored {info.checksum[:12]}",
                            info.episode_id, f"{self.path.name}:{info.location}")
                )  # fmt: skip
        for eid, js in self._journal.items():
            if eid in self._salvaged:
                continue
            try:
                actual = js.episode().checksum()
            except IntegrityError as exc:
                problems.append(Problem("unreadable", str(exc), eid, js.path.name))
                continue
            if js.end is not None and actual != js.end.checksum:
                problems.append(
                    Problem("checksum", f"{js.path.name}: checksum differs", eid, js.path.name)
                )
        if progress is not None:
            progress(len(self._all), len(self._all))
        return VerifyReport(self.path, len(self._all), tuple(problems))

    def _check_group(self, row: int, info: EpisodeInfo) -> list[Problem]:
        """Problems of an episode's group: attributes and views that disagree with the index."""
        eid = info.episode_id
        where = f"{self.path.name}:episodes/{eid}"

        def problem(message: str) -> Problem:
            return Problem("view", f"{where}: {message}", eid, where)

        group = self._f.get(f"episodes/{eid}")
        if group is None:
            return [problem("no such group; the index lists the episode but its group is gone")]
        steps, obs = self._slices(row)
        want = {
            "step_start": steps.start,
            "step_stop": steps.stop,
            "obs_start": obs.start,
            "obs_stop": obs.stop,
        }
        out = []
        for name, value in want.items():
            got = group.attrs.get(name)
            if got is None or int(got) != value:
                out.append(problem(f"attribute {name} is {got}, the index gives {value}"))
        try:
            stored = parse_json(str(group.attrs.get("info", "")), f"{group.name} of {self.path}")
        except DatasetError:
            stored = None
        if stored != json.loads(json.dumps(info_to_dict(info))):
            out.append(problem("attribute info differs from the index row"))
        if self.layout is None:
            return out
        views = {f"data/{k}" for k in group if k != "channels"}
        if "channels" in group:
            views |= {f"data/channels/{k}" for k in group["channels"]}
        expected = {array_path(n) for n in self.layout.specs}
        if views != expected:
            out.append(problem(f"views {sorted(views ^ expected)} missing or unexpected"))
        for name in self.layout.specs:
            path = array_path(name)
            if path not in views:
                continue
            sl = obs if name == "observations" else steps
            ds = group[path[len("data/") :]]
            rows = sl.stop - sl.start
            try:
                maps = ds.virtual_sources() if ds.is_virtual else []
            except RuntimeError:  # h5py cannot describe an empty selection
                maps = []
            ok = ds.shape[:1] == (rows,) and (len(maps) == 1 or (rows == 0 and not maps))
            if ok and maps:
                m = maps[0]
                ok = m.file_name == "." and m.dset_name.lstrip("/") == path
                points = m.src_space.get_select_npoints()
                ok = ok and points == rows * math.prod(ds.shape[1:])
                if ok and rows:
                    lo, hi = m.src_space.get_select_bounds()
                    ok = (lo[0], hi[0] + 1) == (sl.start, sl.stop)
            if not ok:
                bounds = f"{len(maps)} sources, {ds.shape[0]} rows"
                if len(maps) == 1 and maps[0].src_space.get_select_npoints():
                    lo, hi = maps[0].src_space.get_select_bounds()
                    bounds = f"{maps[0].dset_name}[{lo[0]}:{hi[0] + 1}]"
                out.append(
                    problem(f"view {path[len('data/') :]} shows {bounds}, the index gives "
                            f"/{path}[{sl.start}:{sl.stop}]")
                )  # fmt: skip
        return out

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        if self._view is not None:
            self._view.close()
            self._view = None

    def __repr__(self) -> str:
        return f"Hdf5DatasetReader({str(self.path)!r}, task={self.task_id!r}, episodes={len(self)})"


#: Seconds a reader waits for a writer's merge to finish before it gives up.
MERGE_WAIT_S = 60.0

_T = TypeVar("_T")


class _FileChanged(Exception):
    """The main file changed under a reader (a writer merged into it): open it again."""


def _stamp(path: Path) -> tuple[int, int, int]:
    """What changes when a merge writes to the main file: inode, size, modification time."""
    st = os.stat(path)
    return st.st_ino, st.st_size, st.st_mtime_ns


def _runs(rows: list[int]) -> Iterator[list[int]]:
    run: list[int] = []
    for r in rows:
        if run and r != run[-1] + 1:
            yield run
            run = []
        run.append(r)
    if run:
        yield run
