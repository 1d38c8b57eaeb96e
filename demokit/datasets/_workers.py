"""Where a streaming episode's batches are hashed, compressed and written.

A streaming episode (:class:`demokit.datasets._layout.BufferedEpisodeWriter`)
fills one set of buffers while the batch before it is written. The writing,
:class:`BatchStore` (sum the rewards, hash every array, hand the batch to the
backend's sink), runs in one of two workers:

- :class:`ThreadWorker`, a background thread of the recording process. Its
  heavy calls (hashing, compression, file writes) release the GIL, but each
  of them has to take the GIL back from the recording loop, and the loop
  loses a little at every hand-over: cheap for small steps, the largest cost
  of recording when every step carries a frame.
- :class:`ProcessWorker`, a child process forked when the episode's first
  step arrives. The buffers are shared memory, so a batch is handed over as
  two integers on a pipe, and the child's work takes nothing from the
  recording loop's interpreter. Used for large observations (frames) where
  ``os.fork`` is safe to use (Linux).

Crash safety is the same for both: the episode file holds every batch written
so far, so a killed recorder leaves a file that the next writer salvages. A
child whose parent dies sees its pipe close, finishes nothing and exits; it
holds the dataset's writer lock (inherited) until then, so no other writer
touches the dataset while it may still be writing.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import signal
import sys
from collections import deque
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from demokit.datasets.api import EpisodeInfo
from demokit.datasets.schema import EpisodeMetadata
from demokit.errors import DatasetError

#: Observations of at least this many bytes a row are written by a child process.
PROCESS_ROW_BYTES = 16 * 1024
#: Whether child processes may be used at all (``fork`` of a process that holds
#: windows or system frameworks is only dependable on Linux).
PROCESS_WORKERS = sys.platform.startswith("linux") and hasattr(os, "fork")

#: Buffer sets of a streaming episode: one filling while the other is written.
#: More would let the child fall behind for a moment without stopping the
#: recording loop; on two cores that made no difference that could be measured,
#: and smaller batches cost the hdf5 journal throughput.
BUFFER_SETS = 2

Buffers = dict[str, np.ndarray]


def use_process(obs_row_bytes: int) -> bool:
    """Whether an episode with observations of this size is written by a child process."""
    return PROCESS_WORKERS and obs_row_bytes >= PROCESS_ROW_BYTES


def buffer_sets(
    specs: Mapping[str, Any], rows: int, shared: bool, count: int = 2
) -> tuple[Any, list[Buffers]]:
    """``count`` sets of ``rows``-row buffers for the arrays in ``specs`` (name to ArraySpec).

    With ``shared`` they live in one anonymous shared mapping (returned first,
    to keep it alive), which a forked child sees as the parent writes it.
    """
    if not shared:
        return None, [
            {n: np.empty((rows, *s.shape), s.dtype) for n, s in specs.items()} for _ in range(count)
        ]
    sizes = {n: -(-rows * s.row_bytes // 64) * 64 for n, s in specs.items()}
    flags = mmap.MAP_SHARED | getattr(mmap, "MAP_ANONYMOUS", 0) | getattr(mmap, "MAP_POPULATE", 0)
    memory = mmap.mmap(-1, max(1, count * sum(sizes.values())), flags=flags)
    sets: list[Buffers] = []
    offset = 0
    for _ in range(count):
        bufs: Buffers = {}
        for n, s in specs.items():
            bufs[n] = np.ndarray((rows, *s.shape), s.dtype, buffer=memory, offset=offset)
            offset += sizes[n]
        sets.append(bufs)
    return memory, sets


class BatchStore:
    """Writes batches into a sink while summing rewards and hashing every array.

    Args:
        sink: The backend's :class:`~demokit.datasets._layout.EpisodeSink`.
        layout: The episode's layout.
        checksum: A :class:`~demokit.datasets._layout.ChecksumAccumulator` that
            already holds the reset observation.
        helpers: Threads to hash and compress on beside the writing one, or 0.
    """

    def __init__(self, sink: Any, layout: Any, checksum: Any, helpers: int) -> None:
        self.sink = sink
        self.layout = layout
        self.checksum = checksum
        self._helper_threads = helpers
        self._helpers: ThreadPoolExecutor | None = None
        self._rewards: list[tuple[np.ndarray, np.ndarray]] = []

    def _pool(self) -> ThreadPoolExecutor | None:
        if self._helpers is None and self._helper_threads:
            self._helpers = ThreadPoolExecutor(
                self._helper_threads, thread_name_prefix="demokit-episode"
            )
            self.sink.helpers = self._helpers
        return self._helpers

    def write(self, batch: Buffers) -> None:
        """Hash (on a helper thread where there are some) and write one batch."""
        self._rewards.append((batch["proxy_rewards"].copy(), batch["true_rewards"].copy()))
        pool = self._pool()
        if pool is None:
            self._hash(batch)
            self.sink.write_steps(self.layout, batch)
            return
        hashed = pool.submit(self._hash, batch)
        try:
            self.sink.write_steps(self.layout, batch)
        finally:
            hashed.result()

    def _hash(self, batch: Buffers) -> None:
        for name, rows in batch.items():
            self.checksum.add(name, rows)

    def finish(self, metadata: EpisodeMetadata, length: int) -> EpisodeInfo:
        """Close the episode in the sink (end marker, durable) and return its index row."""
        self.close()
        proxy = np.concatenate([p for p, _ in self._rewards])
        true = np.concatenate([t for _, t in self._rewards])
        info = EpisodeInfo(
            metadata=metadata,
            length=length,
            proxy_return=float(np.sum(proxy, dtype=np.float64)),
            true_return=float(np.sum(true, dtype=np.float64)),
            checksum=self.checksum.result(metadata),
        )
        self.sink.finish(info)
        return info

    def close(self) -> None:
        if self._helpers is not None:
            self._helpers.shutdown(wait=True)
            self._helpers = None


class ThreadWorker:
    """Writes each batch on one background thread of this process."""

    def __init__(self, store: BatchStore, sets: list[Buffers]) -> None:
        self._store = store
        self._sets = sets
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="demokit-episode")
        self._pending: dict[int, Future[None]] = {}

    def submit(self, which: int, rows: int) -> None:
        """Start writing the first ``rows`` rows of buffer set ``which``."""
        batch = {name: buf[:rows] for name, buf in self._sets[which].items()}
        self._pending[which] = self._thread.submit(self._store.write, batch)

    def wait(self, which: int | None = None) -> None:
        """Wait until set ``which`` (every set: None) is written; an error is raised here."""
        for k in [which] if which is not None else list(self._pending):
            pending = self._pending.pop(k, None)
            if pending is not None:
                pending.result()

    def write_now(self, which: int, rows: int) -> None:
        """Write a batch and return when all is written (here: on the calling thread)."""
        self.wait()
        self._store.write({name: buf[:rows] for name, buf in self._sets[which].items()})

    def finish(self, metadata: EpisodeMetadata, length: int) -> EpisodeInfo:
        self.wait()
        self._thread.shutdown(wait=True)
        return self._store.finish(metadata, length)

    def discard(self) -> None:
        try:
            with contextlib.suppress(Exception):
                self.wait()
        finally:
            self._thread.shutdown(wait=True)
            self._store.close()


class ProcessWorker:
    """Writes each batch in a forked child process, from buffers in shared memory.

    The parent keeps its copy of the sink only to remove the episode on
    discard; everything else the sink does happens in the child. Batches are
    answered in order, so with more than two buffer sets several may be in
    flight.
    """

    def __init__(self, store: BatchStore, sets: list[Buffers]) -> None:
        parent, child = Pipe()
        # Ctrl-C reaches the whole process group (and so may SIGTERM, from a job
        # scheduler), and it is the recorder's to handle: the child ignores both, and
        # they are blocked until then so none slips in between.
        stops = {signal.SIGINT, signal.SIGTERM}
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, stops)
        try:
            pid = os.fork()
        except BaseException:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            parent.close()
            child.close()
            raise
        if pid == 0:  # the child: serve until the episode ends or the parent goes
            code = 1
            try:
                for stop in stops:
                    signal.signal(stop, signal.SIG_IGN)
                signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
                parent.close()
                code = _serve(child, store, sets)
            finally:
                os._exit(code)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
        child.close()
        self._conn: Connection | None = parent
        self._pid = pid
        self._inflight: deque[int] = deque()  # sets sent, oldest first
        store.sink.release()  # the child owns the episode file from here on

    def _call(self, *message: Any) -> Any:
        self._send(message)
        return self._reply()

    def _send(self, message: tuple[Any, ...]) -> None:
        assert self._conn is not None
        try:
            self._conn.send(message)
        except OSError as exc:
            raise self._died(exc) from exc

    def _reply(self) -> Any:
        """The child's answer to the oldest message not answered yet."""
        assert self._conn is not None
        try:
            kind, value = self._conn.recv()
        except (OSError, EOFError) as exc:
            self._inflight.clear()
            raise self._died(exc) from exc
        if kind == "oserror":
            raise OSError(*value)
        if kind == "error":
            raise DatasetError(
                f"Expected the episode writer process to write the episode, got {value}; "
                "the episode is kept up to the last batch written"
            )
        return value

    def _died(self, exc: BaseException) -> DatasetError:
        pid = self._pid
        self._reap()
        return DatasetError(
            f"Expected the episode writer process (pid {pid}) to be running, got "
            f"{type(exc).__name__}: it has died (killed?); the episode is kept up to its last "
            "written batch and is salvaged when the dataset is next opened for writing"
        )

    def submit(self, which: int, rows: int) -> None:
        """Start writing the first ``rows`` rows of buffer set ``which``."""
        self._send(("batch", which, rows))
        self._inflight.append(which)

    def wait(self, which: int | None = None) -> None:
        """Wait until set ``which`` (every set: None) is written; an error is raised here."""
        while self._inflight and (which is None or which in self._inflight):
            self._inflight.popleft()
            self._reply()

    def write_now(self, which: int, rows: int) -> None:
        """Write a batch and return when all is written."""
        self.submit(which, rows)
        self.wait()

    def finish(self, metadata: EpisodeMetadata, length: int) -> EpisodeInfo:
        self.wait()
        info = self._call("finish", metadata, length)
        self._reap()
        assert isinstance(info, EpisodeInfo)
        return info

    def discard(self) -> None:
        with contextlib.suppress(Exception):
            self.wait()
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.send(("discard",))
        self._reap()

    def _reap(self) -> None:
        """Close the pipe and collect the child (it exits once the pipe is closed)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        if self._pid:
            with contextlib.suppress(ChildProcessError):
                os.waitpid(self._pid, 0)
            self._pid = 0


def _serve(conn: Connection, store: BatchStore, sets: list[Buffers]) -> int:
    """The child's loop: write batches until told to finish or discard, or the pipe closes."""
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return 1  # the recorder is gone: the file keeps what was written; salvage it later
        op = message[0]
        try:
            if op == "batch":
                _, which, rows = message
                store.write({name: buf[:rows] for name, buf in sets[which].items()})
                conn.send(("ok", None))
            elif op == "finish":
                conn.send(("ok", store.finish(message[1], message[2])))
                return 0
            else:  # discard
                store.close()
                return 0
        except OSError as exc:
            conn.send(("oserror", (exc.errno, exc.strerror or str(exc), exc.filename)))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
