"""Where a streaming episode's batches are hashed, compressed and written.

A streaming episode (:class:`demokit.datasets.core._streaming.BufferedEpisodeWriter`)
fills one set of buffers while the batch before it is written.
:class:`BatchStore` sums the rewards, hashes every array and hands the batch
to the backend's sink; :class:`ThreadWorker` runs it on one background thread
of the recording process. The heavy calls (hashing, compression, file writes)
release the GIL, but each of them has to take it back from the recording
loop, and the loop loses a little at every hand-over: cheap for small steps,
the largest cost of recording when every step carries a frame.

The writer is never a forked child: forking a process that runs threads (a
progress bar's refresh thread, a helper pool) can leave the child waiting
forever on a lock one of them held. A killed recorder leaves an episode file
that holds every batch written so far, and the next writer salvages it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

from demokit.datasets.core._specs import Layout
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import EpisodeMetadata

#: Buffer sets of a streaming episode: one filling while the other is written.
#: More would let the writer fall behind for a moment without stopping the
#: recording loop; on two cores that made no difference that could be measured,
#: and smaller batches cost the hdf5 journal throughput.
BUFFER_SETS = 2

#: Batches smaller than this are hashed and written on one thread: starting helper
#: threads would cost more than they save (a short episode is a batch of a few kB).
HELPER_BYTES = 1 << 20

Buffers = dict[str, np.ndarray]


def buffer_sets(specs: Mapping[str, Any], rows: int, count: int = BUFFER_SETS) -> list[Buffers]:
    """``count`` sets of ``rows``-row buffers for the arrays in ``specs`` (name to ArraySpec)."""
    return [
        {n: np.empty((rows, *s.shape), s.dtype) for n, s in specs.items()} for _ in range(count)
    ]


class BufferPool:
    """The buffer sets of a dataset writer's last episode, for its next one of the same arrays.

    Short episodes are common (a random Hopper episode is about 22 steps), and
    allocating two sets of 8 MB buffers cost more than writing such an episode.
    A writer has one open episode at a time, and an episode gives its sets back
    only once nothing of it is being written. Sets are kept with the layout they
    were made for: the next episode of a writer usually has the very same layout
    object (see :class:`~demokit.datasets.core._streaming.PlanCache`), else an equal one.
    """

    def __init__(self) -> None:
        self._layout: Layout | None = None
        self._rows = 0
        self._sets: list[Buffers] | None = None

    def take(self, layout: Layout, rows: int) -> list[Buffers]:
        """Sets of ``rows``-row buffers for ``layout``: the kept ones if they fit, else new."""
        sets, self._sets = self._sets, None
        if (
            sets is not None
            and rows == self._rows
            and (layout is self._layout or layout == self._layout)
        ):
            return sets
        return buffer_sets(layout.specs, rows)

    def give(self, layout: Layout, rows: int, sets: list[Buffers]) -> None:
        """Keep ``sets`` (nothing uses them any more) for the next episode."""
        self._layout, self._rows, self._sets = layout, rows, sets


class BatchStore:
    """Writes batches into a sink while summing rewards and hashing every array.

    Args:
        sink: The backend's :class:`~demokit.datasets.core._streaming.EpisodeSink`.
        layout: The episode's layout.
        checksum: A :class:`~demokit.datasets.core._checksum.ChecksumAccumulator` that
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
        small = sum(a.nbytes for a in batch.values()) < HELPER_BYTES
        pool = None if small else self._pool()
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
        self.checksum.add_batch(batch)

    def finish(self, metadata: EpisodeMetadata, length: int) -> EpisodeInfo:
        """Close the episode in the sink (end marker, file closed) and return its index row."""
        self.close()
        if len(self._rewards) == 1:  # a short episode: one batch
            proxy, true = self._rewards[0]
        else:
            proxy = np.concatenate([p for p, _ in self._rewards])
            true = np.concatenate([t for _, t in self._rewards])
        info = EpisodeInfo(
            metadata=metadata,
            length=length,
            proxy_return=float(np.add.reduce(proxy, None, np.float64)),  # = Episode.proxy_return
            true_return=float(np.add.reduce(true, None, np.float64)),
            checksum=self.checksum.result(metadata),
        )
        self.sink.finish(info)
        return info

    def close(self) -> None:
        if self._helpers is not None:
            self._helpers.shutdown(wait=True)
            self._helpers = None


class ThreadWorker:
    """Writes each batch on one background thread of this process.

    The thread starts with the first batch written in the background: a short
    episode, written at once when it finishes (:meth:`write_now`), never starts one.
    """

    def __init__(self, store: BatchStore, sets: list[Buffers]) -> None:
        self._store = store
        self._sets = sets
        self._thread: ThreadPoolExecutor | None = None
        self._pending: dict[int, Future[None]] = {}

    def submit(self, which: int, rows: int) -> None:
        """Start writing the first ``rows`` rows of buffer set ``which``."""
        if self._thread is None:
            self._thread = ThreadPoolExecutor(1, thread_name_prefix="demokit-episode")
        batch = {name: buf[:rows] for name, buf in self._sets[which].items()}
        self._pending[which] = self._thread.submit(self._store.write, batch)

    def wait(self, which: int | None = None) -> None:
        """Wait until set ``which`` (every set: None) is written; an error is raised here."""
        if not self._pending:
            return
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
        self._stop()
        return self._store.finish(metadata, length)

    def discard(self) -> None:
        try:
            with contextlib.suppress(Exception):
                self.wait()
        finally:
            self._stop()
            self._store.close()

    def _stop(self) -> None:
        """End the background thread (if it started), once what it was given is written."""
        if self._thread is not None:
            self._thread.shutdown(wait=True)
            self._thread = None
