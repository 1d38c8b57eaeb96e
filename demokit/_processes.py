"""Worker processes that start safely and die with the command that started them.

Workers start through a fork server (where the platform has one) or spawn,
never by forking a process that may run threads. Each worker ignores Ctrl-C,
which the command handles (by stopping its pool), and ends when the command
ends, even when the command is killed with ``SIGKILL``.

A forked worker's parent is the fork server, not the command, so the kernel's
parent-death signal alone cannot tie it to the command: the fork server lives
until its last worker exits, and the workers would live on under ``init``,
the fork server and the resource tracker with them. Each worker therefore
watches its *command*: ``multiprocessing`` hands every worker the read end of
a pipe whose write end only the command holds (``parent_process().sentinel``),
and the pipe reads end-of-file the moment the command is gone, however it
ended. A thread of the worker waits on it and then stops the worker; with the
workers gone the fork server and the resource tracker see their own pipes
close and exit too.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

_PR_SET_PDEATHSIG = 1

#: Seconds a worker whose command has gone has to end through Python after its
#: ``SIGTERM`` (a frame cache build worker removes its temporary file), before it
#: is ended outright.
STOP_GRACE = 5.0

#: Exit status of a worker that ended because its command had gone.
ORPHAN_EXIT = 1


def available_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def worker_context(preload: Sequence[str] = ()) -> Any:
    """A fork server with ``preload`` imported once (where available), else spawn."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        if preload:
            ctx.set_forkserver_preload(list(preload))
        return ctx
    return mp.get_context("spawn")


def die_with_parent() -> None:
    """Initializer of every worker pool: end with the command; leave Ctrl-C to it.

    Ignores SIGINT, sets one-thread BLAS pools, asks the kernel to kill the
    worker when its parent process dies (Linux; with spawn that parent is the
    command) and starts :func:`watch_command`.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    watch_command()


def watch_command() -> None:
    """In a worker: stop this process as soon as the command that started it has ended.

    A daemon thread blocks on the command's sentinel (no polling); when the
    command is gone it sends this process ``SIGTERM`` (the default action ends
    it at once; a worker that handles it ends through its ``finally`` blocks)
    and, should the process still run :data:`STOP_GRACE` seconds later, ends it.
    Outside a ``multiprocessing`` worker it does nothing.
    """
    parent = mp.parent_process()
    if parent is None or parent.sentinel is None:
        return
    if not parent.is_alive():  # gone before the worker started
        os._exit(ORPHAN_EXIT)
    start_signal_free_thread(_stop_when_gone, (parent.sentinel,), "demokit-command-watch")


def start_signal_free_thread(
    target: Callable[..., Any], args: tuple[Any, ...], name: str
) -> threading.Thread:
    """Start a daemon thread that blocks every signal.

    The kernel hands a signal sent to the process to any thread that does not
    block it. Python runs its handlers in the main thread only, and only once
    that thread runs Python code again: a signal taken by a helper thread while
    the main thread waits in C (a pool worker waiting for a task on a semaphore)
    is noted and never acted on, so a ``SIGTERM`` from ``Pool.terminate`` or a
    Ctrl-C would hang. A thread started here blocks them all (it inherits the
    mask set around its start), so every signal reaches the main thread.
    """
    thread = threading.Thread(target=target, args=args, name=name, daemon=True)
    if not hasattr(signal, "pthread_sigmask"):
        thread.start()
        return thread
    old = signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())
    try:
        thread.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    return thread


def _stop_when_gone(sentinel: int) -> None:
    from multiprocessing.connection import wait

    wait([sentinel])
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(STOP_GRACE)
    os._exit(ORPHAN_EXIT)


def process_started(pid: int) -> int | None:
    """When process ``pid`` started (clock ticks since boot), where the system says."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            fields = fh.read().rsplit(b")", 1)[1].split()
        return int(fields[19])
    except (OSError, IndexError, ValueError):
        return None


def process_alive(pid: int, started: object = None) -> bool:
    """Whether process ``pid`` (started at ``started``, if known) still runs."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    now = process_started(pid)
    return started is None or now is None or now == started


__all__ = [
    "available_cpus",
    "die_with_parent",
    "process_alive",
    "process_started",
    "start_signal_free_thread",
    "watch_command",
    "worker_context",
]
