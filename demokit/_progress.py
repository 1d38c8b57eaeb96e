"""The one rich progress bar of demokit's long-running work (record, import, convert, fit...)."""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from datetime import timedelta
from typing import Any, TypeVar

from rich.console import Console, RenderableType
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.text import Text

from demokit._processes import start_signal_free_thread
from demokit.errors import ConfigError

_T = TypeVar("_T")

#: When stderr is not a terminal (nohup, a Slurm log, a pipe), a bar's progress line is
#: written every this many seconds, the first once work has run this long; the
#: environment variable ``DEMOKIT_HEARTBEAT_SECONDS`` sets another interval.
HEARTBEAT_SECONDS = 10.0

#: The environment variable that overrides :data:`HEARTBEAT_SECONDS`.
HEARTBEAT_VARIABLE = "DEMOKIT_HEARTBEAT_SECONDS"

#: Called as ``sink(stage, done, total)`` by every :class:`Bar` given a ``stage`` while
#: :func:`report_stages` is in effect (a sweep cell telling its parent where it is).
StageSink = Callable[[str, float, "float | None"], None]

_stage_sink: StageSink | None = None


def heartbeat_seconds() -> float:
    """The interval of progress lines in logs: ``DEMOKIT_HEARTBEAT_SECONDS``, else the default.

    Raises:
        ConfigError: When the variable is set to anything but a positive number.
    """
    raw = os.environ.get(HEARTBEAT_VARIABLE, "").strip()
    if not raw:
        return HEARTBEAT_SECONDS
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(
            f"Expected {HEARTBEAT_VARIABLE} to be a positive number of seconds, got {raw!r}; "
            f"set it to e.g. 30, or unset it for the default of {HEARTBEAT_SECONDS:g}"
        )
    return value


@contextlib.contextmanager
def report_stages(sink: StageSink) -> Iterator[None]:
    """While in effect, every :class:`Bar` with a ``stage`` reports to ``sink``, shown or not.

    A bar reports when it starts and at each of its updates, whether or not it is
    displayed; what the work computes does not change.
    """
    global _stage_sink
    previous, _stage_sink = _stage_sink, sink
    try:
        yield
    finally:
        _stage_sink = previous


def stages_reported() -> bool:
    """Whether :func:`report_stages` is in effect.

    Work that skips its progress reporting when no bar is shown (to save the
    calls) reports while this is true, so a sweep cell's stage stays known.
    """
    return _stage_sink is not None


def make_progress(transient: bool = False, lines: bool = True) -> Progress:
    """A progress bar on stderr: description, bar, n/total, elapsed, remaining, status text.

    Tasks must be added with a ``status`` field (``add_task(..., status="")``).

    Args:
        transient: Remove the bar when done.
        lines: When stderr is not a terminal (a log file, a batch job), write a plain
            progress line every :data:`HEARTBEAT_SECONDS`: the first once the work has
            run that long, and the last state at the end if any line was written (work
            shorter than that leaves no line); ``False``: nothing is shown there.
    """
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
    )
    console = Console(file=sys.stderr)
    if lines and not console.is_terminal:
        # it writes its own lines; rich's display stays off (no stray blank line at the end)
        return LineProgress(*columns, console=console, every=heartbeat_seconds(), disable=True)
    # A transient bar shows nothing in a log; disabled, it does not leave a blank line
    # there either (ahead of an error message, say).
    disable = transient and not console.is_terminal
    return RowsProgress(*columns, console=console, transient=transient, disable=disable)


class RowsProgress(Progress):
    """A rich progress display with lines of detail under a task (a sweep's running cells)."""

    def __init__(self, *columns: Any, **kwargs: Any) -> None:
        self._rows: dict[TaskID, tuple[str, ...]] = {}  # read as rich's display is made
        super().__init__(*columns, **kwargs)

    def set_rows(self, task_id: TaskID, rows: Sequence[str]) -> None:
        """Show ``rows`` under the task (none: no detail)."""
        self._rows[task_id] = tuple(rows)
        self.refresh()

    def get_renderables(self) -> Iterable[RenderableType]:
        yield from super().get_renderables()
        for rows in list(self._rows.values()):
            for row in rows:
                yield Text(f"  {row}", style="dim", no_wrap=True, overflow="ellipsis")


class LineProgress(RowsProgress):
    """A progress display for logs: one plain line per task every ``every`` seconds.

    A line reads ``importing pinball (frames): 1200/5000 (24%), 0:00:40 elapsed,
    about 0:02:07 left``, then the status text and the task's rows, if any
    (``...; q0.25-s1: fit 340/1000, sarsa-s0: train 40/200``). The first comes
    once a task has run ``every`` seconds, so quick work writes nothing. A
    background thread writes the lines that fall due while the work does not
    report (a sweep waiting for its cells).
    """

    def __init__(self, *columns: Any, every: float = HEARTBEAT_SECONDS, **kwargs: Any) -> None:
        super().__init__(*columns, **kwargs)
        self.every = every
        self._started: dict[TaskID, float] = {}
        self._written: dict[TaskID, float] = {}
        self._last: dict[TaskID, str] = {}
        self._stopping = threading.Event()
        self._ticker: threading.Thread | None = None
        self._writing = threading.RLock()  # the heartbeat thread and the work both update

    def add_task(self, *args: Any, **kwargs: Any) -> TaskID:
        task_id = super().add_task(*args, **kwargs)
        self._started[task_id] = time.monotonic()
        return task_id

    def start(self) -> None:
        """No live display: lines only, from the updates and from a heartbeat thread."""
        if self._ticker is None:
            self._ticker = start_signal_free_thread(self._tick, (), "progress-lines")

    def _tick(self) -> None:
        while not self._stopping.wait(min(self.every, 1.0)):
            self.heartbeat()

    def heartbeat(self) -> None:
        """Write the lines that are due (between updates of work that reports rarely)."""
        for task_id in list(self._started):
            self.update(task_id)

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        with self._writing:
            super().update(task_id, **kwargs)
            now = time.monotonic()
            last = self._written.get(task_id, self._started.get(task_id, -math.inf))
            if now - last >= self.every:
                self._written[task_id] = now
                self._line(task_id)

    def set_rows(self, task_id: TaskID, rows: Sequence[str]) -> None:
        """Put ``rows`` on the task's next line (written when due)."""
        with self._writing:
            self._rows[task_id] = tuple(rows)
            self.update(task_id)

    def stop(self) -> None:
        """Write each task's last state (unless that line was just written)."""
        self._stopping.set()
        if self._ticker is not None:
            self._ticker.join()
            self._ticker = None
        with self._writing:
            for task_id in list(self._written):
                self._line(task_id)

    def _line(self, task_id: TaskID) -> None:
        task = self._tasks[task_id]
        done = f"{task.completed:.0f}"
        if task.total:
            done += f"/{task.total:.0f} ({100 * task.completed / task.total:.0f}%)"
        elapsed = timedelta(seconds=int(task.elapsed or 0))
        left = task.time_remaining
        rest = f", about {timedelta(seconds=int(left))} left" if left and not task.finished else ""
        status = str(task.fields.get("status") or "")
        detail = "; ".join(t for t in (status, ", ".join(self._rows.get(task_id, ()))) if t)
        line = f"{task.description}: {done}, {elapsed} elapsed{rest}"
        line += f" {detail}" if detail else ""
        if self._last.get(task_id) != line:
            self._last[task_id] = line
            sys.stderr.write(line + "\n")
            sys.stderr.flush()


class Bar:
    """One progress bar over one piece of work, or nothing when ``enabled`` is false.

    A context manager; inside it, :meth:`advance`, :meth:`update` and
    :meth:`finish` move the bar (and do nothing on a disabled bar), so the
    work reports progress the same way whether a bar is shown or not. A bar
    with a ``stage`` also reports ``(stage, done, total)`` to the sink of
    :func:`report_stages`, when one is in effect, shown or not.

    >>> with Bar("counting", total=3, enabled=False) as bar:
    ...     bar.advance()
    ...     bar.update(3, status="done")

    Args:
        description: The bar's label.
        total: The amount of work (``None``: not known yet).
        enabled: Show the bar.
        completed: Work already done when the bar starts (a resumed run).
        transient: Remove the bar when done.
        lines: See :func:`make_progress`.
        stage: The short name this work reports under (``"fit"``, ``"eval"``, ``"train"``).
    """

    def __init__(
        self,
        description: str,
        total: float | None = None,
        *,
        enabled: bool = True,
        completed: int = 0,
        transient: bool = False,
        lines: bool = True,
        stage: str | None = None,
    ) -> None:
        self._progress: Progress | None = (
            make_progress(transient=transient, lines=lines) if enabled else None
        )
        self._description = description
        self._total = total
        self._start = completed
        self._completed: float = completed
        self._task: TaskID | None = None
        self._stage = stage

    def __enter__(self) -> Bar:
        if self._progress is not None:
            self._progress.__enter__()
            self._task = self._progress.add_task(
                self._description, total=self._total, completed=self._start, status=""
            )
        self._report()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._progress is not None:
            self._progress.__exit__(None, None, None)

    def advance(self, n: float = 1, status: str | None = None) -> None:
        """Count ``n`` more units of work done (and show ``status``, when given)."""
        self._completed += n
        self._report()
        if self._progress is not None and self._task is not None:
            fields: dict[str, Any] = {} if status is None else {"status": status}
            self._progress.update(self._task, advance=n, **fields)

    def update(
        self, completed: float, status: str | None = None, total: float | None = None
    ) -> None:
        """Set the work done (and the status text, and the total, when given)."""
        self._completed = completed
        if total is not None:
            self._total = total
        self._report()
        if self._progress is not None and self._task is not None:
            fields: dict[str, Any] = {} if status is None else {"status": status}
            if total is not None:
                fields["total"] = total
            self._progress.update(self._task, completed=completed, **fields)

    def status(self, text: str) -> None:
        """Show ``text`` as the status, the work done unchanged."""
        if self._progress is not None and self._task is not None:
            self._progress.update(self._task, status=text)

    def rows(self, lines: Sequence[str]) -> None:
        """Show ``lines`` of detail: under the bar on a terminal, on the bar's line in logs."""
        if isinstance(self._progress, RowsProgress) and self._task is not None:
            self._progress.set_rows(self._task, lines)

    def finish(self, completed: float) -> None:
        """End at ``completed``, which becomes the total (work that stopped early)."""
        self.update(completed, total=completed)

    def _report(self) -> None:
        sink = _stage_sink
        if sink is not None and self._stage is not None:
            sink(self._stage, self._completed, self._total)


def run_with_progress(label: str, run: Callable[[Callable[[int, int], None]], _T]) -> _T:
    """Call ``run(progress)`` under a transient bar; ``progress(done, total)`` moves it.

    Args:
        label: The bar's description.
        run: The work; it reports progress through the callback it is given.

    Returns:
        What ``run`` returned.
    """
    with Bar(label, transient=True) as bar:
        return run(lambda done, total: bar.update(done, total=total))
