"""Process trees read from ``/proc`` (Linux): who descends from a command, who still runs."""

from __future__ import annotations

import time
from pathlib import Path


def _stat(pid: int) -> tuple[str, int] | None:
    """A process's state letter and parent pid, or ``None`` when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return fields[0], int(fields[1])


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children, ...), by the parent links."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None:
                children.setdefault(stat[1], []).append(int(entry.name))
    out: list[int] = []
    todo = [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def command_line(pid: int) -> str:
    try:
        return (
            Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        )
    except OSError:
        return "(gone)"


def survivors(pids: list[int], within: float = 30.0) -> list[str]:
    """The processes of ``pids`` still running after up to ``within`` seconds, described.

    Returns as soon as none runs: the deadline only bounds a failing test.
    """
    deadline = time.monotonic() + within
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.05)
    return [f"{p}: {command_line(p)[:200]}" for p in pids if alive(p)]


def wait_for_grandchildren(pid: int, count: int, within: float = 120.0) -> list[int]:
    """Wait until ``pid`` has ``count`` descendants that are not its own children
    (workers forked by a fork server); return all its descendants then."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline and alive(pid):
        below = descendants(pid)
        if sum(1 for p in below if (_stat(p) or ("", pid))[1] != pid) >= count:
            return below
        time.sleep(0.05)
    raise AssertionError(f"process {pid} did not start {count} workers")


def kill_all(pids: list[int]) -> None:
    """SIGKILL those of ``pids`` still running (a failed test leaves nothing behind)."""
    import contextlib
    import os
    import signal

    for p in pids:
        if alive(p):
            with contextlib.suppress(OSError):
                os.kill(p, signal.SIGKILL)


def hold_a_file(path: str) -> None:
    """A worker's job: keep ``path`` (a "temporary file") until the job ends, then remove it."""
    import os

    with open(path, "w") as fh:
        fh.write(str(os.getpid()))
    try:
        time.sleep(600)
    finally:
        os.unlink(path)


ROOT = Path(__file__).resolve().parents[1]


def kill_when_ready(module: str, args: list[str], delay: float = 0.0) -> str:
    """Run ``python -m module args`` from the repository root, wait for its ``ready`` line,
    SIGKILL it ``delay`` seconds later, and return what it printed after ``ready``."""
    import os
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-m", module, *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise AssertionError(proc.communicate(timeout=30)[1] or line)
    time.sleep(delay)
    os.kill(proc.pid, signal.SIGKILL)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL, err
    return out
