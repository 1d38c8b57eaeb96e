"""Array layouts and the buffered episode writer that both backends share.

A *layout* names every array of an episode with its dtype and per-row shape.
The streaming writer infers it from the first observation and the first step,
buffers steps in preallocated numpy arrays, and hands whole batches to a
backend *sink* about once a second (or when the buffer is full). Checksums
and returns are accumulated batch by batch, so memory stays flat however long
the episode is.
"""

from __future__ import annotations

import abc
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from demokit.datasets._workers import BatchStore, ThreadWorker, buffer_sets
from demokit.datasets.api import EpisodeInfo, EpisodeWriter
from demokit.datasets.schema import (
    STATUSES,
    STEP_ARRAYS,
    Episode,
    EpisodeMetadata,
    array_entry,
    checksum_names,
    combine_checksum,
)
from demokit.errors import DatasetError, IntegrityError

#: Fixed dtypes of the schema's step arrays (observations, actions and channels keep theirs).
FIXED_DTYPES: dict[str, np.dtype] = {
    "proxy_rewards": np.dtype("<f8"),
    "true_rewards": np.dtype("<f8"),
    "terminated": np.dtype("?"),
    "truncated": np.dtype("?"),
    "timestamps": np.dtype("<f8"),
}

#: Seconds between flushes of a streaming episode.
FLUSH_INTERVAL_S = 1.0
#: Bytes a streaming episode buffers at most before it flushes.
BUFFER_BYTES = 8 * 1024 * 1024

_KINDS = "biuf"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


#: Whether a streaming episode hashes and compresses on helper threads beside its
#: writer thread (with three cores or more: one stays with the recording loop).
_PARALLEL = _cores() >= 3


@dataclass(frozen=True)
class ArraySpec:
    """The dtype and per-row shape of one stored array."""

    dtype: np.dtype
    shape: tuple[int, ...]

    @property
    def row_bytes(self) -> int:
        return int(self.dtype.itemsize * math.prod(self.shape))

    def to_json(self) -> list[Any]:
        return [self.dtype.str, list(self.shape)]

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> ArraySpec:
        return cls(np.dtype(data[0]), tuple(int(n) for n in data[1]))

    @classmethod
    def of_rows(cls, name: str, arr: np.ndarray) -> ArraySpec:
        """The spec of an array whose first axis is rows."""
        return cls(_storable_dtype(name, arr.dtype), tuple(int(n) for n in arr.shape[1:]))

    @classmethod
    def of_value(cls, name: str, value: Any) -> ArraySpec:
        """The spec of one row, from a value (scalar or array)."""
        arr = np.asarray(value)
        return cls(_storable_dtype(name, arr.dtype), tuple(int(n) for n in arr.shape))


def _storable_dtype(name: str, dtype: np.dtype) -> np.dtype:
    if dtype.kind not in _KINDS or dtype.itemsize > 8:
        raise DatasetError(
            f"Expected {name} of a boolean, integer or float dtype, got {dtype}; "
            "convert it to a numeric numpy array before storing"
        )
    return dtype.newbyteorder("<") if dtype.itemsize > 1 else dtype


class Layout:
    """Name to :class:`ArraySpec` for every array of an episode, in canonical order."""

    def __init__(self, specs: Mapping[str, ArraySpec]) -> None:
        missing = [n for n in ("observations", "actions", *FIXED_DTYPES) if n not in specs]
        if missing:
            raise DatasetError(f"Expected a layout with {missing}, got {sorted(specs)}")
        self.specs: dict[str, ArraySpec] = {n: specs[n] for n in self.canonical_names(specs)}
        self._json: str | None = None

    @staticmethod
    def canonical_names(names: Sequence[str] | Mapping[str, Any]) -> list[str]:
        """Schema arrays in checksum order, then the channels of ``names`` by name."""
        channels = sorted(n[len("channel:") :] for n in names if n.startswith("channel:"))
        return checksum_names(channels)

    @property
    def channel_names(self) -> list[str]:
        return [n[len("channel:") :] for n in self.specs if n.startswith("channel:")]

    @property
    def step_names(self) -> list[str]:
        """Every array but observations (those with T rows)."""
        return [n for n in self.specs if n != "observations"]

    def to_json(self) -> str:
        if self._json is None:
            self._json = json.dumps({n: s.to_json() for n, s in self.specs.items()})
        return self._json

    @classmethod
    def from_json(cls, text: str) -> Layout:
        return cls({n: ArraySpec.from_json(v) for n, v in json.loads(text).items()})

    @classmethod
    def of_episode(cls, episode: Episode) -> Layout:
        """The layout of an episode held in memory."""
        specs = {"observations": ArraySpec.of_rows("observations", episode.observations)}
        for name in STEP_ARRAYS:
            specs[name] = ArraySpec.of_rows(name, getattr(episode, name))
        for cname, arr in episode.channels.items():
            specs[f"channel:{cname}"] = ArraySpec.of_rows(f"channel {cname!r}", np.asarray(arr))
        return cls(specs)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Layout) and self.specs == other.specs

    def __hash__(self) -> int:
        return hash(self.to_json())

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={s.dtype}{s.shape}" for n, s in self.specs.items())
        return f"Layout({inner})"


def episode_arrays(episode: Episode, layout: Layout) -> dict[str, np.ndarray]:
    """The episode's arrays by store name, cast to the layout's dtypes."""
    out: dict[str, np.ndarray] = {}
    for name, spec in layout.specs.items():
        arr = episode.get_array(name)
        out[name] = np.ascontiguousarray(arr, dtype=spec.dtype)
    return out


def build_episode(
    metadata: EpisodeMetadata, arrays: Mapping[str, np.ndarray], layout: Layout
) -> Episode:
    """An :class:`Episode` from arrays keyed by store name."""
    return Episode(
        observations=arrays["observations"],
        actions=arrays["actions"],
        proxy_rewards=arrays["proxy_rewards"],
        true_rewards=arrays["true_rewards"],
        terminated=arrays["terminated"],
        truncated=arrays["truncated"],
        timestamps=arrays["timestamps"],
        metadata=metadata,
        channels={n: arrays[f"channel:{n}"] for n in layout.channel_names},
    )


def array_of(episode: Episode, name: str, where: str) -> np.ndarray:
    """``episode.get_array(name)``, or a DatasetError naming the arrays ``where`` has."""
    try:
        return episode.get_array(name)
    except KeyError:
        raise DatasetError(
            f"Expected an array name like 'actions' or 'channel:<name>', got {name!r} "
            f"({where} has channels {sorted(episode.channels)})"
        ) from None


def info_of_episode(episode: Episode, checksum: str, location: str) -> EpisodeInfo:
    """The index row of an episode held in memory."""
    return EpisodeInfo(
        metadata=episode.metadata,
        length=episode.length,
        proxy_return=episode.proxy_return,
        true_return=episode.true_return,
        checksum=checksum,
        location=location,
    )


def info_to_dict(info: EpisodeInfo) -> dict[str, Any]:
    """An index row as JSON-serialisable data (the mcap index line, the hdf5 info)."""
    return {
        "metadata": info.metadata.to_dict(),
        "length": info.length,
        "proxy_return": info.proxy_return,
        "true_return": info.true_return,
        "checksum": info.checksum,
        "location": info.location,
    }


def info_from_dict(data: Any) -> EpisodeInfo:
    """The inverse of :func:`info_to_dict`; checks every field's type.

    Raises:
        IntegrityError: ``data`` is not an index row (wrong shape or types); the
            message shows what was found.
    """
    if not isinstance(data, Mapping):
        raise IntegrityError(f"Expected an index row (a JSON object), got {_short(data)}")
    meta = data.get("metadata")
    if not isinstance(meta, Mapping):
        raise IntegrityError(
            f"Expected an index row's metadata (a JSON object), got {_short(meta)}"
        )
    for key in ("episode_id", "task_id"):
        if not isinstance(meta.get(key), str) or not meta.get(key):
            raise IntegrityError(
                f"Expected a non-empty string {key} in an index row's metadata, got "
                f"{_short(meta.get(key))}"
            )
    length = data.get("length")
    if not isinstance(length, int) or isinstance(length, bool) or length < 0:
        raise IntegrityError(
            f"Expected an index row's length (an integer >= 0), got {_short(length)} "
            f"(episode {meta['episode_id']})"
        )
    for key in ("proxy_return", "true_return"):
        value = data.get(key)
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise IntegrityError(
                f"Expected an index row's {key} (a number), got {_short(value)} "
                f"(episode {meta['episode_id']})"
            )
    for key in ("checksum", "location"):
        value = data.get(key, "")
        if not isinstance(value, str) or (key == "checksum" and not value):
            raise IntegrityError(
                f"Expected an index row's {key} (a string), got {_short(value)} "
                f"(episode {meta['episode_id']})"
            )
    try:
        metadata = EpisodeMetadata.from_dict(meta)
    except (TypeError, ValueError) as exc:
        raise IntegrityError(
            f"Expected an index row's metadata fields, got {exc} (episode {meta['episode_id']})"
        ) from None
    return EpisodeInfo(
        metadata=metadata,
        length=length,
        proxy_return=float(data["proxy_return"]),
        true_return=float(data["true_return"]),
        checksum=str(data["checksum"]),
        location=str(data.get("location", "")),
    )


def _short(value: Any, most: int = 60) -> str:
    """``repr(value)`` cut to ``most`` characters, for error messages."""
    text = repr(value)
    return text if len(text) <= most else text[: most - 3] + "..."


class ChecksumAccumulator:
    """Hashes each array's bytes as batches arrive; combines them at the end."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self._hashers = {n: hashlib.sha256() for n in layout.specs}
        self._rows = dict.fromkeys(layout.specs, 0)

    def add(self, name: str, rows: np.ndarray) -> None:
        self._hashers[name].update(np.ascontiguousarray(rows).data)  # no copy
        self._rows[name] += len(rows)

    def result(self, metadata: EpisodeMetadata) -> str:
        entries = []
        for name, spec in self.layout.specs.items():
            shape = (self._rows[name], *spec.shape)
            entries.append(array_entry(name, spec.dtype, shape, self._hashers[name].hexdigest()))
        return combine_checksum(entries, metadata)


class EpisodeSink(abc.ABC):
    """Where a streaming episode's batches go: one new file (one sink per backend)."""

    #: Threads the sink may use to compress in parallel (set by the streaming writer).
    helpers: Executor | None = None
    #: Whether, on two cores, one background thread should hash and write alone
    #: (no hasher or compression helpers): right where the sink's own work is light
    #: (mcap), wrong where it deflates frames (the hdf5 journal).
    serial_on_few_cores: bool = False

    @abc.abstractmethod
    def start(self, metadata: EpisodeMetadata, obs_spec: ArraySpec, obs0: np.ndarray) -> None:
        """Write the start marker and the reset observation, durably enough to be found."""

    @abc.abstractmethod
    def declare_layout(self, layout: Layout) -> None:
        """Record the layout of the steps (done by the first batch; needed for 0 steps)."""

    @abc.abstractmethod
    def write_steps(self, layout: Layout, arrays: Mapping[str, np.ndarray]) -> None:
        """Append a batch: ``arrays`` has every step array plus the matching observations."""

    @abc.abstractmethod
    def finish(self, info: EpisodeInfo) -> None:
        """Write the end marker and make the episode durable."""

    def __init__(self, path: Path, what: str) -> None:
        """Create the episode's file at ``path`` (it must not exist; ``what`` names it)."""
        self.path = path
        try:
            self._file: BinaryIO = open(path, "xb")  # noqa: SIM115 (closed in finish/discard)
        except FileExistsError as exc:
            raise DatasetError(
                f"Expected no {what} {path.name} for a new episode, got one; use a new episode id"
            ) from exc

    def discard(self) -> None:
        """Remove everything written for this episode."""
        try:
            self._file.close()
        finally:
            self.path.unlink(missing_ok=True)

    def release(self) -> None:
        """Close the handle on the episode without writing to it.

        Called when closing fails, to leave the file for the next writer to salvage.
        """
        self._file.close()


class BufferedEpisodeWriter(EpisodeWriter):
    """The streaming :class:`EpisodeWriter` of both backends; the sink differs."""

    def __init__(
        self,
        sink: EpisodeSink,
        metadata: EpisodeMetadata,
        observation: Any,
        on_close: Any,
        layout_hint: Layout | None = None,
        flush_interval: float | None = None,
    ) -> None:
        self._sink = sink
        self._metadata = metadata
        self._on_close = on_close
        self._hint = layout_hint
        self._flush_interval = FLUSH_INTERVAL_S if flush_interval is None else flush_interval
        try:
            self._obs_spec, obs0 = _reset_observation(observation, layout_hint, metadata)
        except BaseException:
            sink.discard()  # nothing of a refused episode stays behind
            raise
        self._obs0 = obs0
        self._layout: Layout | None = None
        self._n = 0
        self._total = 0
        self._closed = False
        self._last_flush = time.monotonic()
        self._start_wall = time.time()
        self._worker: ThreadWorker | None = None
        self._sets: list[dict[str, np.ndarray]] = []
        self._set = 0
        sink.start(metadata, self._obs_spec, obs0)

    # The hot path -----------------------------------------------------------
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
        if self._closed:
            raise DatasetError(
                f"Expected an open episode, got episode {self._metadata.episode_id} already "
                "closed; begin a new episode"
            )
        if self._layout is None:
            self._init_buffers(action, channels)
        i = self._n
        name = "observations"
        try:
            # The safe-cast rule (SafeCast), with its common cases inlined: this runs per step.
            if (
                type(observation) is not np.ndarray
                or observation.dtype is not self._obs_dt
                or observation.shape != self._obs_shape
            ):
                self._obs_cast.check(observation)
            self._obs[i] = observation
            name = "actions"
            if type(action) not in self._act_fast:
                self._act_cast.check(action)
            self._act[i] = action
            name = "rewards, flags and timestamps"
            self._proxy[i] = proxy_reward
            self._true[i] = true_reward
            self._term[i] = terminated
            self._trunc[i] = truncated
            self._ts[i] = time.time() if timestamp is None else timestamp
            if self._chan:
                if channels is None or len(channels) != len(self._chan):
                    raise KeyError(sorted(channels or {}))
                for cname, buf, cast in self._chan:
                    name = cname
                    value = channels[cname]
                    if type(value) not in cast.fast:
                        cast.check(value)
                    buf[i] = value
        except OverflowError as exc:  # a Python int out of an integer dtype's range
            raise _lossy_error(
                name, self._total + i + 1, self._metadata.episode_id, LossyCast(str(exc))
            ) from None
        except LossyCast as exc:
            raise _lossy_error(name, self._total + i + 1, self._metadata.episode_id, exc) from None
        except (ValueError, TypeError, KeyError) as exc:
            raise DatasetError(
                f"Expected step {self._total + i} of episode {self._metadata.episode_id} to "
                f"match the layout of its first step ({self._layout}), got {exc!r}; pass the "
                "same channels and shapes on every step"
            ) from exc
        self._n = i + 1
        if self._n == self._cap or time.monotonic() - self._last_flush >= self._flush_interval:
            self._submit()

    def _init_buffers(self, action: Any, channels: Mapping[str, Any] | None) -> None:
        specs = {"observations": self._obs_spec, "actions": ArraySpec.of_value("actions", action)}
        for name, dt in FIXED_DTYPES.items():
            specs[name] = ArraySpec(dt, ())
        weak = {"observations": False, "actions": _weak(action)}
        for name in FIXED_DTYPES:
            weak[name] = True
        for cname, value in (channels or {}).items():
            specs[f"channel:{cname}"] = ArraySpec.of_value(f"channel {cname!r}", value)
            weak[f"channel:{cname}"] = _weak(value)
        if self._hint is not None:
            if set(specs) != set(self._hint.specs):
                raise DatasetError(
                    f"Expected episode {self._metadata.episode_id} to have the arrays of the "
                    f"dataset ({sorted(self._hint.specs)}), got {sorted(specs)}; "
                    "record the same channels in every episode of a dataset"
                )
            specs = {n: _check_spec(n, s, self._hint, weak[n]) for n, s in specs.items()}
        layout = Layout(specs)
        self._layout = layout
        self._obs_cast = SafeCast(layout.specs["observations"])
        self._obs_dt, self._obs_shape = self._obs_cast.dtype, self._obs_cast.shape
        self._act_cast = SafeCast(layout.specs["actions"])
        self._act_fast = self._act_cast.fast
        self._chan_casts = {n: SafeCast(layout.specs[f"channel:{n}"]) for n in layout.channel_names}
        row_bytes = sum(s.row_bytes for s in layout.specs.values())
        self._cap = int(max(16, min(1 << 17, BUFFER_BYTES // max(1, row_bytes))))
        checksum = ChecksumAccumulator(layout)
        checksum.add("observations", self._obs0[None])
        # Helper threads hash (and compress) beside the writing one, with cores to spare.
        helpers = 2 if _PARALLEL or not self._sink.serial_on_few_cores else 0
        store = BatchStore(self._sink, layout, checksum, helpers)
        self._sets = buffer_sets(layout.specs, self._cap)
        self._bufs = self._sets[0]
        self._bind_buffers()
        self._worker = ThreadWorker(store, self._sets)

    def _bind_buffers(self) -> None:
        assert self._layout is not None
        self._obs = self._bufs["observations"]
        self._act = self._bufs["actions"]
        self._proxy = self._bufs["proxy_rewards"]
        self._true = self._bufs["true_rewards"]
        self._term = self._bufs["terminated"]
        self._trunc = self._bufs["truncated"]
        self._ts = self._bufs["timestamps"]
        self._chan = [
            (n, self._bufs[f"channel:{n}"], self._chan_casts[n]) for n in self._layout.channel_names
        ]

    def flush(self) -> None:
        """Hand the buffered steps to the backend and wait until it has written them.

        The writer flushes on its own about once a second (or when its buffer is
        full) without waiting: a background thread (see
        :mod:`demokit.datasets._workers`) hashes, encodes, compresses and
        writes the batch while the next one fills.
        """
        self._submit(wait=True)

    def _submit(self, wait: bool = False) -> None:
        """Hand the buffered steps to the worker; with ``wait``, return once written."""
        self._last_flush = time.monotonic()
        n = self._n
        if self._worker is None:
            return
        if n == 0:
            if wait:
                self._wait()
            return
        following = (self._set + 1) % len(self._sets)
        try:
            if wait:
                self._worker.write_now(self._set, n)
            else:
                self._worker.submit(self._set, n)
                self._worker.wait(following)  # a bounded number of sets: memory stays flat
        except OSError as exc:
            raise self._write_error(exc) from exc
        self._total += n
        self._n = 0
        # Fill the next buffer set while this one is written (its own batch is
        # written: waited for above). Reusing touched memory avoids a page fault
        # per 4 KiB on every frame copied in (costly on some machines).
        self._set = following
        self._bufs = self._sets[self._set]
        self._bind_buffers()

    def _wait(self) -> None:
        """Wait for the batch in flight; its error (disk full...) is raised here."""
        if self._worker is None:
            return
        try:
            self._worker.wait()
        except OSError as exc:
            raise self._write_error(exc) from exc

    def _write_error(self, exc: OSError) -> DatasetError:
        return DatasetError(
            f"Expected to write the steps of episode {self._metadata.episode_id}, got "
            f"{exc}; free disk space or check the dataset's folder, then record again"
        )

    # Closing ----------------------------------------------------------------
    @property
    def num_steps(self) -> int:
        return self._total + self._n

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def layout(self) -> Layout | None:
        return self._layout

    def finish(self, status: str = "complete", **metadata: Any) -> EpisodeInfo:
        if self._closed:
            raise DatasetError(
                f"Expected an open episode, got episode {self._metadata.episode_id} already closed"
            )
        if status not in STATUSES:
            raise IntegrityError(f"Expected an episode status in {STATUSES}, got {status!r}")
        try:
            self.flush()
        except BaseException:
            self.discard()
            raise
        if self._total == 0:
            self.discard()
            raise DatasetError(
                f"Expected at least one step in episode {self._metadata.episode_id}, got 0; "
                "an empty episode is discarded"
            )
        end = time.time()
        changes: dict[str, Any] = {"status": status}
        if not self._metadata.end_time and "end_time" not in metadata:
            changes["end_time"] = end
        if not self._metadata.start_time and "start_time" not in metadata:
            changes["start_time"] = self._start_wall
        if self._metadata.achieved_fps is None and "achieved_fps" not in metadata:
            elapsed = end - self._start_wall
            changes["achieved_fps"] = self._total / elapsed if elapsed > 0 else None
        changes.update(metadata)
        try:
            final = EpisodeMetadata.from_dict({**self._metadata.to_dict(), **changes})
        except TypeError as exc:
            raise DatasetError(f"Expected known metadata fields, got {sorted(metadata)}") from exc
        if final.episode_id != self._metadata.episode_id:
            raise DatasetError("Expected finish() to keep the episode_id, got a new one")
        assert self._worker is not None
        worker, self._worker = self._worker, None
        try:
            info = worker.finish(final, self._total)
        except BaseException as exc:
            worker.discard()
            self._abandon()
            if isinstance(exc, OSError):
                raise DatasetError(
                    f"Expected to close episode {self._metadata.episode_id}, got {exc}; its "
                    "steps written so far are salvaged when the dataset is next opened for "
                    "writing; free disk space or check the dataset's folder first"
                ) from exc
            raise
        self._closed = True
        self._on_close(self, info)
        return info

    def _abandon(self) -> None:
        """Close without finishing or removing: the next writer salvages the file."""
        self._closed = True
        try:
            self._sink.release()
        except OSError:
            pass
        finally:
            self._on_close(self, None)

    def discard(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._worker is not None:
                self._worker.discard()
                self._worker = None
        finally:
            self._sink.discard()
            self._on_close(self, None)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"EpisodeWriter(id={self._metadata.episode_id!r}, steps={self.num_steps}, {state})"


def _check_spec(name: str, spec: ArraySpec, layout: Layout, weak: bool = False) -> ArraySpec:
    """The dataset's spec for ``name`` if values of ``spec`` fit it without loss, else an error.

    Values with a numpy dtype must cast to the dataset's under numpy's ``"safe"`` rule,
    as :meth:`DatasetWriter.add_episode` requires. Plain Python numbers (``weak``) have
    no dtype of their own: they are checked one by one as they are stored (see
    :class:`SafeCast`).
    """
    want = layout.specs[name]
    fits = np.can_cast(spec.dtype, want.dtype, "same_kind" if weak else "safe")
    if spec.shape != want.shape or not fits:
        raise DatasetError(
            f"Expected {name} of {want.dtype}{want.shape} as in the rest of the dataset, "
            f"got {spec.dtype}{spec.shape}; store episodes of one layout in a dataset"
        )
    return want


def _reset_observation(
    observation: Any, hint: Layout | None, metadata: EpisodeMetadata
) -> tuple[ArraySpec, np.ndarray]:
    """The spec of an episode's observations and its reset observation stored under it."""
    spec = ArraySpec.of_value("observations", observation)
    if hint is not None:
        spec = _check_spec("observations", spec, hint, _weak(observation))
    obs0 = np.empty((1, *spec.shape), spec.dtype)
    try:
        SafeCast(spec).put(obs0, 0, observation)
    except LossyCast as exc:
        raise _lossy_error("observations", 0, metadata.episode_id, exc) from None
    except (ValueError, TypeError) as exc:
        raise DatasetError(
            f"Expected a numeric reset observation for episode {metadata.episode_id}, got {exc}"
        ) from None
    return spec, obs0[0]


def _weak(value: Any) -> bool:
    """Whether ``value`` is a plain Python number or list (no numpy dtype of its own)."""
    return not isinstance(value, np.ndarray | np.generic)


class LossyCast(ValueError):
    """A value that its stored dtype cannot hold exactly (internal to the streaming writer)."""


class SafeCast:
    """Checks values for rows of one dtype and shape under numpy's ``"safe"`` casting rule.

    The rule of :meth:`DatasetWriter.add_episode`, applied to one value at a time:
    an array or numpy scalar must have a dtype that casts safely (float64 into
    float32 does not, int64 into int8 does not). A plain Python number is taken by
    its value, as numpy takes it: an int must lie in the integer dtype's range, a
    float must not overflow a float dtype to infinity, a bool fits every dtype.
    Anything else raises :class:`LossyCast` (or ``ValueError`` for a wrong shape).

    ``fast`` holds the Python types a row takes without any check (numpy itself
    raises ``OverflowError`` for an int out of range), and ``dtype`` is the
    canonical dtype object, so the streaming writer's hot path checks only
    ``type(value) in fast`` or ``value.dtype is dtype``.

    >>> import numpy as np
    >>> buf = np.zeros((2,), np.int8)
    >>> SafeCast(ArraySpec(np.dtype(np.int8), ())).put(buf, 0, 100)
    >>> SafeCast(ArraySpec(np.dtype(np.int8), ())).put(buf, 1, 300)
    Traceback (most recent call last):
    ...
    demokit.datasets._layout.LossyCast: Python integer 300 out of bounds for int8
    """

    __slots__ = ("dtype", "fast", "fmax", "hi", "kind", "lo", "shape")

    def __init__(self, spec: ArraySpec) -> None:
        self.dtype = np.dtype(spec.dtype.str)  # the builtin object arrays of this dtype share
        self.shape = spec.shape
        self.kind = spec.dtype.kind
        self.lo = self.hi = 0
        self.fmax = math.inf
        fast: set[type] = set()
        if not self.shape:
            fast.add(bool)
            if self.kind in "iu":
                info = np.iinfo(spec.dtype)
                self.lo, self.hi = int(info.min), int(info.max)
                fast.add(int)
            elif self.kind == "f":
                self.fmax = float(np.finfo(spec.dtype).max)
                if spec.dtype.itemsize >= 8:
                    fast |= {int, float}
        elif self.kind == "f":
            self.fmax = float(np.finfo(spec.dtype).max)
        self.fast = frozenset(fast)

    def put(self, buf: np.ndarray, i: int, value: Any) -> None:
        """``buf[i] = value`` when ``value`` fits without loss."""
        self.check(value)
        try:
            buf[i] = value
        except OverflowError as exc:
            raise LossyCast(str(exc)) from None

    def check(self, value: Any) -> None:
        """Raise :class:`LossyCast` (or ``ValueError``) unless ``value`` fits a row."""
        t = type(value)
        if t is np.ndarray or isinstance(value, np.generic):
            if value.dtype is self.dtype and value.shape == self.shape:
                return
        elif not self.shape and (t is int or t is float or t is bool):
            self._check_number(value)
            return
        shape = np.shape(value)
        if shape != self.shape:
            raise ValueError(f"shape {shape} for the stored shape {self.shape}")
        dtype = np.asarray(value).dtype
        if not np.can_cast(dtype, self.dtype, "safe"):
            raise LossyCast(f"{dtype} does not cast safely to {self.dtype}")

    def _check_number(self, value: float | bool) -> None:
        kind = self.kind
        if type(value) is bool:
            return
        if kind in "iu":
            if type(value) is float:
                raise LossyCast(f"the float {value!r} does not fit the integer dtype {self.dtype}")
            if not self.lo <= value <= self.hi:
                raise LossyCast(f"Python integer {value} out of bounds for {self.dtype}")
        elif kind == "f":
            if abs(value) > self.fmax and not math.isinf(value):
                raise LossyCast(f"{value!r} overflows {self.dtype} (largest {self.fmax:.4g})")
        else:  # a bool array takes only bools
            raise LossyCast(f"{value!r} is not a bool")


def _lossy_error(name: str, step: int, episode_id: str, exc: LossyCast) -> DatasetError:
    if name not in ("observations", "actions", "rewards, flags and timestamps"):
        name = f"channel {name!r}"
    what = "the reset observation" if step == 0 else f"{name} of step {step}"
    return DatasetError(
        f"Expected {what} of episode {episode_id} to fit its stored dtype without "
        f"loss, got {exc}; pass values of the episode's first dtype (cast them on purpose "
        "if that is what you want)"
    )


def check_episode_layout(layout: Layout, dataset_layout: Layout | None, episode_id: str) -> Layout:
    """The layout to store an episode with, given the dataset's (hdf5 needs one layout)."""
    if dataset_layout is None:
        return layout
    if set(layout.specs) != set(dataset_layout.specs):
        raise DatasetError(
            f"Expected episode {episode_id} to have the arrays of the dataset "
            f"({sorted(dataset_layout.specs)}), got {sorted(layout.specs)}"
        )
    for name, spec in layout.specs.items():
        want = dataset_layout.specs[name]
        if spec.shape != want.shape or not np.can_cast(spec.dtype, want.dtype, "safe"):
            raise DatasetError(
                f"Expected {name} of {want.dtype}{want.shape} in episode {episode_id} as in the "
                f"rest of the dataset, got {spec.dtype}{spec.shape}"
            )
    return dataset_layout
