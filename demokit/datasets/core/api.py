"""The store's interface: a writer and a reader that every backend implements.

Writer and reader are separate objects with clear ownership. A
:class:`DatasetWriter` owns a dataset while it is open for appending (one
writer at a time); it streams steps into one open :class:`EpisodeWriter` at a
time, or adds whole :class:`~demokit.datasets.core.schema.Episode` objects. A
:class:`DatasetReader` opens a finished dataset, lists its episodes from a
cheap index (:class:`EpisodeInfo`, no arrays loaded), and loads episodes or
flat training arrays on demand.

Use :func:`demokit.datasets.open_dataset` and
:func:`demokit.datasets.open_writer` rather than the backend classes.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from demokit.datasets.core._specs import array_of
from demokit.datasets.core.schema import Episode, EpisodeMetadata, checksum_names
from demokit.errors import DatasetError, IntegrityError


@dataclass(frozen=True)
class EpisodeInfo:
    """One row of a dataset's episode index: what ranking needs, without arrays."""

    metadata: EpisodeMetadata
    length: int
    proxy_return: float
    true_return: float
    checksum: str
    #: Where the episode lives: a file name (mcap) or a group path (hdf5).
    location: str = ""

    @property
    def episode_id(self) -> str:
        return self.metadata.episode_id

    @property
    def implicit_return(self) -> float:
        return self.true_return - self.proxy_return


@dataclass(frozen=True)
class FlatArrays:
    """A dataset's episodes concatenated, with offsets.

    Episode ``i`` has steps ``step_offsets[i]:step_offsets[i + 1]`` in every
    per-step array and observations ``step_offsets[i] + i : step_offsets[i + 1] + i + 1``.
    Arrays that were not asked for are absent from ``arrays``.
    """

    episode_ids: tuple[str, ...]
    step_offsets: np.ndarray
    arrays: Mapping[str, np.ndarray] = field(default_factory=dict)

    def step_slice(self, i: int) -> slice:
        return slice(int(self.step_offsets[i]), int(self.step_offsets[i + 1]))

    def obs_slice(self, i: int) -> slice:
        return slice(int(self.step_offsets[i]) + i, int(self.step_offsets[i + 1]) + i + 1)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]


@dataclass(frozen=True)
class Problem:
    """One finding of :meth:`DatasetReader.verify`."""

    #: "checksum", "truncated", "interrupted", "unreadable", "mismatch" (index and file
    #: disagree), "view" (an hdf5 episode group that does not show its rows), "reward"
    #: (stored rewards that the channels do not give), "replay" (a re-simulation that
    #: diverges from the stored steps), "render" (an mcap file's ``/render`` topic that is
    #: not well-formed; the episode's arrays are not affected)
    kind: str
    message: str
    episode_id: str | None = None
    location: str | None = None


@dataclass(frozen=True)
class Recovery:
    """What a writer did, on opening, with an episode a crashed writer left behind."""

    location: str
    episode_id: str | None
    #: "indexed" (finished, taken in), "salvaged", "dropped" (moved aside), or, for an
    #: hdf5 file, "rolled back" (a merge cut off by the crash undone; episode_id None).
    outcome: str
    message: str


@dataclass(frozen=True)
class VerifyReport:
    """The outcome of verifying a dataset."""

    path: Path
    checked: int
    problems: tuple[Problem, ...] = ()
    #: What was not checked, and why (unknown reward definitions, episodes that
    #: cannot be replayed); notes are not problems.
    notes: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        return not self.problems


class EpisodeWriter(abc.ABC):
    """Streams the steps of one open episode into the store.

    Used as a context manager: leaving the block normally finishes the episode
    (status ``complete``) unless :meth:`finish` or :meth:`discard` was called;
    leaving it with an exception discards it.
    """

    @abc.abstractmethod
    def step(
        self,
        action: Any,
        observation: Any,
        proxy_reward: float,
        true_reward: float,
        terminated: bool,
        truncated: bool,
        channels: Mapping[str, Any] | None = None,
        timestamp: float | None = None,
    ) -> None:
        """Append one step. ``timestamp`` defaults to ``time.time()``."""

    @abc.abstractmethod
    def finish(self, status: str = "complete", **metadata: Any) -> EpisodeInfo:
        """Close the episode durably; ``metadata`` overrides fields (end_time, achieved_fps...)."""

    @abc.abstractmethod
    def discard(self) -> None:
        """Drop the episode: nothing of it stays in the dataset."""

    def flush(self) -> None:  # noqa: B027 (optional for backends that write at once)
        """Write the buffered steps now (writers also do it about once a second)."""

    @property
    @abc.abstractmethod
    def num_steps(self) -> int:
        """Steps written so far."""

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self.closed:
            if exc_type is None:
                self.finish()
            else:
                self.discard()

    @property
    @abc.abstractmethod
    def closed(self) -> bool:
        """True once finished or discarded."""


class DatasetWriter(abc.ABC):
    """Appends episodes of one task to a dataset it owns while open."""

    path: Path
    task_id: str
    backend: str
    #: What opening the dataset recovered from a crashed writer (empty normally).
    recovered: Sequence[Recovery] = ()

    @abc.abstractmethod
    def begin_episode(self, metadata: EpisodeMetadata, observation: Any) -> EpisodeWriter:
        """Open a new episode starting from its reset observation."""

    @abc.abstractmethod
    def add_episode(self, episode: Episode) -> EpisodeInfo:
        """Write a whole episode at once (import, convert)."""

    @abc.abstractmethod
    def episode_ids(self) -> set[str]:
        """Ids already in the dataset (to skip re-imports and pick new ids)."""

    @abc.abstractmethod
    def remove_episodes(self, episode_ids: Iterable[str]) -> list[str]:
        """Remove finished episodes from the dataset (an importer replacing its own).

        A crash part-way leaves each episode either removed or as it was, never half
        of one. Ids the dataset does not hold are ignored.

        Returns:
            The ids removed.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Make everything durable and release the dataset."""

    def next_episode_id(self, prefix: str = "ep") -> str:
        """The first free id of the form ``<prefix>-NNNNNN``."""
        taken = self.episode_ids()
        n = len(taken)
        while f"{prefix}-{n:06d}" in taken:
            n += 1
        return f"{prefix}-{n:06d}"

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class DatasetReader(abc.ABC):
    """Reads a dataset of one task, whatever its backend."""

    path: Path
    task_id: str
    backend: str
    #: Problems found while opening (interrupted episodes salvaged in memory, unreadable files).
    problems: Sequence[Problem] = ()
    #: Whether :meth:`load_episode` and :meth:`load_arrays` check checksums when their
    #: ``verify`` is left ``None`` (set by ``open_dataset(path, verify=True)``).
    verify_reads: bool = False

    @property
    @abc.abstractmethod
    def episodes(self) -> Sequence[EpisodeInfo]:
        """The index, in storage order."""

    @abc.abstractmethod
    def load_episode(self, episode_id: str, verify: bool | None = None) -> Episode:
        """Load one episode with all its arrays.

        Args:
            episode_id: Which episode.
            verify: Recompute its checksum and raise :class:`~demokit.errors.IntegrityError`
                when it differs from the index (``None``: :attr:`verify_reads`).
        """

    def load_range(
        self,
        episode_id: str,
        name: str = "observations",
        start: int = 0,
        stop: int | None = None,
    ) -> np.ndarray:
        """Rows ``[start, stop)`` of one array of one episode, without loading the rest.

        Only the stored rows (hdf5) or chunks (mcap) that hold the range are read, so
        a few frames of a long episode cost a few frames. Checksums cover whole
        episodes and are not checked here (the CRCs of the mcap chunks read are);
        use :meth:`load_episode` with ``verify=True`` for that.

        Args:
            episode_id: Which episode.
            name: ``"observations"`` (``T + 1`` rows: the reset observation first), a
                step array such as ``"actions"`` (``T`` rows) or ``"channel:<name>"``.
            start: First row, ``0 <= start``.
            stop: One past the last row, ``start <= stop <= rows``; ``None``: every row
                from ``start``.

        Returns:
            An array of ``stop - start`` rows with the stored dtype and row shape.

        Raises:
            DatasetError: An unknown episode or array, or a range outside the rows.

        >>> import tempfile, numpy as np
        >>> from demokit.datasets import open_writer, open_dataset, EpisodeMetadata
        >>> path = tempfile.mkdtemp() + "/demo"
        >>> with open_writer(path, "demokit/MountainCarRR-v0") as w:
        ...     meta = EpisodeMetadata("ep-000000", "demokit/MountainCarRR-v0")
        ...     with w.begin_episode(meta, np.zeros(2, np.float32)) as ep:
        ...         for t in range(5):
        ...             ep.step(1, np.full(2, t + 1, np.float32), -1.0, 0.0, False, t == 4)
        >>> with open_dataset(path) as ds:
        ...     ds.load_range("ep-000000", "observations", 2, 4)[:, 0].tolist()
        [2.0, 3.0]
        """
        info = self._info(episode_id)
        rows = info.length + 1 if name == "observations" else info.length
        first = 0 if start is None else start
        last = rows if stop is None else stop
        ints = all(isinstance(v, int | np.integer) and type(v) is not bool for v in (first, last))
        if not ints or not 0 <= first <= last <= rows:
            raise DatasetError(
                f"Expected 0 <= start <= stop <= {rows} (the rows of {name} in episode "
                f"{episode_id}), got start={start!r}, stop={stop!r}; pick a range inside the "
                "episode"
            )
        return self._load_rows(info, name, int(first), int(last))

    def array_names(self, episode_id: str) -> list[str]:
        """The store names of one episode's arrays, in checksum order.

        ``observations``, the step arrays, then ``channel:<name>`` by name: what
        :meth:`load_range` reads and what the episode's checksum covers.
        """
        info = self._info(episode_id)
        layout = self._episode_layout(info)
        if layout is not None:
            return list(layout.specs)

        return checksum_names(list(self.load_episode(episode_id, verify=False).channels))

    def _episode_layout(self, info: EpisodeInfo) -> Any:
        """The :class:`~demokit.datasets.core._specs.Layout` of an episode when known without
        reading its arrays (this default: the dataset's ``layout`` attribute, if any)."""
        return getattr(self, "layout", None)

    def _info(self, episode_id: str) -> EpisodeInfo:
        """The index row of ``episode_id``; raises DatasetError for an unknown id."""
        try:
            return self._rows_by_id()[episode_id]
        except KeyError:
            raise DatasetError(
                f"Expected an episode id of dataset {self.path}, got {episode_id!r}; "
                f"it has {len(self.episodes)} episodes (see .episode_ids)"
            ) from None

    def _rows_by_id(self) -> Mapping[str, EpisodeInfo]:
        """Episode id to index row (the backends keep one; this default builds it)."""
        return {info.episode_id: info for info in self.episodes}

    def _load_rows(self, info: EpisodeInfo, name: str, start: int, stop: int) -> np.ndarray:
        """Rows ``[start, stop)`` of array ``name`` of an episode (the range is checked).

        This default loads the whole episode; the backends read only the range.
        """

        episode = self.load_episode(info.episode_id)
        return array_of(episode, name, f"episode {info.episode_id} of {self.path}")[start:stop]

    @abc.abstractmethod
    def load_arrays(
        self,
        names: Sequence[str] = ("observations", "actions", "proxy_rewards", "true_rewards"),
        episode_ids: Sequence[str] | None = None,
        verify: bool | None = None,
    ) -> FlatArrays:
        """Concatenate the named arrays (schema arrays or ``channel:<name>``) of some episodes.

        With ``verify`` (``None``: :attr:`verify_reads`) every episode's arrays are read
        in full and its checksum recomputed; a mismatch raises
        :class:`~demokit.errors.IntegrityError` naming the episode.
        """

    @abc.abstractmethod
    def verify(self, progress: Callable[[int, int], None] | None = None) -> VerifyReport:
        """Recompute checksums and report damaged, truncated and interrupted episodes.

        ``progress`` is called with (episodes checked, episodes in all) as it goes.
        """

    @abc.abstractmethod
    def close(self) -> None: ...

    # Shared conveniences ----------------------------------------------------
    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def episode_ids(self) -> list[str]:
        return [e.episode_id for e in self.episodes]

    def iter_episodes(
        self, episode_ids: Sequence[str] | None = None, verify: bool | None = None
    ) -> Iterator[Episode]:
        for eid in self.episode_ids if episode_ids is None else episode_ids:
            yield self.load_episode(eid, verify=verify)

    def _verifying(self, verify: bool | None) -> bool:
        return self.verify_reads if verify is None else bool(verify)

    def check_checksum(self, episode: Episode, info: EpisodeInfo) -> None:
        """Raise :class:`~demokit.errors.IntegrityError` unless ``episode`` matches its index."""
        actual = episode.checksum()
        if actual != info.checksum:
            where = f"{self.path.name}:{info.location}" if info.location else self.path.name
            raise IntegrityError(
                f"Expected episode {info.episode_id} ({where}) to have its stored checksum "
                f"{info.checksum[:12]}, got {actual[:12]}: the stored data is damaged; run: "
                f"demokit verify {self.path}"
            )

    def fingerprint(self) -> str:
        """A digest of the episode checksums, in sorted id order: equal data, equal print."""
        import hashlib

        h = hashlib.sha256()
        for info in sorted(self.episodes, key=lambda e: e.episode_id):
            h.update(f"{info.episode_id}:{info.checksum};".encode())
        return h.hexdigest()[:16]

    def __enter__(self) -> DatasetReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
