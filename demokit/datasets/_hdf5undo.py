"""Appending to the hdf5 main file in place, under an undo file, so that a kill never damages it.

An HDF5 file changed in place by a process that is killed half-way can be left
unreadable: the library rewrites its metadata (object headers, chunk indexes,
the superblock) where it lies. :func:`append_in_place` lets h5py append to the
file through :class:`PagedFile`, which writes bytes at or past the file's
original end (new rows, new metadata) straight to the file, but keeps every
change to the bytes before it in memory pages. When h5py has closed the file:

1. the original content of every changed page goes to the undo file
   ``NAME.h5.undo``, followed by a commit record, and the undo file and the
   appended bytes are fsynced;
2. the changed pages are written over the file, which is fsynced;
3. the undo file is removed (and the folder fsynced).

The undo file's header (its magic and the original size) is written before
the merge starts. A writer that finds an undo file (:func:`roll_back`) puts the
file back as it was: with a commit record, it writes the original pages back,
and in any case it truncates the file to its original size. Until step 2
starts, the bytes before the original end are untouched; from step 1's end on,
the undo file can restore them. So a kill (or a power cut) at any moment
leaves either the file before the append (plus an undo file that restores it)
or the file after it. What an append costs is the rows appended plus a few
pages of metadata (a few dozen KiB), however large the file.

Undo file: ``DKUNDO1\\n | original size (u64) | CRC-32 of it (u32)``, then records
``offset (u64) | length (u32) | CRC-32 (u32) | original bytes``, then the commit
record ``2**64 - 1 (u64) | record count (u32) | CRC-32 of the records (u32)``.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from demokit._atomic import fsync_dir

#: The unit in which changes before the original end are kept and undone.
PAGE = 4096
MAGIC = b"DKUNDO1\n"
_HEAD = struct.Struct("<QI")
_REC = struct.Struct("<QII")
_COMMIT = (1 << 64) - 1


def undo_path(path: Path) -> Path:
    """The undo file beside a dataset file: ``NAME.h5.undo``."""
    return path.with_name(path.name + ".undo")


class PagedFile(io.RawIOBase):
    """A file as h5py sees it during an in-place append (or, read-only, as it was before one).

    Args:
        fd: The open file (read-write, or read-only with ``writable=False``).
        base: Its original size: bytes before it are changed in memory only.
        pages: Page contents to show instead of the file's (page number to bytes).
        writable: Whether writes are taken.
    """

    def __init__(
        self,
        fd: int,
        base: int,
        pages: dict[int, bytes] | None = None,
        writable: bool = True,
        owns_fd: bool = False,
    ) -> None:
        super().__init__()
        self._fd = fd
        self._owns_fd = owns_fd
        self.base = base
        self._pos = 0
        self._size = base if not writable else max(base, os.fstat(fd).st_size)
        self._writable = writable
        #: Changed pages (new content), and what they held before.
        self.pages: dict[int, bytearray] = {p: bytearray(b) for p, b in (pages or {}).items()}
        self.original: dict[int, bytes] = {}

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return self._writable

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self._pos = offset
        elif whence == os.SEEK_CUR:
            self._pos += offset
        else:
            self._pos = self._size + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def _touched(self, start: int, stop: int) -> range:
        """The pages before the original end that bytes ``[start, stop)`` touch."""
        stop = min(stop, self.base)
        if start >= stop:
            return range(0)
        return range(start // PAGE, (stop - 1) // PAGE + 1)

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        start = self._pos
        n = max(0, min(len(view), self._size - start))
        got = 0
        while got < n:
            k = os.preadv(self._fd, [view[got:n]], start + got)
            if k == 0:
                break
            got += k
        view[got:n] = bytes(n - got)  # (past the real end: zeros)
        if self.pages:
            for p in self._touched(start, start + n):
                page = self.pages.get(p)
                if page is not None:
                    lo, hi = max(start, p * PAGE), min(start + n, p * PAGE + len(page))
                    view[lo - start : hi - start] = page[lo - p * PAGE : hi - p * PAGE]
        self._pos = start + n
        return n

    def write(self, data: Any) -> int:
        if not self._writable:
            raise io.UnsupportedOperation("read-only view of a dataset file")
        view = memoryview(data).cast("B")
        start, stop = self._pos, self._pos + len(view)
        if stop > self.base:  # new bytes: straight to the file
            lo = max(start, self.base)
            part = view[lo - start :]
            while part:
                k = os.pwrite(self._fd, part, lo)
                part, lo = part[k:], lo + k
        for p in self._touched(start, stop):
            page = self.pages.get(p)
            if page is None:
                size = min(PAGE, self.base - p * PAGE)
                old = os.pread(self._fd, size, p * PAGE)
                self.original[p] = old
                page = self.pages[p] = bytearray(old)
            lo, hi = max(start, p * PAGE), min(stop, p * PAGE + len(page))
            page[lo - p * PAGE : hi - p * PAGE] = view[lo - start : hi - start]
        self._pos = stop
        self._size = max(self._size, stop)
        return len(view)

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if self._writable and size >= self.base:  # (the original bytes always stay)
            os.ftruncate(self._fd, size)
            self._size = size
        return size

    def flush(self) -> None:
        pass  # nothing is buffered here; commit() makes it durable

    def close(self) -> None:
        if self._owns_fd and not self.closed:
            os.close(self._fd)
        super().close()

    def commit(self, undo: Any, folder: Path) -> None:
        """Make the append durable: undo records, fsyncs, then the changed pages in place.

        ``undo`` is the open undo file, in ``folder``.
        """
        records = b"".join(
            _REC.pack(p * PAGE, len(old), zlib.crc32(old)) + old
            for p, old in sorted(self.original.items())
        )
        undo.write(records)
        undo.write(_REC.pack(_COMMIT, len(self.original), zlib.crc32(records)))
        undo.flush()
        os.fsync(undo.fileno())
        fsync_dir(folder)
        os.fsync(self._fd)  # the appended bytes on disk before anything points at them
        for p, page in sorted(self.pages.items()):
            os.pwrite(self._fd, page, p * PAGE)
        os.fsync(self._fd)

    def restore(self) -> None:
        """Put the file back as it was (after an error): original pages, original size."""
        for p, old in sorted(self.original.items()):
            os.pwrite(self._fd, old, p * PAGE)
        os.ftruncate(self._fd, self.base)
        os.fsync(self._fd)


@contextlib.contextmanager
def append_in_place(path: Path, **h5_options: Any) -> Iterator[Any]:
    """The dataset file open for appending in place (an h5py File); durable on a normal exit.

    On an exception the file is put back as it was. See the module docstring for
    what a kill at any moment leaves.
    """
    import h5py

    undo = undo_path(path)
    fd = os.open(path, os.O_RDWR)
    try:
        base = os.fstat(fd).st_size
        with open(undo, "xb") as u:
            u.write(MAGIC + _HEAD.pack(base, zlib.crc32(struct.pack("<Q", base))))
            u.flush()
            paged = PagedFile(fd, base)
            try:
                with h5py.File(paged, "r+", **h5_options) as f:
                    yield f
                paged.commit(u, path.parent)
            except BaseException:
                paged.restore()
                raise
        undo.unlink()
        fsync_dir(path.parent)
    finally:
        os.close(fd)


def read_undo(path: Path) -> tuple[int | None, dict[int, bytes] | None]:
    """What an undo file holds: the original size (None: unreadable header) and the
    original pages (None: no commit record, so no page was changed)."""
    data = undo_path(path).read_bytes()
    head = len(MAGIC) + _HEAD.size
    if len(data) < head or not data.startswith(MAGIC):
        return None, None
    base, crc = _HEAD.unpack_from(data, len(MAGIC))
    if zlib.crc32(struct.pack("<Q", base)) != crc:
        return None, None
    pos = head
    pages: dict[int, bytes] = {}
    while pos + _REC.size <= len(data):
        offset, length, crc = _REC.unpack_from(data, pos)
        body = pos + _REC.size
        if offset == _COMMIT:
            ok = length == len(pages) and zlib.crc32(data[head:pos]) == crc
            return base, pages if ok else None
        old = data[body : body + length]
        if len(old) < length or zlib.crc32(old) != crc or offset % PAGE:
            break
        pages[offset // PAGE] = old
        pos = body + length
    return base, None


def roll_back(path: Path) -> bool:
    """Put back a dataset file that a killed in-place append left; True if there was one.

    Call only with the writer's lock held. Without a readable undo header the
    append had not begun to change the file before its original end: the undo file
    is removed, and bytes a killed append wrote past that end (if any) stay as
    unused space.
    """
    undo = undo_path(path)
    if not undo.exists():
        return False
    base, pages = read_undo(path)
    if base is not None:
        fd = os.open(path, os.O_RDWR)
        try:
            for p, old in sorted((pages or {}).items()):
                os.pwrite(fd, old, p * PAGE)
            os.ftruncate(fd, base)
            os.fsync(fd)
        finally:
            os.close(fd)
    undo.unlink()
    fsync_dir(path.parent)
    return True


def open_as_before(path: Path, **h5_options: Any) -> tuple[Any, PagedFile]:
    """The dataset file as it was before the killed append an undo file describes.

    For readers, which must not change the file (the next writer rolls it back for
    good). Returns the read-only h5py File and the view under it: close both.
    """
    import h5py

    base, pages = read_undo(path)
    fd = os.open(path, os.O_RDONLY)
    paged = PagedFile(fd, os.fstat(fd).st_size if base is None else base, pages, False, True)
    try:
        return h5py.File(paged, "r", **h5_options), paged
    except BaseException:
        paged.close()
        raise
