"""Where a sweep's running cells are: one small status file per running cell.

A cell reports its stage through the progress bars of the work it runs
(:func:`demokit._progress.report_stages`: loading, fitting, training,
evaluating) into ``<out>/cells/<cell id>.status``, replaced atomically
at each new stage and otherwise at most every :data:`STATUS_SECONDS`, and
removed when the cell ends (``cells/*.json`` stay the finished cells). The
sweep reads these files while it waits and shows one row per running cell
under its bar (``q0.25-s1: fit 340/1000``), or, in a log, the same on its
progress lines (``...; q0.25-s1: fit 340/1000, sarsa-s0: train 40/200``).

Files rather than a queue: the same code serves cells in this process, in
worker processes and in Ray tasks (whose results the sweep gets another way,
so the status of a Ray cell shows when ``out`` is on a file system the
workers share); no channel can be left hanging by a worker that dies; and a
status file is advisory: one that cannot be written or read is skipped, and
the sweep removes those a killed worker leaves behind.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from demokit._atomic import write_atomic
from demokit._processes import start_signal_free_thread
from demokit._progress import report_stages
from demokit._safe import parse_json_object
from demokit.errors import DatasetError

#: A running cell writes its status at most this often (and at each new stage);
#: the sweep reads the status files this often.
STATUS_SECONDS = 1.0

#: Status files are refused above this size (they hold a few numbers).
MAX_STATUS_BYTES = 4096

#: Totals from this size on are shown as a percentage (``train 40%``), smaller as counts.
PERCENT_FROM = 10_000


@dataclass(frozen=True)
class Stage:
    """What a running cell is doing: ``stage`` with ``done`` of ``total`` units.

    >>> str(Stage("fit", 340, 1000)), str(Stage("train", 40_000, 100_000)), str(Stage("start"))
    ('fit 340/1000', 'train 40%', 'start')
    """

    stage: str
    done: float = 0
    total: float | None = None

    def __str__(self) -> str:
        if self.total is not None and self.total > 0:
            if self.total >= PERCENT_FROM:
                return f"{self.stage} {100 * self.done / self.total:.0f}%"
            return f"{self.stage} {self.done:.0f}/{self.total:.0f}"
        return f"{self.stage} {self.done:.0f}" if self.done else self.stage


def status_path(out: str | os.PathLike[str], cell_id: str) -> Path:
    """The status file of cell ``cell_id`` of the sweep in ``out``."""
    return Path(out) / "cells" / f"{cell_id}.status"


class StatusWriter:
    """The sink a running cell reports its stages to: writes its status file, throttled.

    Writing never fails the cell: a file that cannot be written is skipped.
    """

    def __init__(self, path: Path, every: float | None = None) -> None:
        self.path = path
        self.every = STATUS_SECONDS if every is None else every
        self._stage: str | None = None
        self._written = -math.inf

    def __call__(self, stage: str, done: float, total: float | None) -> None:
        now = time.monotonic()
        if stage == self._stage and now - self._written < self.every:
            return
        self._stage, self._written = stage, now
        data = {"stage": stage, "done": done, "total": total, "pid": os.getpid()}
        with contextlib.suppress(OSError):
            write_atomic(self.path, json.dumps(data) + "\n")

    def remove(self) -> None:
        """Remove the status file (the cell ended)."""
        with contextlib.suppress(OSError):
            self.path.unlink(missing_ok=True)


@contextlib.contextmanager
def reporting(out: str | os.PathLike[str], cell_id: str) -> Iterator[None]:
    """Within it, the work's stages go to the cell's status file; removed at the end."""
    writer = StatusWriter(status_path(out, cell_id))
    writer("start", 0, None)
    try:
        with report_stages(writer):
            yield
    finally:
        writer.remove()


def read_status(path: Path) -> Stage | None:
    """The stage in a status file, or ``None`` (no file, or not a status file)."""
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_STATUS_BYTES + 1)
        if len(data) > MAX_STATUS_BYTES:
            return None
        obj = parse_json_object(data, str(path))
    except (OSError, DatasetError):
        return None
    stage, done, total = obj.get("stage"), obj.get("done"), obj.get("total")
    if not isinstance(stage, str) or not stage.isascii() or not stage.isalpha():
        return None
    if not isinstance(done, int | float) or not _count(done):
        return None
    if total is not None and not (isinstance(total, int | float) and _count(total)):
        return None
    return Stage(stage[:16], float(done), None if total is None else float(total))


def _count(value: object) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value >= 0
    )


def describe(stages: Iterable[tuple[str, Stage]]) -> list[str]:
    """The running cells, one line each: ``["q0.25-s1: fit 340/1000", "q0.1-s0: eval 3/20"]``."""
    return [f"{cell_id}: {stage}" for cell_id, stage in stages]


class StatusWatcher:
    """Reads the status files of a sweep's cells while they run; a context manager.

    Every :data:`STATUS_SECONDS` (and at :meth:`finished`) it calls
    ``on_change(lines)`` when the running cells' lines (:func:`describe`)
    changed. Status files of these cells left by an earlier, killed run are
    removed at the start, and those a killed worker left at the end.

    Args:
        out: The sweep's folder.
        cell_ids: The cells to be computed, in the order to show them.
        on_change: Called with the new lines (from a helper thread, or at :meth:`finished`).
        every: Seconds between reads (``None``: :data:`STATUS_SECONDS`).
    """

    def __init__(
        self,
        out: str | os.PathLike[str],
        cell_ids: Iterable[str],
        on_change: Callable[[list[str]], None],
        every: float | None = None,
    ) -> None:
        self._paths = {c: status_path(out, c) for c in cell_ids}
        self._on_change = on_change
        self._every = STATUS_SECONDS if every is None else every
        self._done: set[str] = set()
        self._shown: list[str] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StatusWatcher:
        self._clear()
        self._thread = start_signal_free_thread(self._run, (), "sweep-status")
        return self

    def __exit__(self, *exc: object) -> None:
        self._stopping.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._shown:  # cells stopped by a failure: their rows go
                self._shown = []
                self._on_change([])
        self._clear()

    def finished(self, cell_id: str) -> None:
        """Take ``cell_id`` off the line at once (its status file may linger a moment)."""
        with self._lock:
            self._done.add(cell_id)
        self.poll()

    def running(self) -> list[tuple[str, Stage]]:
        """The cells with a status file, and their stages."""
        with self._lock:
            todo = [(c, p) for c, p in self._paths.items() if c not in self._done]
        out = []
        for cell_id, path in todo:
            stage = read_status(path)
            if stage is not None:
                out.append((cell_id, stage))
        return out

    def poll(self) -> None:
        """Read the status files; call ``on_change`` when the lines changed."""
        lines = describe(self.running())
        with self._lock:
            if lines == self._shown:
                return
            self._shown = lines
            self._on_change(lines)

    def _run(self) -> None:
        while not self._stopping.wait(self._every):
            self.poll()

    def _clear(self) -> None:
        for path in self._paths.values():
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)


__all__ = [
    "STATUS_SECONDS",
    "Stage",
    "StatusWatcher",
    "StatusWriter",
    "describe",
    "read_status",
    "reporting",
    "status_path",
]
