"""The columns cache of an mcap dataset: every episode's arrays in one file.

Reading 2,000 short episodes one MCAP file at a time costs a file, its markers'
JSON and a chunk each. ``columns.cache`` holds the arrays of every finished
episode of a low-dimensional dataset (observations that are not frames) back
to back, so a plain ``load_arrays`` reads one file. It is a cache, never the
truth: the episode files are.

Every use is checked. The file's header and data carry CRC-32s; each of its
episodes names the index row it was built for (episode id, file name, checksum,
length) and the identity of the episode file it was read from (size,
modification and change times in ns, inode). The reader takes an episode from
the cache only when all of these equal the index row and the file as it is now
and the cached arrays, hashed with the row's metadata, give the episode's
checksum (so a cache crafted with valid CRCs serves nothing the index does not
vouch for); any other episode is read from its file. A header that is not what
this module writes (bad magic, CRC, JSON, field, sizes that do not add up)
makes the whole cache ignored. No path is read from the cache: a file name in
it must be a plain name and is only compared with the index row's, which the
reader has checked already. Only episodes whose decoded arrays matched their
index checksum are written into it, with the SHA-256 of their file's bytes,
and it is replaced atomically (a kill while it is written leaves the old one
or none).

A verified read (``verify=True``) also requires the SHA-256 of the episode
file's bytes, read now, to equal the one recorded (the file is the one whose
decoded arrays matched the checksum); otherwise it decodes the file and checks
it, as without the cache.

Layout of ``columns.cache``::

    magic      8 bytes  b"DKCOLS1\\n"
    length     8 bytes  little-endian: bytes of the header
    crc        4 bytes  little-endian: CRC-32 of the header
    header     UTF-8 JSON object: {"version": 1, "layout": <layout JSON text>,
               "data_crc": <CRC-32 of the data>, "episodes": [[episode id, file
               name, checksum, length, size, mtime_ns, ctime_ns, inode, SHA-256 of
               the file's bytes], ...]}
    padding    zeros up to a multiple of 64 bytes
    data       per array of the layout, in its order: the rows of every episode
               back to back (observations T + 1 rows each, the others T), each
               array padded with zeros to a multiple of 64 bytes
"""

from __future__ import annotations

import hashlib
import logging
import os
import stat
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import write_atomic
from demokit._safe import parse_json_object
from demokit.datasets.core._specs import Layout
from demokit.errors import DatasetError, IntegrityError

log = logging.getLogger(__name__)

NAME = "columns.cache"
MAGIC = b"DKCOLS1\n"
VERSION = 1
_HEAD = struct.Struct("<QI")
_ALIGN = 64
#: Largest episode length, size, time or inode the cache accepts (far beyond any real one).
_MAX_INT = 1 << 62

#: (size, mtime_ns, ctime_ns, inode) of an episode file.
Identity = tuple[int, int, int, int]


def file_digest(path: str) -> str | None:
    """SHA-256 of the bytes of the file at ``path`` (``None``: unreadable)."""
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return None


def identity(path: str) -> Identity | None:
    """The identity of the regular file at ``path`` (``None``: missing or not a file)."""
    try:
        st = os.stat(path, follow_symlinks=False)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino)


@dataclass(frozen=True)
class Entry:
    """One episode in the cache: the index row it was built for and its file's identity."""

    episode_id: str
    location: str
    checksum: str
    length: int
    identity: Identity
    #: SHA-256 of the episode file's bytes when its decoded arrays matched ``checksum``.
    digest: str

    def to_json(self) -> list[Any]:
        return [
            self.episode_id, self.location, self.checksum, self.length, *self.identity, self.digest
        ]  # fmt: skip


def _pad(n: int) -> int:
    return -n % _ALIGN


@dataclass
class Columns:
    """A cache read and checked: its layout, its episodes and their arrays (flat)."""

    layout: Layout
    entries: list[Entry]
    #: Name to the flat array of every episode (observations with one extra row each).
    arrays: dict[str, np.ndarray]
    #: Episode ``i`` has steps ``offsets[i]:offsets[i + 1]``.
    offsets: np.ndarray

    def __post_init__(self) -> None:
        self.position = {e.episode_id: i for i, e in enumerate(self.entries)}

    def rows(self, i: int, name: str) -> np.ndarray:
        """The rows of array ``name`` of episode ``i`` (a view)."""
        a, b = int(self.offsets[i]), int(self.offsets[i + 1])
        if name == "observations":
            return self.arrays[name][a + i : b + i + 1]
        return self.arrays[name][a:b]

    def episode_arrays(self, i: int) -> dict[str, np.ndarray]:
        return {n: self.rows(i, n) for n in self.layout.specs}


def read_columns(folder: Path) -> Columns | None:
    """The cache of the dataset at ``folder``, checked; ``None`` when missing or refused.

    A refused cache (damaged, crafted, of another version) is logged and ignored:
    the reader reads the episode files and writes a new one.
    """
    file = folder / NAME
    try:
        fd = os.open(file, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return None
    except OSError as exc:  # a link (O_NOFOLLOW) or unreadable: not used
        log.info("columns cache %s not used: %s", file, exc)
        return None
    try:
        size = os.fstat(fd).st_size
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise IntegrityError("not a regular file")
        buf = bytearray(size)
        view = memoryview(buf)
        got = 0
        while got < size:
            n = os.readv(fd, [view[got:]])
            if n == 0:
                break
            got += n
        return _parse(buf, got, file)
    except (IntegrityError, DatasetError, OSError, ValueError, struct.error) as exc:
        log.info("columns cache %s ignored: %s", file, exc)
        return None
    finally:
        os.close(fd)


def _parse(buf: bytearray, size: int, file: Path) -> Columns:
    start = len(MAGIC) + _HEAD.size
    if size < start or bytes(buf[: len(MAGIC)]) != MAGIC:
        raise IntegrityError("not a columns cache (bad magic)")
    hlen, hcrc = _HEAD.unpack_from(buf, len(MAGIC))
    if hlen > size - start:
        raise IntegrityError(f"header of {hlen} bytes in a file of {size}")
    header_bytes = bytes(buf[start : start + hlen])
    if zlib.crc32(header_bytes) != hcrc:
        raise IntegrityError("header CRC mismatch")
    header = parse_json_object(header_bytes, str(file))
    if header.get("version") != VERSION:
        raise IntegrityError(f"version {header.get('version')!r}")
    layout_text = header.get("layout")
    if not isinstance(layout_text, str):
        raise IntegrityError("no layout")
    layout = Layout.from_json(layout_text, f"the layout of {file}")
    if layout.specs["observations"].is_frame:
        raise IntegrityError("frame observations are never cached")
    data_crc = header.get("data_crc")
    rows_in = header.get("episodes")
    if type(data_crc) is not int or not isinstance(rows_in, list):
        raise IntegrityError("no data CRC or episode list")
    entries = [_entry(row) for row in rows_in]
    if len({e.episode_id for e in entries}) != len(entries):
        raise IntegrityError("an episode listed twice")
    offsets = np.zeros(len(entries) + 1, np.int64)
    np.cumsum([e.length for e in entries], out=offsets[1:])
    steps = int(offsets[-1])
    at = start + hlen
    at += _pad(at)
    data_start = at
    spans: list[tuple[str, int, int]] = []
    for name, spec in layout.specs.items():
        rows = steps + len(entries) if name == "observations" else steps
        nbytes = rows * spec.row_bytes
        spans.append((name, at, rows))
        at += nbytes + _pad(nbytes)
    if at != size:
        raise IntegrityError(f"{size} bytes where its layout and episodes need {at}")
    if zlib.crc32(memoryview(buf)[data_start:size]) != data_crc:
        raise IntegrityError("data CRC mismatch")
    arrays = {}
    for name, offset, rows in spans:
        spec = layout.specs[name]
        flat = np.frombuffer(buf, spec.dtype, rows * int(np.prod(spec.shape)), offset)
        arrays[name] = flat.reshape(rows, *spec.shape)
    return Columns(layout, entries, arrays, offsets)


def _entry(row: Any) -> Entry:
    """One episode row of the header, every field checked."""
    if not isinstance(row, list) or len(row) != 9:
        raise IntegrityError(f"episode row {str(row)[:60]}")
    eid, location, checksum, *numbers, digest = row
    if not all(isinstance(v, str) for v in (eid, location, checksum, digest)):
        raise IntegrityError(f"episode row {str(row)[:60]}")
    if not all(type(n) is int and 0 <= n < _MAX_INT for n in numbers):
        raise IntegrityError(f"episode row {str(row)[:60]}")
    if location in ("", ".", "..") or "/" in location or "\x00" in location:
        # (never opened: only compared with the index row's; but a cache that names
        # anything other than a plain file name is not one demokit wrote)
        raise IntegrityError(f"episode file name {location[:60]!r}")
    length, size, mtime, ctime, inode = numbers
    return Entry(eid, location, checksum, length, (size, mtime, ctime, inode), digest)


def write_columns(
    folder: Path, layout: Layout, episodes: Sequence[tuple[Entry, Mapping[str, np.ndarray]]]
) -> bool:
    """Replace the cache of ``folder`` with ``episodes`` (atomically); ``False`` on failure.

    Each episode's arrays must follow ``layout`` (dtype and row shape). A folder
    that cannot be written (read-only) keeps its old cache, or none.
    """
    entries = [e for e, _ in episodes]
    header_data: dict[str, Any] = {
        "version": VERSION,
        "layout": layout.to_json(),
        "episodes": [e.to_json() for e in entries],
    }
    parts: list[bytes] = []
    crc = 0
    for name, spec in layout.specs.items():
        blocks = []
        for entry, arrays in episodes:
            arr = np.ascontiguousarray(arrays[name], spec.dtype)
            rows = entry.length + 1 if name == "observations" else entry.length
            if arr.shape != (rows, *spec.shape):
                raise IntegrityError(f"{name} of {entry.episode_id} of shape {arr.shape}")
            blocks.append(arr.tobytes())
        data = b"".join(blocks)
        data += bytes(_pad(len(data)))
        crc = zlib.crc32(data, crc)
        parts.append(data)
    header_data["data_crc"] = crc
    import json

    header = json.dumps(header_data, separators=(",", ":")).encode()
    head = MAGIC + _HEAD.pack(len(header), zlib.crc32(header)) + header
    head += bytes(_pad(len(head)))
    try:
        write_atomic(folder / NAME, b"".join([head, *parts]))
    except OSError as exc:
        log.info("columns cache of %s not written: %s", folder, exc)
        return False
    return True
