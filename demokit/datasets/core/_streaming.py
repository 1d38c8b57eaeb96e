"""The streaming episode writer both backends share, and the sink each backend provides.

The writer buffers steps in preallocated numpy arrays and hands whole batches
to a backend *sink* about once a second (or when the buffer is full); a
background thread (see :mod:`demokit.datasets.core._workers`) hashes and writes a
batch while the next one fills. Checksums and returns are accumulated batch by
batch, so memory stays flat however long the episode is. Streamed values are
checked under numpy's ``"safe"`` casting rule (:class:`SafeCast`).
"""

from __future__ import annotations

import abc
import functools
import math
import time
from collections.abc import Mapping
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import numpy as np

from demokit._processes import available_cpus
from demokit.datasets.core._checksum import ChecksumAccumulator
from demokit.datasets.core._specs import FIXED_DTYPES, ArraySpec, Layout, fit_spec
from demokit.datasets.core._sync import Syncer
from demokit.datasets.core._workers import BatchStore, BufferPool, ThreadWorker, buffer_sets
from demokit.datasets.core.api import EpisodeInfo, EpisodeWriter
from demokit.datasets.core.schema import STATUSES, Episode, EpisodeMetadata
from demokit.errors import DatasetError, IntegrityError

#: Seconds between flushes of a streaming episode.
FLUSH_INTERVAL_S = 1.0
#: Bytes a streaming episode buffers at most before it flushes.
BUFFER_BYTES = 8 * 1024 * 1024


#: Whether a streaming episode hashes and compresses on helper threads beside its
#: writer thread (with three cores or more: one stays with the recording loop).
_PARALLEL = available_cpus() >= 3


class EpisodeSink(abc.ABC):
    """Where a streaming episode's batches go: one new file (one sink per backend)."""

    #: The file the episode is written to.
    path: Path

    #: Threads the sink may use to compress in parallel (set by the streaming writer).
    helpers: Executor | None = None
    #: Where the finished file is fsynced (set by the dataset writer); ``None``: at once.
    syncer: Syncer | None = None
    #: Whether :meth:`write_steps` hands its batch to the operating system (flushes) at
    #: once; ``False`` while an episode finishes, since :meth:`finish` flushes right after.
    flush_steps: bool = True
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
        """Write the end marker and close the file (fsynced now or by :attr:`syncer`)."""

    @abc.abstractmethod
    def discard(self) -> None:
        """Remove everything written for this episode."""

    def write_episode(self, episode: Episode, layout: Layout, info: EpisodeInfo) -> None:
        """Write a whole episode (import, convert) in batches of about :data:`BUFFER_BYTES`.

        On an error the file is removed (nothing of the episode stays).
        """
        try:
            arrays = {
                n: np.ascontiguousarray(episode.get_array(n), s.dtype)
                for n, s in layout.specs.items()
            }
            obs = arrays.pop("observations")
            self.start(episode.metadata, layout.specs["observations"], obs[0])
            t = episode.length
            rows = max(1, BUFFER_BYTES // max(1, sum(s.row_bytes for s in layout.specs.values())))
            if t == 0:
                self.declare_layout(layout)
            for a in range(0, t, rows):
                b = min(t, a + rows)
                part = {n: v[a:b] for n, v in arrays.items()}
                part["observations"] = obs[a + 1 : b + 1]
                self.write_steps(layout, part)
            self.finish(info)
        except BaseException:
            self.discard()
            raise

    @abc.abstractmethod
    def release(self) -> None:
        """Let go of the episode's file without finishing it.

        Called when closing fails, to leave the file for the next writer to salvage.
        """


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
        buffers: BufferPool | None = None,
        plans: PlanCache | None = None,
    ) -> None:
        self._sink = sink
        self._pool = buffers
        self._plans = plans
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
            if type(action) not in self._act_fast and (
                type(action) is not np.ndarray
                or action.dtype is not self._act_dt
                or action.shape != self._act_shape
            ):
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
        values = [
            ("observations", self._obs_spec, False),
            ("actions", ArraySpec.of_value("actions", action), _weak(action)),
        ]
        for cname, value in (channels or {}).items():
            spec = ArraySpec.of_value(f"channel {cname!r}", value)
            values.append((f"channel:{cname}", spec, _weak(value)))
        key = tuple(values)
        plan = None if self._plans is None else self._plans.get(key, self._hint)
        if plan is None:
            plan = StepPlan(key, self._hint, self._metadata.episode_id)
            if self._plans is not None:
                self._plans.put(plan)
        layout = plan.layout
        self._layout = layout
        self._obs_cast = plan.obs_cast
        self._obs_dt, self._obs_shape = plan.obs_cast.dtype, plan.obs_cast.shape
        self._act_cast = plan.act_cast
        self._act_fast = plan.act_cast.fast
        self._act_dt, self._act_shape = plan.act_cast.dtype, plan.act_cast.shape
        self._chan_casts = plan.chan_casts
        self._cap = plan.rows
        checksum = ChecksumAccumulator(layout)
        checksum.add("observations", self._obs0[None])
        # Helper threads hash (and compress) beside the writing one, with cores to spare.
        helpers = 2 if _PARALLEL or not self._sink.serial_on_few_cores else 0
        store = BatchStore(self._sink, layout, checksum, helpers)
        self._sets = (
            buffer_sets(layout.specs, self._cap)
            if self._pool is None
            else self._pool.take(layout, self._cap)
        )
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
        self._chan = [(n, self._bufs[f"channel:{n}"], cast) for n, cast in self._chan_casts]

    def flush(self) -> None:
        """Hand the buffered steps to the backend and wait until it has written them.

        The writer flushes on its own about once a second (or when its buffer is
        full) without waiting: a background thread (see
        :mod:`demokit.datasets.core._workers`) hashes, encodes, compresses and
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
        self._sink.flush_steps = False  # finish() flushes the last batch with its end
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
            final = self._metadata.updated(changes)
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
        self._give_buffers()
        self._on_close(self, info)
        return info

    def _give_buffers(self) -> None:
        """Hand the buffer sets back to the pool (nothing of the episode is being written)."""
        if self._pool is not None and self._layout is not None and self._sets:
            self._pool.give(self._layout, self._cap, self._sets)
            self._sets = []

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
                self._give_buffers()
        finally:
            self._sink.discard()
            self._on_close(self, None)

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"EpisodeWriter(id={self._metadata.episode_id!r}, steps={self.num_steps}, {state})"


class StepPlan:
    """What an episode's first step makes of its values: the layout, the casts, the buffer rows.

    All of it follows from :attr:`key` and the dataset's layout hint. The key has
    a triple (array name, :class:`ArraySpec`, whether the value is a plain Python
    one, see :func:`_weak`) for the reset observation (under the hint already),
    the first action and each first channel value, in the order they came.
    A writer's next episode whose first step has an equal key under the same hint
    object takes the plan as it is (see :class:`PlanCache`): the same
    :class:`Layout` object (its JSON and codecs are computed once) and the same
    :class:`SafeCast` objects, which hold no state of an episode.

    Raises:
        DatasetError: The arrays do not fit the hint (other channels, a dtype that
            does not cast safely to the dataset's, another shape).
    """

    __slots__ = ("act_cast", "chan_casts", "hint", "key", "layout", "obs_cast", "rows")

    def __init__(
        self, key: tuple[tuple[str, ArraySpec, bool], ...], hint: Layout | None, episode_id: str
    ) -> None:
        specs = {name: spec for name, spec, _ in key}
        weak = {name: weak for name, _, weak in key}
        for name, dt in FIXED_DTYPES.items():
            specs[name] = ArraySpec(dt, ())
            weak[name] = True
        if hint is not None:
            if set(specs) != set(hint.specs):
                raise DatasetError(
                    f"Expected episode {episode_id} to have the arrays of the "
                    f"dataset ({sorted(hint.specs)}), got {sorted(specs)}; "
                    "record the same channels in every episode of a dataset"
                )
            specs = {n: fit_spec(n, s, hint, weak[n]) for n, s in specs.items()}
        #: The layout: the dataset's own object where it fits (its JSON is computed once).
        self.layout = hint if hint is not None and specs == hint.specs else Layout(specs)
        self.key = key
        self.hint = hint
        self.obs_cast = safe_cast(self.layout.specs["observations"])
        self.act_cast = safe_cast(self.layout.specs["actions"])
        #: Channel name and its cast, in the layout's order.
        self.chan_casts = [
            (n, safe_cast(self.layout.specs[f"channel:{n}"])) for n in self.layout.channel_names
        ]
        row_bytes = sum(s.row_bytes for s in self.layout.specs.values())
        #: Rows of each buffer: about :data:`BUFFER_BYTES`, 16 at least.
        self.rows = int(max(16, min(1 << 17, BUFFER_BYTES // max(1, row_bytes))))


class PlanCache:
    """The :class:`StepPlan` of a dataset writer's last episode, for its next ones.

    Short episodes are common (a random Hopper episode is about 22 steps), and
    deriving a layout and its casts afresh cost a tenth of writing one. A plan is
    kept only once it was derived without error, so a key that hits is one that
    passed every check under the same hint.
    """

    def __init__(self) -> None:
        self._plan: StepPlan | None = None

    def get(
        self, key: tuple[tuple[str, ArraySpec, bool], ...], hint: Layout | None
    ) -> StepPlan | None:
        """The kept plan if it was made from an equal ``key`` under this ``hint`` object."""
        plan = self._plan
        if plan is not None and plan.hint is hint and plan.key == key:
            return plan
        return None

    def put(self, plan: StepPlan) -> None:
        """Keep ``plan`` (replacing the one kept)."""
        self._plan = plan


def _reset_observation(
    observation: Any, hint: Layout | None, metadata: EpisodeMetadata
) -> tuple[ArraySpec, np.ndarray]:
    """The spec of an episode's observations and its reset observation stored under it."""
    spec = ArraySpec.of_value("observations", observation)
    if hint is not None:
        spec = fit_spec("observations", spec, hint, _weak(observation))
    obs0 = np.empty((1, *spec.shape), spec.dtype)
    try:
        safe_cast(spec).put(obs0, 0, observation)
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
    demokit.datasets.core._streaming.LossyCast: Python integer 300 out of bounds for int8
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


@functools.lru_cache(maxsize=256)
def safe_cast(spec: ArraySpec) -> SafeCast:
    """The :class:`SafeCast` of ``spec``, made once: a cast holds no state of an episode."""
    return SafeCast(spec)


def _lossy_error(name: str, step: int, episode_id: str, exc: LossyCast) -> DatasetError:
    if name not in ("observations", "actions", "rewards, flags and timestamps"):
        name = f"channel {name!r}"
    what = "the reset observation" if step == 0 else f"{name} of step {step}"
    return DatasetError(
        f"Expected {what} of episode {episode_id} to fit its stored dtype without "
        f"loss, got {exc}; pass values of the episode's first dtype (cast them on purpose "
        "if that is what you want)"
    )
