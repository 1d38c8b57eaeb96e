"""One episode in one MCAP file, read: a fast, salvaging scanner.

The file's contents are described in :mod:`demokit.datasets.mcap._filewriter`.
The scanner reads the file as a linear sequence of records, checks the CRC of
every chunk that has one (files written before chunk CRCs have 0 there: "not
computed"; zstd's own frame checksum still covers them), and stops at the
first incomplete or damaged record, so it reads complete files and salvages
killed ones with the same code. It decodes steps with numpy (see
:mod:`demokit.datasets.mcap._protobuf`), not message by message.
"""

from __future__ import annotations

import base64
import contextlib
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from demokit._safe import parse_json, parse_json_object
from demokit.datasets.core._images import ImageError, check_header, decode_image
from demokit.datasets.core._specs import ArraySpec, Layout, build_episode, unknown_array
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.datasets.mcap._protobuf import (
    COMPRESSED_FORMATS,
    COMPRESSED_IMAGE_SCHEMA_NAME,
    ImageCodec,
    StepCodec,
    parse_compressed_image,
    step_codec,
)
from demokit.datasets.mcap._records import (
    _MAGIC,
    _MSG_HEAD,
    _OP_CHANNEL,
    _OP_CHUNK,
    _OP_CHUNK_INDEX,
    _OP_DATA_END,
    _OP_FOOTER,
    _OP_MESSAGE,
    _OP_METADATA,
    _OP_SCHEMA,
    COMPRESSION,
    END_MARKER,
    OBS_TOPIC,
    RENDER_TOPIC,
    START_MARKER,
    STEP_TOPIC,
    _compressors,
)
from demokit.errors import DatasetError, IntegrityError


def written_by_demokit(file: Path, name: str) -> bool:
    """Whether ``file`` (a regular file, not a link) begins as demokit's episode file ``name``.

    Its start marker must name the episode whose file name is ``name``: the proof
    that a leftover (a ``.tmp`` of a cut-off write, a streamed file killed before
    its first steps) is demokit's own before it is removed. An empty file proves
    nothing and is kept.
    """
    if file.is_symlink() or not file.is_file():
        return False
    try:
        episode_id = start_episode_id(scan_file(file, want_frames=False))
        return episode_id is not None and episode_id + ".mcap" == name
    except (OSError, ValueError, KeyError, TypeError, AttributeError, DatasetError):
        return False


def start_episode_id(scan: Scan) -> str | None:
    """The episode id a scanned file's start marker names (``None``: none, or unreadable)."""
    if scan.start is None:
        return None
    try:
        metadata = parse_json_object(scan.start["metadata"], f"the start marker of {scan.path}")
    except (KeyError, DatasetError):
        return None
    episode_id = metadata.get("episode_id")
    return episode_id if isinstance(episode_id, str) else None


# --------------------------------------------------------------------------------------
# Reading


@dataclass
class Scan:
    """What a linear scan of one episode file found."""

    path: Path
    start: dict[str, str] | None = None
    end: dict[str, str] | None = None
    layout: Layout | None = None
    obs_spec: ArraySpec | None = None
    step_chunks: list[bytes] = field(default_factory=list)
    step_count: int = 0
    frames: list[tuple[bytes, int]] = field(default_factory=list)  # (buffer, data offset)
    #: Collect the ``/render`` messages (``scan_file(want_rendered=True)``).
    want_rendered: bool = False
    #: Schema names by id, and the ``/render`` channel's schema (``None``: no such channel).
    schemas: dict[int, str] = field(default_factory=dict)
    render_schema: str | None = None
    rendered: list[memoryview] = field(default_factory=list)  # /render message payloads
    complete: bool = False  # the data section ended cleanly
    data_end: int = 0  # where the summary section starts
    tail_ok: bool = False  # the file ends with the MCAP magic (footer intact)
    #: Damage outside the decoded content (data-section or summary CRC, missing footer).
    file_damage: str | None = None
    damage: str | None = None  # first damage seen (truncation, CRC, decode)
    #: The metadata of the start and end markers, parsed and checked by the scan.
    start_metadata: EpisodeMetadata | None = None
    end_metadata: EpisodeMetadata | None = None
    #: The metadata the end marker is expected to hold (see :func:`scan_file`).
    expect: EpisodeMetadata | None = field(default=None, repr=False)

    @property
    def interrupted(self) -> bool:
        return self.end is None

    def metadata(self) -> EpisodeMetadata:
        if self.end is not None and self.end_metadata is not None:
            return self.end_metadata
        if self.end is None and self.start is not None and self.start_metadata is not None:
            return self.start_metadata
        src = self.end if self.end is not None else self.start
        if src is None:
            raise IntegrityError(f"Expected an episode start marker in {self.path.name}, got none")
        where = f"the {'end' if src is self.end else 'start'} marker of {self.path.name}"
        return EpisodeMetadata.from_dict(parse_json_object(src["metadata"], where))


def scan_file(
    path: Path,
    *,
    want_frames: bool = True,
    want_rendered: bool = False,
    expect: EpisodeMetadata | None = None,
) -> Scan:
    """Read an episode file record by record, stopping at the first damaged record.

    Args:
        path: The episode file.
        want_frames: Keep the image observations' messages.
        want_rendered: Keep the ``/render`` messages (for :func:`render_problem`).
        expect: The metadata the file's end marker should hold (its index row's):
            an end marker whose metadata is its exact JSON text is taken as that
            (checked already) rather than parsed again.
    """
    scan = Scan(path, want_rendered=want_rendered, expect=expect)
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(_MAGIC):
            scan.damage = f"truncated file ({size} bytes)"
            return scan
        with _contents(f, size) as mm:
            size = len(mm)  # (what was read, should the file have changed since)
            try:
                _scan(mm, size, scan, want_frames)
            except (struct.error, ValueError, KeyError, IndexError, TypeError, DatasetError) as exc:
                scan.damage = scan.damage or f"damaged record: {exc!r}"
            scan.tail_ok = size >= 2 * len(_MAGIC) and mm[size - len(_MAGIC) :] == _MAGIC
            if scan.complete and not scan.damage:
                _check_summary(mm, size, scan)
    if scan.layout is None and scan.end is not None and scan.end.get("layout"):
        scan.layout = _layout_of(scan.end["layout"], f"the end marker of {path.name}")
    return scan


#: Files up to this size are read whole (cheaper than mapping a short episode's file).
_READ_WHOLE = 16 * 1024 * 1024


@contextlib.contextmanager
def _contents(f: Any, size: int) -> Iterator[Any]:
    """The bytes of the open file ``f``: read whole when small, else mapped."""
    if size <= _READ_WHOLE:
        yield f.read()
        return
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        yield mm


def _scan(mm: Any, size: int, scan: Scan, want_frames: bool) -> None:
    if mm[: len(_MAGIC)] != _MAGIC:
        scan.damage = "not an MCAP file (bad magic)"
        return
    unpack = struct.unpack_from
    off = len(_MAGIC)
    channels: dict[int, str] = {}
    step_size = 0
    while True:
        if off + 9 > size:
            scan.damage = f"truncated file: record header cut at byte {off} of {size}"
            return
        op, length = unpack("<BQ", mm, off)
        body = off + 9
        end = body + length
        if end > size:
            scan.damage = f"truncated file: record at byte {off} needs {end - size} more bytes"
            return
        if op == _OP_CHUNK:
            uncompressed_size, crc = unpack("<QI", mm, body + 16)
            (clen,) = unpack("<I", mm, body + 28)
            compression = bytes(mm[body + 32 : body + 32 + clen]).decode()
            (dlen,) = unpack("<Q", mm, body + 32 + clen)
            dstart = body + 40 + clen
            try:
                data = _decompress(
                    compression, memoryview(mm)[dstart : dstart + dlen], uncompressed_size
                )
            except Exception as exc:
                scan.damage = f"damaged chunk at byte {off}: {exc}"
                return
            if crc and zlib.crc32(data) != crc:
                scan.damage = f"damaged chunk at byte {off}: CRC mismatch"
                return
            try:
                step_size = _scan_chunk(data, scan, channels, step_size, want_frames)
            except (DatasetError, struct.error, ValueError) as exc:
                scan.damage = f"damaged chunk at byte {off}: {exc}"
                return
        elif op == _OP_METADATA:
            name, record = _parse_metadata(mm, body)
            if name == START_MARKER:
                spec = _spec_of(record["observation_spec"], f"the start marker of {scan.path.name}")
                if not spec.is_frame:  # the reset observation travels in the marker
                    raw = base64.b64decode(record["reset_observation"], validate=True)
                    if len(raw) != spec.row_bytes:
                        raise ValueError(f"reset observation of {len(raw)} bytes")
                scan.start_metadata = EpisodeMetadata.from_dict(
                    parse_json_object(record["metadata"], f"the start marker of {scan.path.name}")
                )
                scan.obs_spec = spec
                scan.start = record
            elif name == END_MARKER:
                text = record["metadata"]
                expect = scan.expect
                if expect is not None and text == expect.to_json():
                    scan.end_metadata = expect  # (from_dict of its to_json is an equal one)
                else:
                    scan.end_metadata = EpisodeMetadata.from_dict(
                        parse_json_object(text, f"the end marker of {scan.path.name}")
                    )
                int(record["length"]), float(record["proxy_return"]), float(record["true_return"])
                scan.end = record
        elif op == _OP_DATA_END:
            scan.complete = True  # the summary follows; nothing more to read
            (crc,) = unpack("<I", mm, body)
            if crc and zlib.crc32(memoryview(mm)[:off]) != crc:
                scan.file_damage = "data section CRC mismatch (index or marker records damaged)"
            scan.data_end = end
            return
        elif op == _OP_FOOTER:
            scan.complete = True
            return
        off = end


def _check_summary(mm: Any, size: int, scan: Scan) -> None:
    """Check the footer and the summary CRC of a complete file."""
    footer = size - len(_MAGIC) - 29
    if not scan.tail_ok or footer < scan.data_end or mm[footer] != _OP_FOOTER:
        scan.file_damage = scan.file_damage or "summary or footer cut off"
        return
    summary_start, _offsets, crc = struct.unpack_from("<QQI", mm, footer + 9)
    if summary_start and summary_start != scan.data_end:  # it follows the data end record
        scan.file_damage = scan.file_damage or "data end record or footer damaged"
    elif crc and summary_start and zlib.crc32(memoryview(mm)[summary_start : footer + 25]) != crc:
        scan.file_damage = scan.file_damage or "summary CRC mismatch"


def _scan_chunk(
    data: bytes, scan: Scan, channels: dict[int, str], step_size: int, want_frames: bool
) -> int:
    """Walk one chunk's records; runs of step messages are taken many at a time."""
    unpack = struct.unpack_from
    n = len(data)
    off = 0
    while off < n:
        op, length = unpack("<BQ", data, off)
        body = off + 9
        nxt = body + length
        if op == _OP_MESSAGE:
            (cid,) = unpack("<H", data, body)
            topic = channels.get(cid)
            if topic == STEP_TOPIC:
                if length - 22 != step_size:
                    raise DatasetError(f"step message of {length - 22} bytes, expected {step_size}")
                off += _take_step_run(data, off, cid, step_size, scan)
                continue
            if topic == OBS_TOPIC and want_frames:
                scan.frames.append((data, body + 22))
            elif topic == RENDER_TOPIC and scan.want_rendered:
                scan.rendered.append(memoryview(data)[body + 22 : nxt])
        elif op == _OP_SCHEMA:
            (sid,) = unpack("<H", data, body)
            (nlen,) = unpack("<I", data, body + 2)
            scan.schemas[sid] = data[body + 6 : body + 6 + nlen].decode("utf-8", "replace")
        elif op == _OP_CHANNEL:
            cid, sid = unpack("<HH", data, body)
            (tlen,) = unpack("<I", data, body + 4)
            topic = data[body + 8 : body + 8 + tlen].decode()
            channels[cid] = topic
            if topic == RENDER_TOPIC:
                scan.render_schema = scan.schemas.get(sid, "")
            if topic == STEP_TOPIC:
                meta = _parse_map(
                    data, body + 8 + tlen + 4 + unpack("<I", data, body + 8 + tlen)[0]
                )
                scan.layout = _layout_of(meta["layout"], f"the step channel of {scan.path.name}")
                inline = scan.obs_spec is None or not scan.obs_spec.is_frame
                step_size = step_codec(scan.layout, inline).message_size
        off = nxt
    return step_size


def _take_step_run(data: bytes, start: int, cid: int, size: int, scan: Scan) -> int:
    """Take the run of step messages from ``start`` (same size, channel); returns its bytes.

    Step messages all have one size, so the records that follow are checked
    with numpy (opcode, length, channel id) instead of one by one.
    """
    rec = 31 + size
    total = (len(data) - start) // rec
    block = np.frombuffer(data, np.uint8, count=total * rec, offset=start).reshape(total, rec)
    m, probe = 0, 8  # probe growing windows: short runs (steps between frames) stay cheap
    if scan.obs_spec is not None and not scan.obs_spec.is_frame:
        probe = total  # (a chunk of steps only: one check of all of them)
    while m < total:
        part = block[m : m + probe]
        ok = (
            (part[:, 0] == _OP_MESSAGE)
            & (part[:, 1:9].view("<u8")[:, 0] == rec - 9)
            & (part[:, 9:11].view("<u2")[:, 0] == cid)
        )
        if not bool(ok.all()):
            m += int(np.argmin(ok))
            break
        m += len(part)
        probe *= 8
    scan.step_chunks.append(block[:m, 31:].tobytes())
    scan.step_count += m
    return m * rec


#: Layouts and observation specs parsed from file text, by that text (every episode
#: of a dataset has the same ones; both objects are immutable). Only text that
#: parsed and passed its checks is kept; a refused one raises each time.
_PARSED: dict[tuple[str, str], Any] = {}
_PARSED_MAX = 256


def _layout_of(text: str, what: str) -> Layout:
    """:meth:`Layout.from_json` of ``text``, parsed once per distinct text."""
    found = _PARSED.get(("layout", text))
    if found is None:
        found = Layout.from_json(text, what)
        _keep_parsed(("layout", text), found)
    return found


def _spec_of(text: str, what: str) -> ArraySpec:
    """:meth:`ArraySpec.from_json` of the JSON ``text``, parsed once per distinct text."""
    found = _PARSED.get(("spec", text))
    if found is None:
        found = ArraySpec.from_json(parse_json(text, what), what)
        _keep_parsed(("spec", text), found)
    return found


def _keep_parsed(key: tuple[str, str], value: Any) -> None:
    if len(_PARSED) >= _PARSED_MAX:
        _PARSED.clear()
    _PARSED[key] = value


def _decompress(compression: str, raw: Any, size: int) -> bytes:
    if compression != COMPRESSION:  # demokit writes zstd chunks only
        raise DatasetError(f"unsupported chunk compression {compression!r}, expected zstd")
    return _zstd_decompressor().decompress(raw, max_output_size=size)


def _zstd_decompressor() -> Any:
    """This thread's zstd decompressor: kept (a new one costs more than a short chunk)."""
    kept = getattr(_compressors, "unzstd", None)
    if kept is None:
        import zstandard

        kept = _compressors.unzstd = zstandard.ZstdDecompressor()
    return kept


def _parse_metadata(buf: Any, off: int) -> tuple[str, dict[str, str]]:
    (nlen,) = struct.unpack_from("<I", buf, off)
    name = bytes(buf[off + 4 : off + 4 + nlen]).decode()
    return name, _parse_map(buf, off + 4 + nlen)


def _parse_map(buf: Any, off: int) -> dict[str, str]:
    (total,) = struct.unpack_from("<I", buf, off)
    pos = off + 4
    stop = pos + total
    out: dict[str, str] = {}
    while pos < stop:
        (klen,) = struct.unpack_from("<I", buf, pos)
        key = bytes(buf[pos + 4 : pos + 4 + klen]).decode()
        pos += 4 + klen
        (vlen,) = struct.unpack_from("<I", buf, pos)
        out[key] = bytes(buf[pos + 4 : pos + 4 + vlen]).decode()
        pos += 4 + vlen
    return out


def episode_from_scan(scan: Scan, salvage: bool = False, frames: bool = True) -> Episode:
    """Decode a scanned file into an :class:`Episode`.

    Args:
        scan: The result of :func:`scan_file`.
        salvage: Accept an interrupted episode: keep the steps found (status
            ``salvaged``). Without it an interrupted or damaged file raises.
        frames: Decode image observations; without it they are zeros (for
            loading other arrays quickly after a scan with ``want_frames=False``).

    Raises:
        IntegrityError: The file is damaged or interrupted (and not salvaging), or
            holds nothing that can be salvaged.
    """
    name = scan.path.name
    if scan.start is None or scan.obs_spec is None:
        raise IntegrityError(
            f"Expected an episode start marker in {name}, got none"
            + (f" ({scan.damage})" if scan.damage else "")
        )
    if not salvage and (scan.end is None or scan.damage):
        what = scan.damage or "interrupted episode (no end marker)"
        raise IntegrityError(f"Expected a complete episode file {name}, got {what}")
    meta = scan.metadata()
    if scan.layout is None:
        raise IntegrityError(f"Expected steps in {name}, got none (nothing to salvage)")
    layout = scan.layout
    obs_spec = layout.specs["observations"]
    inline = not obs_spec.is_frame
    codec = step_codec(layout, inline)
    t = scan.step_count
    data = b"".join(scan.step_chunks)
    steps = (
        codec.decode(data, t)
        if t
        else {n: np.empty((0, *s.shape), s.dtype) for n, s in layout.specs.items()}
    )
    if inline:
        obs0 = np.frombuffer(base64.b64decode(scan.start["reset_observation"]), obs_spec.dtype)
        obs0 = obs0.reshape(1, *obs_spec.shape)
        observations = np.concatenate([obs0, steps.pop("observations", obs0[:0])])
    elif not frames:
        observations = np.broadcast_to(
            np.zeros(obs_spec.shape, obs_spec.dtype), (t + 1, *obs_spec.shape)
        )
    else:
        images = ImageCodec(obs_spec)
        k = min(len(scan.frames), t + 1)
        if salvage and k < t + 1:
            t = max(0, k - 1)
            steps = {n: v[:t] for n, v in steps.items()}
        if k < t + 1:
            raise IntegrityError(f"Expected {t + 1} frames in {name}, got {len(scan.frames)}")
        observations = np.empty((t + 1, *obs_spec.shape), obs_spec.dtype)
        flat = observations.reshape(t + 1, -1)
        nb = images.frame_bytes
        for i in range(t + 1):
            buf, start = scan.frames[i]
            msg = memoryview(buf)[start:]
            at = images.data_offset(msg, f"frame {i} of {name}")
            flat[i] = np.frombuffer(msg, np.uint8, count=nb, offset=at)
    steps["observations"] = observations
    if scan.end is None or scan.damage:
        meta = replace(meta, status="salvaged")
    if scan.end is None and t == 0:
        raise IntegrityError(f"Expected salvageable steps in {name}, got 0 (nothing to salvage)")
    return build_episode(meta, steps, layout)


def render_problem(scan: Scan, length: int) -> str | None:
    """What is wrong with a scanned file's ``/render`` topic (``None``: sound, or none).

    A sound topic has schema ``foxglove.CompressedImage`` and ``length + 1``
    messages, each a PNG or JPEG image of its declared format, all of one size
    (their headers read by :mod:`demokit.datasets.core._images`); the first and the
    last are decoded.
    """
    if scan.render_schema is None:
        return None
    name = scan.path.name
    if scan.render_schema != COMPRESSED_IMAGE_SCHEMA_NAME:
        return (
            f"Expected schema {COMPRESSED_IMAGE_SCHEMA_NAME} on {RENDER_TOPIC} in {name}, got "
            f"{scan.render_schema[:64]!r}; the file was not written by demokit"
        )
    if len(scan.rendered) != length + 1:
        return (
            f"Expected {length + 1} {RENDER_TOPIC} frames in {name} (the reset frame and one "
            f"per step), got {len(scan.rendered)}; convert the dataset again with --render"
        )
    size: tuple[int, int] | None = None
    for k, message in enumerate(scan.rendered):
        where = f"{RENDER_TOPIC} frame {k} of {name}"
        try:
            fmt, data, _ = parse_compressed_image(message, where)
            _, width, height = check_header(data, [COMPRESSED_FORMATS[fmt]], size)
            if k in (0, length):
                decode_image(data, [COMPRESSED_FORMATS[fmt]], (height, width, 3), extra="video")
        except ImageError as exc:
            return exc.message(where)
        except DatasetError as exc:
            return str(exc)
        size = (width, height)
    return None


def rendered_frames(path: Path) -> list[tuple[float, np.ndarray]]:
    """The ``/render`` frames of an episode file, decoded: ``(time, (H, W, 3) uint8)`` each.

    Every image goes through :func:`demokit.datasets.core._images.decode_image`.

    Raises:
        DatasetError: The file has no sound ``/render`` topic.
    """
    scan = scan_file(path, want_frames=False, want_rendered=True)
    if scan.damage or scan.end is None:
        raise DatasetError(
            f"Expected a complete episode file at {path}, got {scan.damage or 'none'}"
        )
    length = int(scan.end["length"])
    problem = render_problem(scan, length) if scan.render_schema else "no /render topic"
    if problem is not None:
        raise DatasetError(f"Expected rendered frames in {path}, got: {problem}")
    out = []
    for k, message in enumerate(scan.rendered):
        fmt, data, stamp = parse_compressed_image(message, f"{RENDER_TOPIC} frame {k}")
        out.append((stamp, decode_image(data, [COMPRESSED_FORMATS[fmt]], extra="video")))
    return out


def info_from_end(scan: Scan, location: str) -> EpisodeInfo:
    """The index row of a complete file, from its end marker (no arrays decoded)."""
    assert scan.end is not None
    return EpisodeInfo(
        metadata=scan.metadata(),
        length=int(scan.end["length"]),
        proxy_return=float(scan.end["proxy_return"]),
        true_return=float(scan.end["true_return"]),
        checksum=scan.end["checksum"],
        location=location,
    )


# --------------------------------------------------------------------------------------
# Reading a range of rows through the summary


@dataclass(frozen=True)
class _ChunkRef:
    """Where one chunk lies in the file, and where its message indexes are."""

    start: int
    index_offsets: dict[int, int]


def _summary_refs(mm: mmap.mmap, size: int) -> tuple[dict[int, str], str, list[_ChunkRef]] | None:
    """Channels (id to topic), the step layout and the chunk references of a complete file.

    ``None`` when the file has no intact summary (interrupted, damaged or cut off).
    """
    footer = size - len(_MAGIC) - 29
    if footer < len(_MAGIC) or mm[size - len(_MAGIC) :] != _MAGIC or mm[footer] != _OP_FOOTER:
        return None
    summary_start, offsets_start, crc = struct.unpack_from("<QQI", mm, footer + 9)
    if not summary_start or summary_start > footer:
        return None
    if crc and zlib.crc32(mm[summary_start : footer + 25]) != crc:
        return None
    stop = offsets_start or footer
    unpack = struct.unpack_from
    topics: dict[int, str] = {}
    layout_json = ""
    chunks: list[_ChunkRef] = []
    off = summary_start
    while off + 9 <= stop:
        op, length = unpack("<BQ", mm, off)
        body = off + 9
        if op == _OP_CHANNEL:
            cid, _sid = unpack("<HH", mm, body)
            (tlen,) = unpack("<I", mm, body + 4)
            topic = bytes(mm[body + 8 : body + 8 + tlen]).decode()
            topics[cid] = topic
            (elen,) = unpack("<I", mm, body + 8 + tlen)
            if topic == STEP_TOPIC:
                layout_json = _parse_map(mm, body + 12 + tlen + elen).get("layout", "")
        elif op == _OP_CHUNK_INDEX:
            chunk_start, _chunk_len, map_len = unpack("<QQI", mm, body + 16)
            pairs = np.frombuffer(mm, np.dtype([("c", "<u2"), ("o", "<u8")]), map_len // 10,
                                  body + 36)  # fmt: skip
            index = {int(c): int(o) for c, o in zip(pairs["c"], pairs["o"], strict=True)}
            chunks.append(_ChunkRef(int(chunk_start), index))
        off = body + length
    return topics, layout_json, chunks


def _chunk_records(mm: mmap.mmap, at: int, path: Path) -> bytes:
    """The uncompressed records of the chunk at ``at``, its CRC checked."""
    op, _length = struct.unpack_from("<BQ", mm, at)
    body = at + 9
    if op != _OP_CHUNK:
        raise IntegrityError(f"Expected a chunk at byte {at} of {path.name}, got opcode {op}")
    uncompressed_size, crc = struct.unpack_from("<QI", mm, body + 16)
    (clen,) = struct.unpack_from("<I", mm, body + 28)
    compression = bytes(mm[body + 32 : body + 32 + clen]).decode()
    (dlen,) = struct.unpack_from("<Q", mm, body + 32 + clen)
    dstart = body + 40 + clen
    try:
        data = _decompress(compression, mm[dstart : dstart + dlen], uncompressed_size)
    except Exception as exc:
        raise IntegrityError(
            f"Expected a readable chunk at byte {at} of {path.name}, got {exc}; "
            "run: demokit verify on the dataset"
        ) from None
    if crc and zlib.crc32(data) != crc:
        raise IntegrityError(
            f"Expected chunk CRC {crc:08x} at byte {at} of {path.name}, got a mismatch: the "
            "file is damaged; run: demokit verify on the dataset"
        )
    return data


def _message_offsets(mm: mmap.mmap, at: int) -> np.ndarray:
    """The offsets, in its chunk's records, of the messages a message index lists."""
    (pairs_len,) = struct.unpack_from("<I", mm, at + 11)
    pairs = np.frombuffer(mm, "<u8", pairs_len // 8, at + 15).reshape(-1, 2)
    return np.sort(pairs[:, 1])


@contextlib.contextmanager
def _mapped_summary(
    path: Path,
) -> Iterator[tuple[mmap.mmap | None, tuple[dict[int, str], str, list[_ChunkRef]] | None]]:
    """The file mapped for reading and its summary (:func:`_summary_refs`).

    Yields ``(None, None)`` for a file too short to have one, and a ``None``
    summary when it has no intact one or no step layout.
    """
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        if size < 2 * len(_MAGIC) + 29:
            yield None, None
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            try:
                found = _summary_refs(mm, size)
            except (struct.error, ValueError, UnicodeDecodeError):
                found = None
            yield mm, (found if found is not None and found[1] else None)


def read_layout(path: Path) -> Layout | None:
    """The array layout of a complete episode file, from its summary alone.

    ``None`` when the file has no intact summary (interrupted, damaged or cut off).
    """
    with _mapped_summary(path) as (_, found):
        return None if found is None else Layout.from_json(found[1])


def read_rows(path: Path, name: str, start: int, stop: int, rows: int) -> np.ndarray | None:
    """Rows ``[start, stop)`` of one array of a complete episode file.

    Only the chunks that hold those rows are decompressed, found through the
    file's summary (chunk indexes and message indexes), so a few frames of a
    long episode cost a chunk or two, not the episode.

    Args:
        path: The episode file.
        name: ``"observations"``, a step array or ``"channel:<name>"``.
        start: First row.
        stop: One past the last row (``start <= stop <= rows``).
        rows: Rows of the array in all (``T + 1`` for observations, else ``T``).

    Returns:
        The rows, or ``None`` when the file has no intact summary, or its
        messages disagree with ``rows`` (the caller then reads it whole).

    Raises:
        DatasetError: ``name`` is not an array of the episode.
        IntegrityError: A chunk that holds the rows is damaged.
    """
    with _mapped_summary(path) as (mm, found):
        if mm is None or found is None:
            return None
        topics, layout_json, chunks = found
        layout = Layout.from_json(layout_json)
        if name not in layout.specs:
            raise unknown_array(name, f"episode file {path.name}", list(layout.specs))
        spec = layout.specs[name]
        obs_spec = layout.specs["observations"]
        frames = obs_spec.is_frame
        first = 0  # the row the first message holds
        topic = STEP_TOPIC
        if name == "observations":
            if frames:
                topic = OBS_TOPIC
            else:
                first = 1  # the reset observation lives in the start marker
        out = np.empty((stop - start, *spec.shape), spec.dtype)
        if start == stop:
            return out
        cids = [c for c, t in topics.items() if t == topic]
        if len(cids) != 1:
            return None
        cid = cids[0]
        if first and start == 0:
            obs0 = _reset_observation(mm, path, obs_spec)
            if obs0 is None:
                return None
            out[0] = obs0
        counts = [
            struct.unpack_from("<I", mm, c.index_offsets[cid] + 11)[0] // 16
            if cid in c.index_offsets
            else 0
            for c in chunks
        ]
        if sum(counts) + first != rows:
            return None
        codec = None if topic == OBS_TOPIC else step_codec(layout, not frames)
        images = ImageCodec(obs_spec) if topic == OBS_TOPIC else None
        lo = max(start, first) - first  # message range wanted
        hi = stop - first
        at = 0  # messages before this chunk
        for ref, n in zip(chunks, counts, strict=True):
            a, b = max(lo, at), min(hi, at + n)
            if a < b:
                data = _chunk_records(mm, ref.start, path)
                offs = _message_offsets(mm, ref.index_offsets[cid])[a - at : b - at]
                dest = out[a + first - start : b + first - start]
                _copy_messages(data, offs, dest, name, codec, images, path.name)
            at += n
            if at >= hi:
                break
        return out


def _copy_messages(
    data: bytes,
    offsets: np.ndarray,
    dest: np.ndarray,
    name: str,
    codec: StepCodec | None,
    images: ImageCodec | None,
    where: str = "an episode file",
) -> None:
    """Copy the rows of the messages at ``offsets`` of a chunk's records into ``dest``."""
    view = memoryview(data)
    if images is not None:
        flat = dest.reshape(len(dest), -1)
        nb = images.frame_bytes
        for k, o in enumerate(offsets.tolist()):
            msg = view[o + _MSG_HEAD :]
            at = images.data_offset(msg, f"a frame of {where}")
            flat[k] = np.frombuffer(msg, np.uint8, count=nb, offset=at)
        return
    assert codec is not None
    size = codec.message_size
    raw = np.frombuffer(data, np.uint8)
    picked = raw[(offsets[:, None].astype(np.int64) + _MSG_HEAD) + np.arange(size)]
    dest[:] = codec.decode(picked.tobytes(), len(offsets))[name]


def _reset_observation(mm: mmap.mmap, path: Path, spec: ArraySpec) -> np.ndarray | None:
    """The reset observation kept in the start marker (low-dimensional observations)."""
    off = len(_MAGIC)
    op, length = struct.unpack_from("<BQ", mm, off)
    off += 9 + length  # the header record
    op, length = struct.unpack_from("<BQ", mm, off)
    if op != _OP_METADATA:
        return None
    name, record = _parse_metadata(mm, off + 9)
    if name != START_MARKER or "reset_observation" not in record:
        return None
    raw = base64.b64decode(record["reset_observation"])
    if len(raw) != spec.row_bytes:
        raise IntegrityError(
            f"Expected a reset observation of {spec.row_bytes} bytes in {path.name}, got "
            f"{len(raw)}; run: demokit verify on the dataset"
        )
    return np.frombuffer(raw, spec.dtype).reshape(spec.shape)
