"""The one rich progress bar of demokit's long-running work (record, import, convert, fit...)."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from datetime import timedelta
from typing import Any, TypeVar

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

_T = TypeVar("_T")


def make_progress(transient: bool = False, lines_every: float | None = None) -> Progress:
    """A progress bar on stderr: description, bar, n/total, elapsed, remaining, status text.

    Tasks must be added with a ``status`` field (``add_task(..., status="")``).

    Args:
        transient: Remove the bar when done.
        lines_every: When stderr is not a terminal (a log file, a batch job), write a
            plain progress line at most this often (seconds), and one at the end;
            ``None``: nothing is shown there.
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
    if lines_every is not None and not console.is_terminal:
        # it writes its own lines; rich's display stays off (no stray blank line at the end)
        return LineProgress(*columns, console=console, every=lines_every, disable=True)
    # A transient bar shows nothing in a log; disabled, it does not leave a blank line
    # there either (ahead of an error message, say).
    disable = transient and not console.is_terminal
    return Progress(*columns, console=console, transient=transient, disable=disable)


class LineProgress(Progress):
    """A progress display for logs: one plain line per task every ``every`` seconds.

    A line reads ``importing pinball (frames): 1200/5000 (24%), 0:00:40 elapsed,
    about 0:02:07 left``.
    """

    def __init__(self, *columns: Any, every: float = 10.0, **kwargs: Any) -> None:
        super().__init__(*columns, **kwargs)
        self.every = every
        self._written: dict[TaskID, float] = {}
        self._last: dict[TaskID, str] = {}

    def start(self) -> None:
        """No live display: lines only."""

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        super().update(task_id, **kwargs)
        now = time.monotonic()
        if now - self._written.get(task_id, -math.inf) >= self.every:
            self._written[task_id] = now
            self._line(task_id)

    def stop(self) -> None:
        """Write each task's last state (unless that line was just written)."""
        for task_id in self._written:
            self._line(task_id)

    def _line(self, task_id: TaskID) -> None:
        task = self._tasks[task_id]
        done = f"{task.completed:.0f}"
        if task.total:
            done += f"/{task.total:.0f} ({100 * task.completed / task.total:.0f}%)"
        elapsed = timedelta(seconds=int(task.elapsed or 0))
        left = task.time_remaining
        rest = f", about {timedelta(seconds=int(left))} left" if left and not task.finished else ""
        status = f" {task.fields['status']}" if task.fields.get("status") else ""
        line = f"{task.description}: {done}, {elapsed} elapsed{rest}{status}"
        if self._last.get(task_id) != line:
            self._last[task_id] = line
            sys.stderr.write(line + "\n")
            sys.stderr.flush()


def run_with_progress(label: str, run: Callable[[Callable[[int, int], None]], _T]) -> _T:
    """Call ``run(progress)`` under a transient bar; ``progress(done, total)`` moves it.

    Args:
        label: The bar's description.
        run: The work; it reports progress through the callback it is given.

    Returns:
        What ``run`` returned.
    """
    with make_progress(transient=True) as bar:
        task = bar.add_task(label, total=None, status="")
        return run(lambda done, total: bar.update(task, completed=done, total=total))
