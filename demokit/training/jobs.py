"""Where independent jobs run: in this process, in worker processes, or as Ray tasks.

A job is a module-level function of one picklable item, pure in it (a sweep
cell, one game of ``demokit optimum pinball-rr``), so every executor gives the
same results for the same items. :func:`run_jobs` runs each item and calls
``finished(result)`` in this process as each ends, in the order they end.

Worker processes start through :mod:`demokit._processes` (a fork server
with the heavy imports preloaded, or spawn), die with this process, and are
stopped at once when a job fails or the run is interrupted.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from demokit._optional import require_package
from demokit._processes import die_with_parent, worker_context
from demokit.errors import DemokitError

#: Called with each finished job's result.
Finished = Callable[[dict[str, Any]], None]

#: What an executor runs on each item: a module-level function (workers import it).
Job = Callable[[Any], dict[str, Any]]

#: Thread pools of the numeric libraries, set to one thread in worker processes.
THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

#: What a dead worker's error adds by default.
DIED_HINT = "run again with --workers 1 to see the error"


class JobError(DemokitError):
    """A job failed on Ray, or a worker process died."""


def run_jobs(
    job: Job,
    todo: Sequence[Any],
    workers: int,
    ray_address: str | None,
    finished: Finished,
    *,
    preload: Sequence[str] = (),
    record: Callable[[Any, dict[str, Any]], Any] | None = None,
    error: type[DemokitError] = JobError,
    died_hint: str = DIED_HINT,
) -> None:
    """Run ``job`` on every item of ``todo``: on Ray at ``ray_address``, else in
    ``workers`` processes (``preload`` imported once by the fork server), else here;
    ``finished(result)`` is called here as each ends.

    ``job`` must be a module-level function of one picklable item, pure in it, so
    that every executor gives the same results; ``record(item, result)``, when given,
    is called here with each Ray result before ``finished``.

    Raises:
        JobError: (or ``error``) When a job fails on Ray with a demokit error, or a
            worker process dies (its message ends with ``died_hint``).
    """
    if ray_address is not None:
        run_ray(todo, ray_address, finished, job, record, error)
    elif workers <= 1:
        run_here(todo, finished, job)
    else:
        run_processes(todo, workers, finished, job, preload, error, died_hint)


def run_here(todo: Sequence[Any], finished: Finished, job: Job) -> None:
    """One item after the other in this process."""
    for s in todo:
        finished(job(s))


def run_processes(
    todo: Sequence[Any],
    workers: int,
    finished: Finished,
    job: Job,
    preload: Sequence[str] = (),
    error: type[DemokitError] = JobError,
    died_hint: str = DIED_HINT,
) -> None:
    """Items side by side in ``workers`` processes, in the order given; the first
    failure stops them all."""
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
            raise error(
                f"Expected the worker processes to finish, but one died ({exc}); {died_hint}"
            ) from exc
        finally:
            if done:
                pool.shutdown(wait=True)
            else:
                _stop(pool)


def _stop(pool: Any) -> None:
    """Stop a pool now (a job failed, or Ctrl-C): cancel waiting jobs, end running ones.

    Workers ignore Ctrl-C (:func:`~demokit._processes.die_with_parent`), so they
    are terminated here rather than left to finish their jobs.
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

    Jobs already run side by side; a BLAS pool per worker on top of that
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
    job: Job,
    record: Callable[[Any, dict[str, Any]], Any] | None = None,
    error: type[DemokitError] = JobError,
) -> None:
    """Items as Ray tasks on the cluster at ``address`` (``"auto"``/``"local"``: start
    one); ``record(item, result)`` runs here first."""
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
                        raise error(str(cause)) from exc
                    raise
                # The driver records the result too (a sweep writes its cell file), so
                # results reach it even when the workers' file system is not the driver's.
                if record is not None:
                    record(refs[r], row)
                finished(row)
    finally:
        if started_here:
            ray.shutdown()


__all__ = [
    "DIED_HINT",
    "Finished",
    "Job",
    "JobError",
    "run_here",
    "run_jobs",
    "run_processes",
    "run_ray",
]
