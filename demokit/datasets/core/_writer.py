"""The writer base both backends build on: the lock, new-episode checks, the open episode.

A backend writer says where a new episode goes (:meth:`StoreWriter._target`),
which sink streams it (:meth:`StoreWriter._sink`), how a finished or whole
episode enters the dataset, and what closing makes durable. Everything else
is here, once: the one-writer lock, refusing a closed writer, a second open
episode, another task or an id that exists, the bookkeeping of the open
episode, and closing (an open episode is discarded with a warning).
"""

from __future__ import annotations

import abc
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from demokit.datasets.core._files import WriterLock
from demokit.datasets.core._specs import Layout
from demokit.datasets.core._streaming import BufferedEpisodeWriter, EpisodeSink, PlanCache
from demokit.datasets.core._sync import Syncer
from demokit.datasets.core._workers import BufferPool
from demokit.datasets.core.api import DatasetWriter, EpisodeInfo, EpisodeWriter
from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.errors import DatasetError

log = logging.getLogger(__name__)


class StoreWriter(DatasetWriter):
    """A :class:`~demokit.datasets.core.api.DatasetWriter` with the parts every backend shares.

    Subclasses check the path, then call ``super().__init__``, which takes the
    lock and calls :meth:`_open_store` (releasing the lock if that fails).
    """

    def __init__(self, path: Path, task_id: str, lock_file: Path) -> None:
        self.path = path
        self.task_id = task_id
        self._open: BufferedEpisodeWriter | None = None
        self._open_id: str | None = None
        self._open_path: Path | None = None
        self._closed = False
        #: fsyncs finished files in the background (see :mod:`demokit.datasets.core._sync`).
        self._syncer = Syncer()
        #: One episode's buffers, reused by the next (see :class:`BufferPool`).
        self._buffers = BufferPool()
        #: One episode's layout and casts, reused by the next (see :class:`PlanCache`).
        self._plans = PlanCache()
        self._lock = WriterLock(lock_file, path)
        try:
            self._open_store()
        except BaseException:
            try:
                self._syncer.close()
            except OSError:
                pass  # the error that stopped the opening is the one to report
            finally:
                self._lock.release()
            raise

    # What a backend provides -------------------------------------------------
    @abc.abstractmethod
    def _open_store(self) -> None:
        """Create or check the dataset (the lock is held) and recover what a crash left."""

    @abc.abstractmethod
    def _finished_ids(self) -> set[str]:
        """Ids of the finished episodes (a new set)."""

    @abc.abstractmethod
    def _has(self, episode_id: str) -> bool:
        """Whether ``episode_id`` is a finished episode (without building a set)."""

    @abc.abstractmethod
    def _target(self, episode_id: str) -> Path:
        """The file a new episode is written to (its id is new)."""

    @abc.abstractmethod
    def _sink(self, target: Path) -> EpisodeSink:
        """The sink that streams a new episode into ``target``."""

    def _layout_hint(self) -> Layout | None:
        """The layout every episode must have (hdf5: one per dataset), if known."""
        return None

    @abc.abstractmethod
    def _keep(self, info: EpisodeInfo, target: Path, layout: Layout) -> None:
        """Take in a streamed episode that finished in ``target``."""

    @abc.abstractmethod
    def _add(self, episode: Episode, target: Path) -> EpisodeInfo:
        """Write a whole episode to ``target`` and take it in."""

    @abc.abstractmethod
    def _remove(self, episode_ids: list[str]) -> None:
        """Remove finished episodes (every id is in the dataset and not open)."""

    def _close_store(self) -> None:
        """Make everything durable before the lock is released."""

    # The shared part ---------------------------------------------------------
    def _check_new(self, metadata: EpisodeMetadata) -> Path:
        if self._closed:
            raise DatasetError(f"Expected an open writer on {self.path}, got a closed one")
        if self._open is not None:
            raise DatasetError(
                f"Expected no open episode in {self.path}, got {self._open_id}; "
                "finish or discard it first"
            )
        if metadata.task_id != self.task_id:
            raise DatasetError(
                f"Expected an episode of task {self.task_id!r} in dataset {self.path}, got "
                f"task {metadata.task_id!r} (episode {metadata.episode_id}); "
                "write it to a dataset of its own task"
            )
        if self._has(metadata.episode_id):
            raise self._exists(metadata.episode_id)
        return self._target(metadata.episode_id)

    def _exists(self, episode_id: str) -> DatasetError:
        return DatasetError(
            f"Expected a new episode id in {self.path}, got {episode_id!r} which exists; "
            "use next_episode_id()"
        )

    def begin_episode(self, metadata: EpisodeMetadata, observation: Any) -> EpisodeWriter:
        target = self._check_new(metadata)
        sink = self._sink(target)
        sink.syncer = self._syncer
        writer = BufferedEpisodeWriter(
            sink,
            metadata,
            observation,
            self._episode_closed,
            layout_hint=self._layout_hint(),
            buffers=self._buffers,
            plans=self._plans,
        )
        self._syncer.add_dir(target.parent)
        self._open = writer
        self._open_id = metadata.episode_id
        self._open_path = target
        return writer

    def _episode_closed(self, writer: EpisodeWriter, info: EpisodeInfo | None) -> None:
        target = self._open_path
        self._open = None
        self._open_id = None
        self._open_path = None
        if info is not None:
            assert isinstance(writer, BufferedEpisodeWriter) and writer.layout is not None
            assert target is not None
            self._keep(info, target, writer.layout)

    def add_episode(self, episode: Episode) -> EpisodeInfo:
        return self._add(episode, self._check_new(episode.metadata))

    def episode_ids(self) -> set[str]:
        ids = self._finished_ids()
        if self._open_id is not None:
            ids.add(self._open_id)
        return ids

    def next_episode_id(self, prefix: str = "ep") -> str:
        """The first free id of the form ``<prefix>-NNNNNN`` (from the count of episodes)."""
        n = self._count() + (self._open_id is not None)
        while (
            self._has(f"{prefix}-{n:06d}")
            or f"{prefix}-{n:06d}" == self._open_id
            or self._name_taken(f"{prefix}-{n:06d}")
        ):
            n += 1
        return f"{prefix}-{n:06d}"

    def _name_taken(self, episode_id: str) -> bool:
        """Whether a file the backend would create for ``episode_id`` is there already
        (a leftover kept because nothing proves it is demokit's). None by default."""
        return False

    def _count(self) -> int:
        """Finished episodes in all."""
        return len(self._finished_ids())

    def remove_episodes(self, episode_ids: Iterable[str]) -> list[str]:
        finished = self._finished_ids()
        asked = list(dict.fromkeys(episode_ids))
        if self._open_id is not None and self._open_id in asked:
            raise DatasetError(
                f"Expected finished episodes to remove, got {self._open_id}, which is being "
                "written; finish or discard it first"
            )
        ids = [eid for eid in asked if eid in finished]
        if ids:
            self._remove(ids)
        return ids

    def close(self) -> None:
        if self._closed:
            return
        try:
            if self._open is not None:
                log.warning(
                    "closing %s with episode %s still open: discarded", self.path, self._open_id
                )
                self._open.discard()
            self._close_store()
            self._sync()
        finally:
            self._closed = True
            self._syncer.close()
            self._lock.release()

    def _sync(self) -> None:
        """Wait until every finished file is on disk (a failed fsync: DatasetError)."""
        try:
            self._syncer.wait()
        except OSError as exc:
            raise DatasetError(
                f"Expected the episodes written to {self.path} to reach the disk, got {exc}; "
                "check the disk, then verify the dataset: demokit verify " + str(self.path)
            ) from exc


def check_level(backend: str, level: Any, lowest: int, highest: int) -> int:
    """A compression level within ``[lowest, highest]``, or a one-line DatasetError."""
    if isinstance(level, bool) or not isinstance(level, int) or not lowest <= level <= highest:
        raise DatasetError(
            f"Expected compression_level an integer in {lowest}..{highest} for the {backend} "
            f"backend, got {level!r}"
        )
    return level
