"""fsync on a background thread, so that writing an episode never waits for the disk.

A finished episode is in the operating system as soon as its writer returns:
a killed process loses none of it. Getting it onto the disk (``fsync``), which
only a power cut or an operating-system crash needs, takes 1-10 ms a file on
common disks, more than a whole short episode costs to write. A
:class:`Syncer` takes a duplicate of each finished file's descriptor (so a
rename or an unlink does not matter) and the folders that changed, fsyncs
them on one background thread, at most one round every
:data:`SYNC_INTERVAL_S` (each fsync makes the kernel write the file's pages
out, and a write to a page being written out waits for it: fsyncing a file
after every short episode made recording into it several times slower), and
:meth:`Syncer.wait` returns once all of them are on disk. A writer waits for
its syncer before it merges, replaces or closes anything.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
import time
from pathlib import Path

from demokit._atomic import fsync_dir
from demokit._processes import start_signal_free_thread

#: With this many files to sync at once, one ``syncfs`` of their file system (Linux)
#: replaces an ``fsync`` each: it writes the same data in one go.
SYNCFS_FILES = 4
#: Seconds between the starts of two rounds of fsyncs (unless someone waits for them).
SYNC_INTERVAL_S = 0.5


def _libc_syncfs() -> object | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return getattr(libc, "syncfs", None)
    except OSError:
        return None


_SYNCFS = _libc_syncfs()


def _sync_files(fds: list[int]) -> None:
    """fsync each file, or, for many, ``syncfs`` once per file system they are on."""
    if len(fds) >= SYNCFS_FILES and _SYNCFS is not None:
        by_device = {os.fstat(fd).st_dev: fd for fd in fds}
        for fd in by_device.values():
            if _SYNCFS(fd) != 0:  # type: ignore[operator]
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
        return
    for fd in fds:
        os.fsync(fd)


class Syncer:
    """fsyncs (and removes) the files and folders handed to it, on one daemon thread."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._fds: list[tuple[int, Path | None]] = []
        self._dirs: list[Path] = []
        self._doomed: list[Path] = []
        self._busy = False
        self._error: OSError | None = None
        self._thread: threading.Thread | None = None
        self._stop = False
        self._queued: set[Path] = set()  # the paths of self._fds
        self._waiting = 0  # callers of wait(): sync now, whatever the interval
        self._last_round = -SYNC_INTERVAL_S

    def add_file(self, fd: int, path: Path | None = None, take: bool = False) -> None:
        """fsync the open file ``fd`` soon; the syncer closes a duplicate of it when done.

        ``path`` names the file for :meth:`forget`; a file already waiting under the
        same path is not taken twice (one fsync covers every write before it).
        With ``take``, the syncer takes ``fd`` itself (the caller is done with the
        file): it is closed once synced, which spares two system calls.
        """
        with self._cv:
            if path is not None:
                if path in self._queued:
                    if take:
                        os.close(fd)
                    return
                self._queued.add(path)
            idle = not self._pending()
            self._fds.append((fd if take else os.dup(fd), path))
            self._wake(idle)

    def add_dir(self, path: Path) -> None:
        """fsync the folder ``path`` soon (a file was created, renamed or removed in it)."""
        with self._cv:
            if path in self._dirs:
                return
            idle = not self._pending()
            self._dirs.append(path)
            self._wake(idle)

    def forget(self, paths: set[Path]) -> None:
        """Skip the fsyncs still to do of these files (their content is on disk elsewhere)."""
        with self._cv:
            keep = []
            for fd, path in self._fds:
                if path is not None and path in paths:
                    os.close(fd)
                else:
                    keep.append((fd, path))
            self._fds = keep
            self._queued -= paths

    def remove(self, path: Path) -> None:
        """Remove ``path`` soon (a file nothing needs any more, such as a merged journal)."""
        with self._cv:
            idle = not self._pending()
            self._doomed.append(path)
            self._wake(idle)

    def _pending(self) -> bool:
        return bool(self._fds or self._dirs or self._doomed)

    def _wake(self, idle: bool) -> None:
        """Start the thread, or wake it if it had nothing to do (the lock is held).

        With work pending it waits for its next round already: waking it for every
        file cost the recording loop a hand-over of the interpreter lock each time.
        """
        if self._thread is None:
            self._thread = start_signal_free_thread(self._run, (), "demokit-sync")
        elif idle:
            self._cv.notify_all()

    def _run(self) -> None:
        while True:
            with self._cv:
                while True:
                    if self._stop and not self._pending():
                        return
                    if self._pending() and (self._stop or self._waiting):
                        break
                    early = self._last_round + SYNC_INTERVAL_S - time.monotonic()
                    if self._pending() and early <= 0:
                        break
                    self._cv.wait(early if self._pending() else None)
                self._last_round = time.monotonic()
                fds, self._fds = self._fds, []
                self._queued.clear()
                dirs, self._dirs = self._dirs, []
                doomed, self._doomed = self._doomed, []
                self._busy = True
            error: OSError | None = None
            try:
                _sync_files([fd for fd, _ in fds])
            except OSError as exc:
                error = exc
            finally:
                for fd, _ in fds:
                    os.close(fd)
            for p in doomed:
                try:
                    p.unlink(missing_ok=True)
                except OSError as exc:
                    error = error or exc
            if doomed:
                dirs = list(dict.fromkeys([*dirs, *(p.parent for p in doomed)]))
            for d in dirs:
                fsync_dir(d)  # (a folder removed since is no error)
            with self._cv:
                self._busy = False
                self._error = self._error or error
                self._cv.notify_all()

    def wait(self) -> None:
        """Return once everything handed over is on disk; raise the first fsync error."""
        with self._cv:
            self._waiting += 1
            self._cv.notify_all()
            try:
                while self._pending() or self._busy:
                    self._cv.wait()
            finally:
                self._waiting -= 1
            error, self._error = self._error, None
        if error is not None:
            raise error

    def close(self) -> None:
        """Wait, then end the thread."""
        try:
            self.wait()
        finally:
            with self._cv:
                self._stop = True
                self._cv.notify_all()
            if self._thread is not None:
                self._thread.join()
                self._thread = None
