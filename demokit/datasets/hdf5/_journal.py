"""The hdf5 backend's journal: append-only segment files of episodes not yet merged.

An HDF5 file written in place can be corrupted as a whole by a kill at the
wrong moment, so the hdf5 backend never streams into its main file. Steps go
into a journal *segment*, a file of framed records that holds one episode
after another, flushed about once a second and at every episode's end;
finished episodes are merged into the main file in batches (see
:mod:`demokit.datasets.hdf5._merge`), and then the segments are removed: a
handful of files, however many episodes they held.

Segment: the 8-byte magic ``DKJRNL2\n``, then frames of
``kind (u8) | payload length (u32) | CRC-32 of payload (u32) | payload``. Each
episode is a run of frames from its start frame to its end frame:

- ``1`` start: JSON ``{"schema_version", "metadata", "observation_spec"}``;
- ``2`` reset observation: its raw bytes;
- ``3`` layout: JSON of the episode's layout (before the first steps);
- ``4`` steps: ``n (u32) | codec (u8) | data``. Codec 0: ``data`` holds the ``n``
  observations after the steps, then each step array, in layout order, raw.
  Codec 2 (large observations such as frames): ``n`` u32 sizes, then each
  observation deflate-compressed on its own (exactly an HDF5 gzip chunk of one
  row, so merging copies it without compressing again), then the step arrays raw;
- ``5`` end: JSON of the episode's index row (metadata, length, returns, checksum).

A discarded episode is cut off the segment's end (it is always the last one).
Files with the magic ``DKJRNL1\n`` (one episode a file, written by earlier
versions) are read the same way. A reader stops at the first incomplete or
damaged frame: everything before it is intact, and an episode without its end
frame is interrupted (salvaged up to its last complete batch).
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import struct
import zlib
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from demokit._safe import parse_json_object
from demokit.datasets.core._index import info_from_dict, info_to_json
from demokit.datasets.core._specs import ArraySpec, Layout, build_episode
from demokit.datasets.core._streaming import EpisodeSink
from demokit.datasets.core._sync import Syncer
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import SCHEMA_VERSION, Episode, EpisodeMetadata, check_episode_id
from demokit.errors import DemokitError, IntegrityError

#: The magic of a segment (episodes one after another).
MAGIC = b"DKJRNL2\n"
#: The magic of a one-episode journal file written by earlier versions (read).
MAGIC_V1 = b"DKJRNL1\n"
SUFFIX = ".jrnl"
#: A writer starts a new segment once its current one holds this many bytes, so that
#: a damaged frame (which ends what a scan of its segment can read) costs little.
SEGMENT_BYTES = 64 << 20
START, OBS0, LAYOUT, STEPS, END = 1, 2, 3, 4, 5
_HEADER = struct.Struct("<BII")
DEFLATE_LEVEL = 1
RAW, ROWS_DEFLATED = 0, 2


def _write_frame(file: BinaryIO, kind: int, parts: list[Any]) -> int:
    """Write one frame from parts (bytes-like), without joining them first; returns its size."""
    crc = 0
    size = 0
    for part in parts:
        crc = zlib.crc32(part, crc)
        size += memoryview(part).nbytes
    file.write(_HEADER.pack(kind, size, crc))
    file.writelines(parts)
    return _HEADER.size + size


class Segment:
    """A journal segment open for appending (created; the name must be free)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.file: BinaryIO = open(path, "xb")  # noqa: SIM115 (closed by close())
        self.file.write(MAGIC)
        self.file.flush()  # (a segment cut off now holds the magic: nothing, and demokit's)
        #: Bytes written so far (where the next frame starts).
        self.pos = len(MAGIC)
        #: False once an episode could not be finished or cut off: its steps stay at
        #: the end of this segment for the next writer to salvage, so nothing follows.
        self.usable = True

    def close(self) -> None:
        """Hand what is written to the operating system and close the file."""
        if not self.file.closed:
            try:
                self.file.flush()
            finally:
                self.file.close()


def create_segment(folder: Path) -> Segment:
    """A new segment in ``folder``, named by the first free number (``000001.jrnl``, ...)."""
    used = [p.stem for p in folder.glob("*" + SUFFIX)]
    n = 1 + max((int(stem) for stem in used if stem.isdigit()), default=0)
    while True:
        try:
            return Segment(folder / f"{n:06d}{SUFFIX}")
        except FileExistsError:
            n += 1


class JournalSink(EpisodeSink):
    """Streams one episode onto the end of a journal segment."""

    def __init__(self, segment: Segment, level: int = DEFLATE_LEVEL) -> None:
        # The segment's file is open already and outlives the episode.
        self.path = segment.path
        self._segment = segment
        self._file = segment.file
        self._level = level
        self._layout: Layout | None = None
        self._compress = False
        self._begin = segment.pos
        #: What a scan of the segment would find of this episode, kept as it is written
        #: (a merge reads the steps without scanning again); complete once finished.
        self.scan = JournalScan(segment.path, step_frames=[], begin=segment.pos)

    def _put(self, kind: int, parts: list[Any]) -> int:
        """Write a frame; returns where its payload starts."""
        seg = self._segment
        body = seg.pos + _HEADER.size
        seg.pos += _write_frame(self._file, kind, parts)
        return body

    def start(self, metadata: EpisodeMetadata, obs_spec: ArraySpec, obs0: np.ndarray) -> None:
        start: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "observation_spec": obs_spec.to_json(),
            "metadata": metadata.plain(),  # (what a scan would read back)
        }
        self._put(START, [_start_head(obs_spec), metadata.to_json().encode(), b"}"])
        self._put(OBS0, [np.ascontiguousarray(obs0).tobytes()])
        self.scan.start = start
        self.scan.obs0 = np.array(obs0, copy=True)
        # Not flushed yet: until its first steps are, there is nothing a crash could
        # salvage of the episode (an episode needs one complete step).

    def declare_layout(self, layout: Layout) -> None:
        if self._layout is None:
            self._layout = layout
            self._put(LAYOUT, [layout.to_json().encode()])
            self._compress = layout.specs["observations"].is_frame
            self.scan.layout = layout

    def write_steps(self, layout: Layout, arrays: Mapping[str, np.ndarray]) -> None:
        self.declare_layout(layout)
        n = len(arrays["actions"])
        if self._compress:
            obs = arrays["observations"]
            if self.helpers is not None and n > 1:  # half the frames on a helper thread
                half = self.helpers.submit(_deflate_rows, obs[n // 2 :], self._level)
                rows = _deflate_rows(obs[: n // 2], self._level) + half.result()
            else:
                rows = _deflate_rows(obs, self._level)
            sizes = np.array([len(r) for r in rows], "<u4").tobytes()
            rest = [np.ascontiguousarray(arrays[name]).data for name in layout.step_names]
            parts = [struct.pack("<IB", n, ROWS_DEFLATED), sizes, *rows, *rest]
            codec = ROWS_DEFLATED
        else:
            data = [np.ascontiguousarray(arrays[name]).data for name in layout.specs]
            parts = [struct.pack("<IB", n, RAW), *data]
            codec = RAW
        body = self._put(STEPS, parts)
        assert self.scan.step_frames is not None
        self.scan.step_frames.append((body + 5, self._segment.pos - body - 5, n, codec))
        self.scan.steps += n
        if self.flush_steps:
            self._file.flush()

    def finish(self, info: EpisodeInfo) -> None:
        self._put(END, [info_to_json(info).encode()])
        self._file.flush()
        if self.syncer is None:
            os.fsync(self._file.fileno())
        else:
            self.syncer.add_file(self._file.fileno(), self.path)
        self.scan.end = info
        self.scan.size = self._segment.pos - self._begin

    def discard(self) -> None:
        """Cut the episode off the end of the segment."""
        seg = self._segment
        try:
            self._file.flush()
            self._file.truncate(self._begin)
            self._file.seek(self._begin)
            seg.pos = self._begin
        except OSError:
            seg.usable = False  # the next episode goes to a new segment
            raise

    def release(self) -> None:
        """Leave the episode as written for the next writer to salvage: nothing follows it."""
        self._segment.usable = False
        with contextlib.suppress(OSError):
            self._file.flush()


@functools.lru_cache(maxsize=64)
def _start_head(obs_spec: ArraySpec) -> bytes:
    """A start frame's JSON up to its metadata, the same for every episode of a spec."""
    head = {"schema_version": SCHEMA_VERSION, "observation_spec": obs_spec.to_json()}
    return (json.dumps(head)[:-1] + ', "metadata": ').encode()


def _deflate_rows(rows: np.ndarray, level: int) -> list[bytes]:
    return [zlib.compress(np.ascontiguousarray(row).data, level) for row in rows]


def write_journal(
    segment: Segment,
    episode: Episode,
    layout: Layout,
    info: EpisodeInfo,
    level: int = DEFLATE_LEVEL,
    syncer: Syncer | None = None,
) -> JournalScan:
    """Append a whole finished episode to a segment (on disk on return, or by ``syncer``).

    Returns:
        What a scan of the segment finds of it (without reading it back).
    """
    sink = JournalSink(segment, level)
    sink.syncer = syncer
    big = layout.specs["observations"].is_frame and episode.length > 1
    helpers = ThreadPoolExecutor(1, thread_name_prefix="demokit-journal") if big else None
    sink.helpers = helpers  # frames: deflate half of each batch beside this thread
    try:
        sink.write_episode(episode, layout, info)
    finally:
        if helpers is not None:
            helpers.shutdown()
    return sink.scan


@dataclass
class JournalScan:
    """What reading one episode of a journal file found (arrays are read by :meth:`batches`)."""

    path: Path
    start: dict | None = None
    obs0: np.ndarray | None = None
    layout: Layout | None = None
    end: EpisodeInfo | None = None
    step_frames: list[tuple[int, int, int, int]] | None = None  # (offset, length, n, codec)
    steps: int = 0
    damage: str | None = None
    #: Where the episode's frames start in the file, and how many bytes they take.
    begin: int = 0
    size: int = 0

    @property
    def episode_id(self) -> str | None:
        if self.end is not None:
            return self.end.episode_id
        return None if self.start is None else str(self.start["metadata"]["episode_id"])

    @property
    def interrupted(self) -> bool:
        return self.end is None

    def batches(
        self, deflated_rows: bool = False, file: BinaryIO | None = None
    ) -> Iterator[dict[str, Any]]:
        """The episode's arrays in batches; the first batch's observations start at reset.

        Args:
            deflated_rows: Give deflated observations as a list of compressed rows
                (the reset observation compressed too) instead of decompressing them.
            file: The journal file, open for reading (a merge reads many episodes of
                one segment); by default it is opened here.
        """
        if self.layout is None or self.obs0 is None:
            return
        layout = self.layout
        obs_spec = layout.specs["observations"]
        first = True
        with open(self.path, "rb") if file is None else contextlib.nullcontext(file) as f:
            for offset, length, n, codec in self.step_frames or []:
                f.seek(offset)
                data = f.read(length)
                out: dict[str, Any] = {}
                pos = 0
                names = list(layout.specs)
                if codec == ROWS_DEFLATED:
                    sizes = np.frombuffer(data, "<u4", count=n).tolist()
                    pos = 4 * n
                    rows = []
                    for size in sizes:
                        rows.append(data[pos : pos + size])
                        pos += size
                    if deflated_rows:
                        out["observations"] = rows
                    else:
                        obs = np.empty((n, *obs_spec.shape), obs_spec.dtype)
                        flat = obs.reshape(n, -1).view(np.uint8)
                        for i, r in enumerate(rows):
                            flat[i] = np.frombuffer(zlib.decompress(r), np.uint8)
                        out["observations"] = obs
                    names = layout.step_names
                elif codec != RAW:
                    raise IntegrityError(
                        f"Expected a known steps codec in {self.path.name}, got {codec}"
                    )
                for name in names:
                    spec = layout.specs[name]
                    count = n * math.prod(spec.shape)
                    arr = np.frombuffer(data, spec.dtype, count=count, offset=pos)
                    out[name] = arr.reshape(n, *spec.shape)
                    pos += n * spec.row_bytes
                if first:
                    out["observations"] = self._prepend_obs0(out["observations"], deflated_rows)
                    first = False
                yield out
            if first:
                yield {"observations": self._prepend_obs0(None, deflated_rows)}

    def _prepend_obs0(self, obs: Any, deflated_rows: bool) -> Any:
        assert self.obs0 is not None and self.layout is not None
        if deflated_rows and self.layout.specs["observations"].is_frame:
            return [zlib.compress(self.obs0.tobytes(), DEFLATE_LEVEL), *(obs or [])]
        if obs is None:
            return self.obs0[None]
        return np.concatenate([self.obs0[None], obs])

    def episode(self, salvage: bool = False) -> Episode:
        """The whole episode; an interrupted one only with ``salvage`` (status ``salvaged``)."""
        name = self.path.name
        if self.start is None or self.obs0 is None:
            raise IntegrityError(
                f"Expected an episode start in journal {name}, got none ({self.damage})"
            )
        if self.end is None and not salvage:
            raise IntegrityError(
                f"Expected a finished episode in journal {name}, got an interrupted one"
            )
        if self.layout is None or self.steps == 0:
            raise IntegrityError(f"Expected steps in journal {name}, got none (nothing to salvage)")
        parts: dict[str, list[np.ndarray]] = {n: [] for n in self.layout.specs}
        for batch in self.batches():
            for n, v in batch.items():
                parts[n].append(v)
        arrays = {n: np.concatenate(p) for n, p in parts.items()}
        if self.end is not None:
            meta = self.end.metadata
        else:
            meta = replace(EpisodeMetadata.from_dict(self.start["metadata"]), status="salvaged")
        return build_episode(meta, arrays, self.layout)


def _no_episode(head: bytes, size: int) -> bool:
    """Whether a file of ``size`` bytes that starts with ``head`` is a segment cut off
    before its first episode: empty, or (part of) the magic and nothing else."""
    return size <= len(MAGIC) and (MAGIC.startswith(head) or MAGIC_V1.startswith(head))


def holds_nothing(path: Path) -> bool:
    """Whether the file at ``path`` is a journal segment without any episode (see
    :func:`scan_journal`): removing it loses nothing."""
    try:
        with open(path, "rb") as f:
            return _no_episode(f.read(len(MAGIC) + 1), os.fstat(f.fileno()).st_size)
    except OSError:
        return False


def scan_journal(path: Path) -> list[JournalScan]:
    """Read a journal file's episodes, stopping at the first incomplete or damaged frame.

    Returns:
        One scan per episode, in file order (none for a segment cut off before its
        first episode); only the last one can be interrupted or damaged. Damage
        outside any episode (a bad magic, a damaged start frame) is a last scan
        without a start, whose ``damage`` says what was found.
    """
    out: list[JournalScan] = []
    js: JournalScan | None = None

    def fail(why: str) -> list[JournalScan]:
        if js is None or js.end is not None:
            out.append(JournalScan(path, damage=why, begin=pos))
        else:
            js.damage = why
        return out

    with open(path, "rb") as f:
        pos = 0
        magic = f.read(len(MAGIC))
        size = os.fstat(f.fileno()).st_size
        if _no_episode(magic, size):
            return out  # cut off before its magic was written, or before its first episode
        if magic not in (MAGIC, MAGIC_V1):
            return fail("not a demokit journal (bad magic)")
        pos = len(MAGIC)
        while pos < size:
            head = f.read(_HEADER.size)
            if len(head) < _HEADER.size:
                return fail(f"truncated frame header at byte {pos}")
            kind, length, crc = _HEADER.unpack(head)
            body = pos + _HEADER.size
            if kind == STEPS and js is not None and js.layout is not None and js.end is None:
                meta = f.read(5)
                if length < 5 or len(meta) < 5 or body + length > size:
                    return fail(f"truncated steps frame at byte {pos}")
                rest = f.read(length - 5)
                if zlib.crc32(rest, zlib.crc32(meta)) != crc:
                    return fail(f"damaged steps frame at byte {pos} (CRC mismatch)")
                n, codec = struct.unpack("<IB", meta)
                why = _bad_steps(js.layout, n, codec, rest)
                if why is not None:
                    return fail(f"bad steps frame at byte {pos}: {why}")
                assert js.step_frames is not None
                js.step_frames.append((body + 5, length - 5, n, codec))
                js.steps += n
            else:
                payload = f.read(length)
                if len(payload) < length:
                    return fail(f"truncated frame at byte {pos}")
                if zlib.crc32(payload) != crc:
                    return fail(f"damaged frame at byte {pos} (CRC mismatch)")
                if kind == START:  # a new episode (one cut off before it is interrupted)
                    js = JournalScan(path, step_frames=[], begin=pos)
                    out.append(js)
                elif js is None or js.end is not None:
                    return fail(f"bad frame at byte {pos}: kind {kind} outside an episode")
                try:
                    _take(js, kind, payload, f"frame at byte {pos} of journal {path.name}")
                except DemokitError as exc:
                    return fail(f"bad frame at byte {pos}: {exc}")
                except (ValueError, KeyError, TypeError) as exc:
                    return fail(f"bad frame at byte {pos}: {exc!r}")
            pos = body + length
            if js is not None:
                js.size = pos - js.begin
    return out


def _bad_steps(layout: Layout, n: int, codec: int, data: bytes) -> str | None:
    """Why a steps frame's data cannot hold ``n`` steps of ``layout`` (None: it can)."""
    step_bytes = sum(layout.specs[name].row_bytes for name in layout.step_names)
    if codec == RAW:
        want = n * (step_bytes + layout.specs["observations"].row_bytes)
        return None if len(data) == want else f"{len(data)} bytes for {n} steps, not {want}"
    if codec != ROWS_DEFLATED:
        return f"unknown codec {codec}"
    if len(data) < 4 * n:
        return f"{len(data)} bytes for the sizes of {n} observations"
    sizes = int(np.frombuffer(data, "<u4", count=n).sum(dtype=np.int64))
    want = 4 * n + sizes + n * step_bytes
    return None if len(data) == want else f"{len(data)} bytes for {n} steps, not {want}"


def _take(js: JournalScan, kind: int, payload: bytes, what: str) -> None:
    """Take one frame into ``js``, checked (``what`` says where it was read)."""
    if kind == START:
        start = parse_json_object(payload, what)
        meta = start.get("metadata")
        if not isinstance(meta, dict):
            raise IntegrityError(
                f"Expected an episode start in {what} with its metadata (a JSON object), got "
                f"{type(meta).__name__}; the journal is damaged"
            )
        check_episode_id(meta.get("episode_id"))
        EpisodeMetadata.from_dict(meta)  # (its fields checked)
        ArraySpec.from_json(start.get("observation_spec"), f"the observation spec of {what}")
        js.start = start
    elif kind == OBS0:
        if js.start is None or js.obs0 is not None:
            raise ValueError("reset observation out of place")
        spec = ArraySpec.from_json(js.start["observation_spec"])
        if len(payload) != spec.row_bytes:
            raise ValueError(f"reset observation of {len(payload)} bytes, not {spec.row_bytes}")
        js.obs0 = np.frombuffer(payload, spec.dtype).reshape(spec.shape)
    elif kind == LAYOUT:
        if js.start is None or js.layout is not None:
            raise ValueError("layout out of place")
        layout = Layout.from_json(payload, what)
        if layout.specs["observations"] != ArraySpec.from_json(js.start["observation_spec"]):
            raise ValueError("layout whose observations differ from the episode start's")
        js.layout = layout
    elif kind == END:
        if js.start is None:
            raise ValueError("episode end without a start")
        end = info_from_dict(parse_json_object(payload, what))
        if end.episode_id != js.start["metadata"]["episode_id"] or end.length != js.steps:
            raise ValueError(
                f"end of episode {end.episode_id} of {end.length} steps after the start of "
                f"{js.start['metadata']['episode_id']} and {js.steps} steps"
            )
        js.end = end
    else:
        raise ValueError(f"unknown frame kind {kind}")
