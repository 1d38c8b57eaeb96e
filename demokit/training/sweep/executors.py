"""Where sweep cells run: in this process, in worker processes, or as Ray tasks.

The executors are those of :mod:`demokit.training.jobs`: a sweep runs
:func:`~demokit.training.sweep.cells.guarded_run` on each cell spec with them
and gets ``finished(row)`` in this process as each cell ends, in the order
they end. Cells are pure functions of their specs, so every executor gives the
same numbers for the same seeds. While a cell runs, its stage is in a status
file the sweep reads (:mod:`~demokit.training.sweep.status`), whichever
executor runs it.
"""

from __future__ import annotations

from collections.abc import Sequence

from demokit.training.jobs import Finished, run_jobs
from demokit.training.sweep.cells import CellSpec, SweepError, guarded_run, write_cell

#: Modules a fresh worker needs; a fork server imports them once for all workers.
#: (``torch._dynamo``: what torch's optimizers import when the first one is made,
#: about 3 CPU seconds a process.)
WORKER_PRELOAD: tuple[str, ...] = (
    "torch",
    "torch._dynamo",
    "demokit.envs",
    "demokit.training.fit",
    "demokit.training.evaluate",
    "demokit.training.baselines.sarsa",
    "demokit.training.baselines.tileq",
)


def run_cells(
    todo: Sequence[CellSpec], workers: int, ray_address: str | None, finished: Finished
) -> None:
    """Run every cell of ``todo``: on Ray at ``ray_address``, else in ``workers`` processes.

    Raises:
        SweepError: When a cell fails or a worker dies (finished cells stay written).
    """
    if ray_address is None and workers > 1:
        todo = longest_first(todo)
    run_jobs(
        guarded_run,
        todo,
        workers,
        ray_address,
        finished,
        preload=WORKER_PRELOAD,
        record=write_cell,
        error=SweepError,
        died_hint="the finished cells are kept: run again to resume, with --workers 1 to see "
        "the error",
    )


def longest_first(todo: Sequence[CellSpec]) -> list[CellSpec]:
    """The cells in the order workers take them: the optimizers first, then the grid's order.

    An optimizer's training is usually a sweep's longest cell (Mountain Car-RR's
    Q-learning, Hopper-RR's PPO), and the grid lists the quantilizers by q
    descending (the largest selections first): longest first, the workers end
    close together instead of one finishing the optimizer's seeds alone.
    """
    return sorted(todo, key=lambda s: s.cell.method == "quantilizer")


__all__ = ["WORKER_PRELOAD", "longest_first", "run_cells"]
