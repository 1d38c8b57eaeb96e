"""File helpers of the store: the writer lock, atomic replacement, whole writes."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from demokit._atomic import write_json_atomic
from demokit._safe import parse_json
from demokit.errors import DatasetError

#: Seconds a new writer waits for the lock before it gives up.
LOCK_GRACE_S = 2.0


class WriterLock:
    """An exclusive ``flock`` on a lock file, held while a writer is open.

    The kernel releases it when the last process holding it dies, so a crashed
    writer never leaves a stale lock behind. A new writer waits up to
    ``LOCK_GRACE_S`` for the lock (a writer that is just closing, or a recorder
    that is just exiting, still holds it) before it reports the dataset as in use.
    """

    def __init__(self, path: Path, dataset: Path, grace_s: float | None = None) -> None:
        self.path = path
        self._fd: int | None = None
        deadline = time.monotonic() + (LOCK_GRACE_S if grace_s is None else grace_s)
        while self._fd is None:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as exc:
                os.close(fd)
                if time.monotonic() < deadline:  # a writer that is going away (see above)
                    time.sleep(0.02)
                    continue
                raise DatasetError(
                    f"Expected no other writer on dataset {dataset}, got one holding "
                    f"{path.name}; close the other writer (recording, import, convert) first"
                ) from exc
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
            else:  # the previous holder removed the file as we opened it: try again
                os.close(fd)
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"{os.getpid()}\n".encode())

    def release(self) -> None:
        """Remove the lock file and unlock (in that order, so no one locks a removed file)."""
        if self._fd is not None:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None


def writer_active(lock_path: Path) -> bool:
    """Whether a live writer holds the lock (then its open episode is not interrupted)."""
    if not lock_path.exists():
        return False
    try:
        fd = os.open(lock_path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    else:
        fcntl.flock(fd, fcntl.LOCK_UN)
        return False
    finally:
        os.close(fd)


def atomic_write_json(path: Path, data: Any) -> None:
    """Write JSON to a temporary file, fsync it and ``os.replace`` it over ``path``."""
    write_json_atomic(path, data, indent=2)


def write_all(fd: int, parts: Sequence[bytes], path: Path | None = None) -> None:
    """Write ``parts`` to ``fd`` in order, in one ``write`` unless the system writes less.

    Joining costs less than handing the parts to ``writev``: a part is a record
    or a compressed chunk (a batch of frames compresses to a fraction of a MB).
    An :class:`OSError` (a full disk) names ``path`` and says it was a write.
    """
    view = memoryview(parts[0] if len(parts) == 1 else b"".join(parts))
    while view:
        try:
            done = os.write(fd, view)
        except OSError as exc:
            if path is None or exc.filename is not None:
                raise
            raise OSError(
                exc.errno, f"{exc.strerror} (writing {len(view)} bytes)", str(path)
            ) from exc
        if done == 0:
            raise OSError(errno.EIO, f"write to descriptor {fd} made no progress", path)
        view = view[done:]


def read_json_lines(path: Path) -> tuple[list[tuple[int, Any]], list[tuple[int, str]]]:
    """Every line of a line file, parsed: ``(rows, bad)`` with 1-based line numbers.

    ``rows`` holds the lines that are JSON (with their number); ``bad`` one message
    per line that is not (invalid UTF-8, not JSON, too deep), naming the file and the
    line. A last line without its newline is a write cut off by a crash: left out.
    """
    if not path.exists():
        return [], []
    rows: list[tuple[int, Any]] = []
    bad: list[tuple[int, str]] = []
    with open(path, "rb") as f:
        for k, line in enumerate(f, start=1):
            if not line.endswith(b"\n"):
                break
            try:
                rows.append((k, parse_json(line, f"line {k} of {path}")))
            except DatasetError as exc:
                bad.append((k, str(exc)))
    return rows, bad


def drop_torn_line(path: Path) -> bool:
    """Cut a last line without its newline (a row cut off by a crash) off a line file.

    Appending after it would join the next row to it. Call it only while holding
    the writer lock. Returns whether a torn line was cut.
    """
    try:
        with open(path, "rb+") as f:
            size = f.seek(0, os.SEEK_END)
            if size == 0:
                return False
            f.seek(size - 1)
            if f.read(1) == b"\n":
                return False
            keep = 0
            block = 1 << 16
            pos = size
            while pos > 0:  # find the last newline, reading backwards
                start = max(0, pos - block)
                f.seek(start)
                data = f.read(pos - start)
                at = data.rfind(b"\n")
                if at >= 0:
                    keep = start + at + 1
                    break
                pos = start
            f.truncate(keep)
            f.flush()
            os.fsync(f.fileno())
            return True
    except FileNotFoundError:
        return False
