"""Where sweep cells run: in this process, in worker processes, or as Ray tasks.

Every executor runs :func:`~demokit.training.sweep.cells.guarded_run` on each
cell spec and calls ``finished(row)`` in this process as each cell ends, in
the order they end; :func:`run_jobs` runs any other pure job the same ways
(the games of ``demokit optimum pinball-rr``). Cells are pure functions of
their specs, so every executor gives the same numbers for the same seeds. While a cell runs, its
stage is in a status file the sweep reads (:mod:`~demokit.training.sweep.status`),
whichever executor runs it.

Worker processes start through :mod:`demokit._processes` (a fork server
with the heavy imports preloaded, or spawn), die with this process, and are
stopped at once when a cell fails or the sweep is interrupted.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from demokit._optional import require_package
from demokit._processes import die_with_parent, worker_context
from demokit.errors import DemokitError
from demokit.training.sweep.cells import CellSpec, SweepError, guarded_run, write_cell

#: Called with each finished cell's row.
Finished = Callable[[dict[str, Any]], None]

#: What an executor runs on each item: a module-level function (workers import it).
Job = Callable[[Any], dict[str, Any]]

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

#: Thread pools of the numeric libraries, set to one thread in worker processes.
THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def run_cells(
    todo: Sequence[CellSpec], workers: int, ray_address: str | None, finished: Finished
) -> None:
    """Run every cell of ``todo``: on Ray at ``ray_address``, else in ``workers`` processes.

    Raises:
        SweepError: When a cell fails or a worker dies (finished cells stay written).
    """
    if ray_address is None and workers > 1:
        todo = longest_first(todo)
    run_jobs(guarded_run, todo, workers, ray_address, finished, record=write_cell)


def run_jobs(
    job: Job,
    todo: Sequence[Any],
    workers: int,
    ray_address: str | None,
    finished: Finished,
    preload: Sequence[str] = WORKER_PRELOAD,
    record: Callable[[Any, dict[str, Any]], Any] | None = None,
) -> None:
    """Run ``job`` on every item of ``todo`` as :func:`run_cells` runs cells: on Ray at
    ``ray_address``, else in ``workers`` processes (``preload`` imported once by the fork
    server), else here; ``finished(result)`` is called here as each ends.

    ``job`` must be a module-level function of one picklable item, pure in it, so
    that every executor gives the same results; ``record(item, result)``, when given,
    is called here with each Ray result before ``finished``.

    Raises:
        SweepError: When a job fails on Ray or a worker dies.
    """
    if ray_address is not None:
        run_ray(todo, ray_address, finished, job, record)
    elif workers <= 1:
        run_here(todo, finished, job)
    else:
        run_processes(todo, workers, finished, job, preload)


def run_here(todo: Sequence[Any], finished: Finished, job: Job = guarded_run) -> None:
    """One cell (or ``job``'s item) after the other in this process."""
    for s in todo:
        finished(job(s))


def run_processes(
    todo: Sequence[Any],
    workers: int,
    finished: Finished,
    job: Job = guarded_run,
    preload: Sequence[str] = WORKER_PRELOAD,
) -> None:
    """Cells (or ``job``'s items) side by side in ``workers`` processes, in the order
    given; the first failure stops them all."""
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = worker_context(preload)
    with _single_threaded_children():
        pool = ProcessPoolExecutor(
            min(workers, len(todo)), mp_context=ctx, initializer=die_with_parent
        )
        done = False
        try:
            pending = {pool.submit(job, s) for s in todo}
            while pending:
                fin, pending = wait(pending, return_when=FIRST_EXCEPTION)
                for f in fin:
                    finished(f.result())
            done = True
        except BrokenProcessPool as exc:
            raise SweepError(
                f"Expected the sweep's worker processes to finish, but one died ({exc}); the "
                "finished cells are kept: run again to resume, with --workers 1 to see the error"
            ) from exc
        finally:
            if done:
                pool.shutdown(wait=True)
            else:
                _stop(pool)


def longest_first(todo: Sequence[CellSpec]) -> list[CellSpec]:
    """The cells in the order workers take them: the optimizers first, then the grid's order.

    An optimizer's training is usually a sweep's longest cell (Mountain Car-RR's
    Q-learning, Hopper-RR's PPO), and the grid lists the quantilizers by q
    descending (the largest selections first): longest first, the workers end
    close together instead of one finishing the optimizer's seeds alone.
    """
    return sorted(todo, key=lambda s: s.cell.method == "quantilizer")


def _stop(pool: Any) -> None:
    """Stop a pool now (a cell failed, or Ctrl-C): cancel waiting cells, end running ones.

    Workers ignore Ctrl-C (:func:`~demokit._processes.die_with_parent`), so they
    are terminated here rather than left to finish their cells.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=10)
    pool.shutdown(wait=True)


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Workers start with one-thread BLAS settings (read when numpy loads, so set before).

    Cells already run side by side; a BLAS pool per worker on top of that
    oversubscribes the CPUs and can make small matrix products 100x slower.
    The fork server, which preloads numpy, starts with the pool's first worker.
    """
    old = {k: os.environ.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_ray(
    todo: Sequence[Any],
    address: str,
    finished: Finished,
    job: Job = guarded_run,
    record: Callable[[Any, dict[str, Any]], Any] | None = write_cell,
) -> None:
    """Cells (or ``job``'s items) as Ray tasks on the cluster at ``address``
    (``"auto"``/``"local"``: start one); ``record(item, result)`` runs here first."""
    ray = require_package("ray", "ray")
    started_here = False
    if not ray.is_initialized():
        if address in ("auto", "local"):
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started_here = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(job)
        refs = {task.remote(s): s for s in todo}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                try:
                    row = ray.get(r)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.as_instanceof_cause()
                    if isinstance(cause, DemokitError):
                        raise SweepError(str(cause)) from exc
                    raise
                # The driver writes the cell file too, so results reach it even when
                # the workers' file system is not the driver's.
                if record is not None:
                    record(refs[r], row)
                finished(row)
    finally:
        if started_here:
            ray.shutdown()


__all__ = [
    "WORKER_PRELOAD",
    "Job",
    "longest_first",
    "run_cells",
    "run_here",
    "run_jobs",
    "run_processes",
    "run_ray",
]
