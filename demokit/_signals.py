"""SIGTERM handled like Ctrl-C.

Slurm, systemd, ``timeout`` and ``kill`` stop a process with SIGTERM, whose
default action ends it on the spot: no ``finally`` runs, a half-written episode
is not closed, worker processes are orphaned. Inside :func:`sigterm_as_interrupt`
a SIGTERM instead raises :class:`Terminated`, a :class:`KeyboardInterrupt`, so
every clean-up written for Ctrl-C (``except KeyboardInterrupt``, ``finally``,
context managers) runs for it too. Code that must tell the two apart checks
``isinstance(exc, Terminated)``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType

#: Exit status of a command interrupted by Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 128 + signal.SIGINT
#: Exit status of a command stopped by SIGTERM (128 + SIGTERM), as shells report it.
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    # Once is enough: a second SIGTERM during the clean-up must not interrupt it.
    signal.signal(signum, signal.SIG_IGN)
    raise Terminated(signum)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` while the block runs; restore the old handler.

    Outside the main thread (where Python cannot install handlers) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def exit_status(exc: KeyboardInterrupt) -> int:
    """The conventional exit status for an interruption: 143 for SIGTERM, 130 for Ctrl-C."""
    if isinstance(exc, Terminated):
        return 128 + exc.signum
    return EXIT_INTERRUPTED
