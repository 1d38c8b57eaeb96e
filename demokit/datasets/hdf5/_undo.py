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

The undo file's header (its magic, the original size and what identifies the
file, below) is written before the merge starts. A writer that finds an undo
file (:func:`roll_back`) puts the file back as it was: with a commit record, it
writes the original pages back, and in any case it truncates the file to its
original size. Until step 2
starts, the bytes before the original end are untouched; from step 1's end on,
the undo file can restore them. So a kill (or a power cut) at any moment
leaves either the file before the append (plus an undo file that restores it)
or the file after it. What an append costs is the rows appended plus a few
pages of metadata (a few dozen KiB), however large the file.

The undo file is bound to the file it undoes. Its header records the file's
inode and size and the CRC-32 of a few of its pages (the first, the last before
the original end and some between) as they were when the merge started; each
record also holds the CRC-32 of what the merge writes over the page. Before it
changes anything, :func:`roll_back` checks that the file is still that one: the
same inode, at least the original size, and every page it samples or restores
holding what it held or what the merge wrote. A file that does not match (one
restored from a backup after the merge was cut off, say) is never written: the
writer refuses with :class:`StaleUndoError`, keeping both files, and readers
read the file as it is and report the undo file.

Undo file: ``DKUNDO2\\n``, then the header ``original size (u64) | device (u64) |
inode (u64) | sample count (u32)``, the samples ``page (u64) | CRC-32 (u32)``, and
the CRC-32 of the header and samples (u32); then records ``offset (u64) | length
(u32) | CRC-32 of the original bytes (u32) | CRC-32 of the new bytes (u32) |
original bytes``, then the commit record ``2**64 - 1 (u64) | record count (u32) |
CRC-32 of the records (u32) | 0 (u32)``. Undo files of earlier versions
(``DKUNDO1\\n``) name no file: they are refused the same way.
"""

from __future__ import annotations

import contextlib
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._atomic import fsync_dir
from demokit.errors import DatasetError

#: The unit in which changes before the original end are kept and undone.
PAGE = 4096
MAGIC = b"DKUNDO2\n"
#: The magic of undo files of earlier versions (which name no file: refused).
MAGIC_V1 = b"DKUNDO1\n"
_HEAD = struct.Struct("<QQQI")
_SAMPLE = struct.Struct("<QI")
_CRC = struct.Struct("<I")
_REC = struct.Struct("<QIII")
_COMMIT = (1 << 64) - 1
#: Pages of the file whose CRC-32 the undo file's header records (at most).
SAMPLES = 16


class StaleUndoError(DatasetError):
    """An undo file that does not belong to the file beside it (which is left as it is)."""


@dataclass(frozen=True)
class Undo:
    """What an undo file holds (see the module docstring)."""

    #: The file's size, device and inode when the merge started.
    base: int
    device: int
    inode: int
    #: CRC-32 of sampled pages as they were (page number to CRC).
    samples: dict[int, int]
    #: The original content of every changed page; None without a commit record (no
    #: page was written over yet).
    pages: dict[int, bytes] | None
    #: CRC-32 of each changed page's new content (empty without a commit record).
    new: dict[int, int]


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
            _REC.pack(p * PAGE, len(old), zlib.crc32(old), zlib.crc32(self.pages[p])) + old
            for p, old in sorted(self.original.items())
        )
        undo.write(records)
        undo.write(_REC.pack(_COMMIT, len(self.original), zlib.crc32(records), 0))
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
        with open(undo, "xb") as u:
            u.write(_header(fd))
            u.flush()
            base = os.fstat(fd).st_size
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


def _page_size(page: int, base: int) -> int:
    """Bytes of page ``page`` before the original end ``base``."""
    return min(PAGE, base - page * PAGE)


def _sampled_pages(base: int) -> list[int]:
    """The pages whose CRC-32 an undo file records: the first, the last, some between."""
    last = (base - 1) // PAGE
    if last < 0:
        return []
    return sorted({round(k * last / (SAMPLES - 1)) for k in range(SAMPLES)})


def _most_bytes(size: int) -> int:
    """The most bytes an undo file of a file of ``size`` bytes holds."""
    pages = -(-size // PAGE)
    head = len(MAGIC) + _HEAD.size + SAMPLES * _SAMPLE.size + _CRC.size
    return head + pages * (_REC.size + PAGE) + _REC.size


def _header(fd: int) -> bytes:
    """An undo file's header for the file open as ``fd``, as it is now."""
    st = os.fstat(fd)
    base = st.st_size
    samples = b"".join(
        _SAMPLE.pack(p, zlib.crc32(os.pread(fd, _page_size(p, base), p * PAGE)))
        for p in _sampled_pages(base)
    )
    body = _HEAD.pack(base, st.st_dev, st.st_ino, len(samples) // _SAMPLE.size) + samples
    return MAGIC + body + _CRC.pack(zlib.crc32(body))


def read_undo(path: Path) -> Undo | None:
    """What the undo file beside ``path`` holds; None for one cut off while its header was
    written (the merge had changed nothing then).

    Raises:
        StaleUndoError: It is not a demokit undo file, or one of an earlier version.
    """
    undo = undo_path(path)
    if undo.is_symlink() or not undo.is_file():
        raise _stale(path, "something that is not a file")
    size, most = undo.stat().st_size, _most_bytes(path.stat().st_size)
    if size > most:  # (it holds at most every page of the file once)
        raise _stale(path, f"{size} bytes, more than an undo file of it can hold ({most})")
    data = undo.read_bytes()
    if data.startswith(MAGIC_V1):
        raise _stale(path, "an undo file of an earlier demokit version, which names no file")
    if not data.startswith(MAGIC):
        if MAGIC.startswith(data):
            return None  # cut off before its magic was written
        raise _stale(path, "a file that is not a demokit undo file (bad magic)")
    pos = len(MAGIC)
    if len(data) < pos + _HEAD.size:
        return None
    base, device, inode, n = _HEAD.unpack_from(data, pos)
    head = pos + _HEAD.size + n * _SAMPLE.size
    if n > SAMPLES or len(data) < head + _CRC.size:
        return None
    if zlib.crc32(data[pos:head]) != _CRC.unpack_from(data, head)[0]:
        return None  # a torn header: written before anything else, so nothing changed
    samples = dict(_SAMPLE.unpack_from(data, pos + _HEAD.size + k * _SAMPLE.size) for k in range(n))
    start = pos = head + _CRC.size
    pages: dict[int, bytes] = {}
    new: dict[int, int] = {}
    while pos + _REC.size <= len(data):
        offset, length, crc, after = _REC.unpack_from(data, pos)
        body = pos + _REC.size
        if offset == _COMMIT:
            if length == len(pages) and zlib.crc32(data[start:pos]) == crc:
                return Undo(base, device, inode, samples, pages, new)
            break
        old = data[body : body + length]
        if (
            len(old) < length
            or zlib.crc32(old) != crc
            or offset % PAGE
            or offset >= base
            or length != _page_size(offset // PAGE, base)
        ):
            break
        pages[offset // PAGE] = old
        new[offset // PAGE] = after
        pos = body + length
    return Undo(base, device, inode, samples, None, {})


def _mismatch(undo: Undo, fd: int) -> str | None:
    """Why the file open as ``fd`` is not the one ``undo`` undoes (None: it is)."""
    st = os.fstat(fd)
    if st.st_ino != undo.inode:
        return f"another file in its place (inode {st.st_ino}, the undo file names {undo.inode})"
    if st.st_size < undo.base:
        return f"a file of {st.st_size} bytes, shorter than the {undo.base} it had"
    expect: dict[int, set[int]] = {p: {crc} for p, crc in undo.samples.items()}
    for p, old in (undo.pages or {}).items():
        expect.setdefault(p, set()).update((zlib.crc32(old), undo.new[p]))
    for p in sorted(expect):
        size = _page_size(p, undo.base)
        if size <= 0 or zlib.crc32(os.pread(fd, size, p * PAGE)) not in expect[p]:
            return (
                f"bytes {p * PAGE}-{p * PAGE + max(size, 0)} that hold neither what they "
                "held before the merge nor what it wrote"
            )
    return None


def _stale(path: Path, found: str) -> StaleUndoError:
    undo = undo_path(path).name
    return StaleUndoError(
        f"Expected {undo} to undo a merge cut off in {path.name}, got {found}; {path.name} "
        f"was replaced or restored since, so both are left as they are: if {path.name} is the "
        f"file you want, move {undo} out of {path.parent}, then run `demokit verify {path}`"
    )


def bound_undo(path: Path, fd: int) -> Undo | None:
    """The undo file beside ``path``, checked against the file open as ``fd``.

    Returns:
        What it holds, or None for one cut off while its header was written.

    Raises:
        StaleUndoError: It does not belong to that file (see the module docstring).
    """
    undo = read_undo(path)
    if undo is not None and (why := _mismatch(undo, fd)) is not None:
        raise _stale(path, why)
    return undo


def roll_back(path: Path) -> bool:
    """Put back a dataset file that a killed in-place append left; True if there was one.

    Call only with the writer's lock held. Without a readable undo header the
    append had not begun to change the file before its original end: the undo file
    is removed, and bytes a killed append wrote past that end (if any) stay as
    unused space.

    Raises:
        StaleUndoError: The undo file does not belong to the file; neither is changed.
    """
    undo = undo_path(path)
    if not undo.exists() and not undo.is_symlink():
        return False
    fd = os.open(path, os.O_RDWR)
    try:
        found = bound_undo(path, fd)
        if found is not None:
            for p, old in sorted((found.pages or {}).items()):
                os.pwrite(fd, old, p * PAGE)
            os.ftruncate(fd, found.base)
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

    Raises:
        StaleUndoError: The undo file does not belong to the file.
    """
    import h5py

    fd = os.open(path, os.O_RDONLY)
    try:
        undo = bound_undo(path, fd)
    except BaseException:
        os.close(fd)
        raise
    base = os.fstat(fd).st_size if undo is None else undo.base
    paged = PagedFile(fd, base, None if undo is None else undo.pages, False, True)
    try:
        return h5py.File(paged, "r", **h5_options), paged
    except BaseException:
        paged.close()
        raise
