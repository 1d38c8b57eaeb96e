"""Helper threads never take a signal meant for the main thread."""

from __future__ import annotations

import os
import signal
import threading
import time

from demokit._processes import start_signal_free_thread


def test_a_signal_reaches_the_main_thread_while_a_helper_thread_runs() -> None:
    got: list[str] = []
    ready = threading.Event()
    done = threading.Event()

    def helper() -> None:
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
        got.append("blocked" if signal.SIGTERM in blocked else "open")
        ready.set()
        done.wait(5)

    previous = signal.signal(signal.SIGUSR1, lambda *_: got.append("handled"))
    try:
        start_signal_free_thread(helper, (), "test-helper")
        assert ready.wait(5)
        assert signal.SIGUSR1 not in signal.pthread_sigmask(signal.SIG_BLOCK, [])  # restored
        os.kill(os.getpid(), signal.SIGUSR1)
        deadline = time.monotonic() + 5
        while "handled" not in got and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        done.set()
        signal.signal(signal.SIGUSR1, previous)
    assert got == ["blocked", "handled"]
