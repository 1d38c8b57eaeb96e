"""One episode in one MCAP file: the streaming sink and a fast, salvaging scanner.

File contents, in order:

1. ``demokit.episode_start`` metadata record (episode metadata, observation
   spec, and for low-dimensional observations the reset observation);
2. chunks of ``/step`` messages (``demokit.Step`` protobuf, one per step,
   observation after the step inline) and, for image observations,
   ``/observation`` messages (``foxglove.RawImage``, ``T + 1`` of them, the
   reset frame first);
   on request (:class:`FrameRenderer`), ``/render`` messages
   (``foxglove.CompressedImage``, ``T + 1`` PNG or JPEG frames drawn with the
   task's view, the reset frame first) that only Foxglove and other viewers
   read: demokit's readers skip them, and :func:`render_problem` checks them;
3. ``demokit.episode_end`` metadata record (final metadata, length, returns,
   checksum) -- its absence marks an interrupted episode;
4. the MCAP summary and footer.

Chunks are zstd-compressed, carry the CRC-32 of their uncompressed records
(as MCAP defines it, so any MCAP reader that validates CRCs checks them), and
are closed and flushed to the OS about once a second, so a killed writer
loses at most that much. The scanner reads the file as a linear sequence of
records, checks the CRC of every chunk that has one (files written before
chunk CRCs have 0 there: "not computed"; zstd's own frame checksum still
covers them), and stops at the first incomplete or damaged record, so it
reads complete files and salvages killed ones with the same code. It decodes
steps with numpy (see :mod:`demokit.datasets._protobuf`), not message by
message. Opcodes come from the ``mcap`` library; the records are laid out
here, a batch at a time.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import json
import mmap
import os
import struct
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from mcap.opcode import Opcode

from demokit._safe import parse_json, parse_json_object
from demokit._version import __version__
from demokit.datasets._files import write_all
from demokit.datasets._images import ImageError, check_header, decode_image
from demokit.datasets._protobuf import (
    COMPRESSED_FORMATS,
    COMPRESSED_IMAGE_SCHEMA_NAME,
    RAW_IMAGE_SCHEMA_NAME,
    STEP_SCHEMA_NAME,
    ImageCodec,
    StepCodec,
    compressed_image_schema,
    compressed_images,
    parse_compressed_image,
    raw_image_schema,
    step_codec,
)
from demokit.datasets._specs import ArraySpec, Layout, build_episode, unknown_array
from demokit.datasets._streaming import EpisodeSink
from demokit.datasets._sync import Syncer
from demokit.datasets.api import EpisodeInfo
from demokit.datasets.schema import SCHEMA_VERSION, Episode, EpisodeMetadata
from demokit.errors import DatasetError, IntegrityError

START_MARKER = "demokit.episode_start"
END_MARKER = "demokit.episode_end"
STEP_TOPIC = "/step"
OBS_TOPIC = "/observation"
#: The rendered frames' topic (``foxglove.CompressedImage``), on its own channel and schema id.
RENDER_TOPIC = "/render"
_RENDER_CHANNEL = 3
_MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER = int(Opcode.HEADER), int(Opcode.FOOTER)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX = (
    int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK_INDEX)
)  # fmt: skip
_OP_STATISTICS, _OP_METADATA = int(Opcode.STATISTICS), int(Opcode.METADATA)
_OP_METADATA_INDEX, _OP_SUMMARY_OFFSET = int(Opcode.METADATA_INDEX), int(Opcode.SUMMARY_OFFSET)
_OP_DATA_END = int(Opcode.DATA_END)
#: The only chunk compression written and read: zstd frames with their content checksum.
COMPRESSION = "zstd"


def _library() -> str:
    return f"demokit {__version__}"


_U8 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_COMP = struct.pack("<I", len(COMPRESSION)) + COMPRESSION.encode()  # the chunks' field
#: zstd level of episode chunks: level 1 compresses Pinball frames about as well as
#: level 3 (0.63 against 0.61 kB a frame) in well under half the time.
ZSTD_LEVEL = 1


_compressors = threading.local()


def _zstd_compressor(level: int = ZSTD_LEVEL) -> Any:
    """This thread's zstd compressor of ``level``: kept (a new one costs ~0.1 ms to warm)."""
    kept: dict[int, Any] | None = getattr(_compressors, "zstd", None)
    if kept is None:
        kept = _compressors.zstd = {}
    compressor = kept.get(level)
    if compressor is None:
        import zstandard

        compressor = kept[level] = zstandard.ZstdCompressor(level=level, write_checksum=True)
    return compressor


def _str(value: str) -> bytes:
    raw = value.encode()
    return struct.pack("<I", len(raw)) + raw


@functools.lru_cache(maxsize=256)
def _key(name: str) -> bytes:
    """:func:`_str` of a map key or record name (a few, used over and over)."""
    return _str(name)


def _map(data: Mapping[str, str]) -> bytes:
    body = b"".join([_key(k) + _str(v) for k, v in data.items()])
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _REC.pack(op, len(body)) + body


def _schema_record(sid: int, name: str, data: bytes) -> bytes:
    body = struct.pack("<H", sid) + _str(name) + _str("protobuf")
    return _record(_OP_SCHEMA, body + struct.pack("<I", len(data)) + data)


def _channel_record(cid: int, sid: int, topic: str, metadata: Mapping[str, str]) -> bytes:
    return _record(
        _OP_CHANNEL, struct.pack("<HH", cid, sid) + _str(topic) + _str("protobuf") + _map(metadata)
    )


@functools.lru_cache(maxsize=1)
def _head() -> bytes:
    """The magic and the header record every file starts with."""
    return _MAGIC + _record(_OP_HEADER, _str("") + _str(_library()))


@functools.lru_cache(maxsize=1)
def _image_declaration() -> tuple[bytes, bytes]:
    """The schema and channel records of the ``/observation`` frames (channel 1)."""
    schema = _schema_record(1, RAW_IMAGE_SCHEMA_NAME, raw_image_schema())
    return schema, _channel_record(1, 1, OBS_TOPIC, {})


@functools.lru_cache(maxsize=1)
def _render_declaration() -> tuple[bytes, bytes]:
    """The schema and channel records of the ``/render`` frames."""
    schema = _schema_record(
        _RENDER_CHANNEL, COMPRESSED_IMAGE_SCHEMA_NAME, compressed_image_schema()
    )
    return schema, _channel_record(_RENDER_CHANNEL, _RENDER_CHANNEL, RENDER_TOPIC, {})


class FrameRenderer(Protocol):
    """Draws an episode's frames for the ``/render`` topic as it is written.

    Attributes:
        image_format: ``"png"`` or ``"jpeg"``: what :meth:`frames` returns.
    """

    image_format: str

    def frames(self, arrays: Mapping[str, np.ndarray] | None) -> list[bytes]:
        """The encoded frames of the observations not drawn yet: the reset observation's
        on the first call, then one per step of ``arrays`` (a batch as
        :meth:`McapEpisodeSink.write_steps` gets it; ``None``: no steps)."""
        ...

    def close(self) -> None:
        """Release what drawing holds (a simulator)."""
        ...


#: Makes the renderer of one episode from its metadata and reset observation.
RenderFactory = Callable[[EpisodeMetadata, np.ndarray], FrameRenderer]


class _McapWriter:
    """A small MCAP writer for episode files: whole chunks built by the caller.

    The ``mcap`` package's writer builds chunks message by message in Python;
    here a batch of steps becomes one chunk whose records the sink lays out with
    numpy, so a batch costs a few Python calls, one CRC and one zstd compression
    (both release the GIL). The writer only lays records out: :meth:`take` hands
    what was laid out since the last call to the sink, which writes it to the
    file in one system call. The file is a standard MCAP file:
    header, data section (metadata records and chunks, each followed by its
    message indexes), data end with the data-section CRC, summary (schemas,
    channels, statistics, chunk and metadata indexes, summary offsets) with
    its CRC, and footer.
    """

    def __init__(self, level: int = ZSTD_LEVEL) -> None:
        self._parts: list[bytes] = []
        self._level = level
        self._pos = 0
        self._crc = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._start_time: int | None = None
        self._end_time = 0
        self._metadata_count = 0
        self._write(_head())

    def _write(self, *parts: bytes) -> None:
        crc = self._crc
        for part in parts:
            crc = zlib.crc32(part, crc)
            self._pos += len(part)
        self._crc = crc
        self._parts.extend(parts)

    def take(self) -> list[bytes]:
        """The records laid out since the last call, in file order."""
        parts, self._parts = self._parts, []
        return parts

    def declare(self, schema: bytes, channel: bytes, cid: int) -> bytes:
        """Take in a schema and a channel record; returns both, for the next chunk.

        Args:
            schema: A schema record (:func:`_schema_record`).
            channel: The record of channel ``cid`` on that schema (:func:`_channel_record`).
            cid: The channel's id.
        """
        self._schemas.append(schema)
        self._channels.append(channel)
        self._counts.setdefault(cid, 0)
        return schema + channel

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        rec = _record(_OP_METADATA, _key(name) + _map(data))
        self._metadata_indexes.append(
            _record(_OP_METADATA_INDEX, struct.pack("<QQ", self._pos, len(rec)) + _key(name))
        )
        self._metadata_count += 1
        self._write(rec)

    def add_chunk(
        self, records: Any, times: Mapping[int, np.ndarray], offsets: Mapping[int, np.ndarray]
    ) -> None:
        """Write one chunk of ``records`` (a bytes-like) and its message indexes.

        Args:
            records: The chunk's records back to back (schemas, channels, messages).
            times: Log times of each channel's messages, by channel id.
            offsets: Where each of those messages starts in ``records``.
        """
        raw = memoryview(records).cast("B")
        spans = {cid: (int(t.min()), int(t.max())) for cid, t in times.items() if len(t)}
        if not spans:
            return
        start = min(a for a, _ in spans.values())
        end = max(b for _, b in spans.values())
        # The chunk's CRC is the one MCAP readers check; zstd's own frame checksum
        # (XXH64) is checked only by the decompressors that look at it.
        crc = zlib.crc32(raw)
        data = _zstd_compressor(self._level).compress(raw)
        head = struct.pack("<QQQI", start, end, len(raw), crc) + _COMP + _U8.pack(len(data))
        chunk_start = self._pos
        chunk_len = 9 + len(head) + len(data)
        self._write(_REC.pack(_OP_CHUNK, len(head) + len(data)), head, data)
        index_start = self._pos
        index_offsets = {}
        indexes = []
        at = index_start
        for cid in spans:
            t = times[cid]
            pairs = np.empty((len(t), 2), "<u8")
            pairs[:, 0] = t
            pairs[:, 1] = offsets[cid]
            body = struct.pack("<HI", cid, pairs.nbytes) + pairs.tobytes()
            indexes.append(_record(_OP_MESSAGE_INDEX, body))
            index_offsets[cid] = at
            at += len(indexes[-1])
            self._counts[cid] = self._counts.get(cid, 0) + len(t)
        self._write(*indexes)
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        offsets_map = b"".join(struct.pack("<HQ", c, o) for c, o in index_offsets.items())
        self._chunk_indexes.append(
            _record(
                _OP_CHUNK_INDEX,
                struct.pack("<QQQQ", start, end, chunk_start, chunk_len)
                + struct.pack("<I", len(offsets_map))
                + offsets_map
                + _U8.pack(at - index_start)
                + _COMP
                + struct.pack("<QQ", len(data), len(raw)),
            )
        )

    def finish(self) -> None:
        """Lay out the data end, the summary and the footer."""
        self._write(_record(_OP_DATA_END, struct.pack("<I", self._crc)))
        summary_start = self._pos
        groups: list[tuple[int, list[bytes]]] = [
            (_OP_SCHEMA, self._schemas),
            (_OP_CHANNEL, self._channels),
            (_OP_STATISTICS, [self._statistics()]),
            (_OP_CHUNK_INDEX, self._chunk_indexes),
            (_OP_METADATA_INDEX, self._metadata_indexes),
        ]
        parts: list[bytes] = []
        offsets: list[bytes] = []
        at = summary_start
        for op, recs in groups:
            if not recs:
                continue
            size = sum(len(r) for r in recs)
            offsets.append(_record(_OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, size)))
            parts += recs
            at += size
        summary_offset_start = at
        parts += offsets
        summary = b"".join(parts)
        tail = struct.pack("<BQQQ", _OP_FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(tail, zlib.crc32(summary))
        self._parts += (summary, tail + struct.pack("<I", summary_crc) + _MAGIC)

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        body = (
            struct.pack(
                "<QHIIIIQQ",
                sum(self._counts.values()),
                len(self._schemas),
                len(self._channels),
                0,
                self._metadata_count,
                len(self._chunk_indexes),
                self._start_time or 0,
                self._end_time,
            )
            + struct.pack("<I", len(counts))
            + counts
        )
        return _record(_OP_STATISTICS, body)


_MSG = struct.Struct("<BQHIQQ")  # message record header: op, length, channel, sequence, times
_MSG_HEAD = _MSG.size
#: The fields of a message record's header, as numpy lays them out ("." keeps them
#: apart from the protobuf field names, which have none).
_MSG_FIELDS: tuple[tuple[str, str, int], ...] = (
    ("mcap.op", "u1", 0), ("mcap.length", "<u8", 1), ("mcap.channel", "<u2", 9),
    ("mcap.sequence", "<u4", 11), ("mcap.log_time", "<u8", 15), ("mcap.publish_time", "<u8", 23),
)  # fmt: skip


@dataclass(frozen=True)
class _StepRecords:
    """How the step messages of one layout become message records (built once a layout).

    Attributes:
        dtype: A record: the message header's fields, then the codec's fields.
        template: One record's bytes with everything constant set (opcode, length,
            channel id, the protobuf keys and lengths).
        schema: The step schema's record.
        channel: The step channel's record (the layout in its metadata).
    """

    dtype: np.dtype
    template: np.ndarray
    schema: bytes
    channel: bytes


@functools.lru_cache(maxsize=64)
def _step_records(codec: StepCodec, cid: int) -> _StepRecords:
    """The :class:`_StepRecords` of ``codec``'s messages on channel ``cid``."""
    fields = codec.dtype.fields
    assert fields is not None
    names = [n for n, _, _ in _MSG_FIELDS] + list(fields)
    formats = [f for _, f, _ in _MSG_FIELDS] + [fields[n][0] for n in fields]
    offsets = [o for _, _, o in _MSG_FIELDS] + [_MSG_HEAD + fields[n][1] for n in fields]
    itemsize = _MSG_HEAD + codec.message_size
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})
    row = np.zeros(1, dtype)
    row["mcap.op"] = _OP_MESSAGE
    row["mcap.length"] = itemsize - 9
    row["mcap.channel"] = cid
    row.view(np.uint8)[_MSG_HEAD:] = codec.template().view(np.uint8)
    layout = {"layout": codec.layout.to_json()}
    return _StepRecords(
        dtype=dtype,
        template=row.view(np.uint8),
        schema=_schema_record(cid, STEP_SCHEMA_NAME, codec.schema),
        channel=_channel_record(cid, cid, STEP_TOPIC, layout),
    )


class McapEpisodeSink(EpisodeSink):
    """Streams one episode into ``path`` (created at once; it must not exist).

    Each batch of steps becomes one chunk, handed to the OS before
    :meth:`write_steps` returns (the last one with the end marker, by
    :meth:`finish`). The start marker waits in memory for the first batch (so a
    whole episode costs one ``write`` of the file), unless :attr:`flush_start`
    asks for it at once (a streamed episode, see there).
    """

    serial_on_few_cores = True
    #: Write the start marker at once (a streamed episode: a file killed before its first
    #: batch then still shows it is demokit's, so recovery may remove it; see
    #: :func:`written_by_demokit`). A whole episode keeps its single write.
    flush_start = False

    def __init__(
        self, path: Path, level: int = ZSTD_LEVEL, render: RenderFactory | None = None
    ) -> None:
        # Written through its descriptor, whole batches at a time (a buffered file
        # object would add system calls).
        self.path = path
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError as exc:
            raise DatasetError(
                f"Expected no episode file {path.name} for a new episode, got one; "
                "use a new episode id"
            ) from exc
        self._writer = _McapWriter(level)
        self._step_channel = 0
        self._codec: StepCodec | None = None
        self._records: _StepRecords | None = None
        self._images: ImageCodec | None = None
        self._obs_channel = 0
        self._steps = 0
        self._layout_json = ""
        self._prefix = b""  # schema and channel records for the next chunk
        self._chunk: np.ndarray | None = None
        self._frame_dtype: np.dtype | None = None
        self._step_record_at = 0
        self._render = render
        self._renderer: FrameRenderer | None = None
        self._rendered = 0
        self._t0 = 0.0

    def _flush(self) -> None:
        """Write what the MCAP writer laid out since the last flush."""
        write_all(self._fd, self._writer.take(), self.path)

    def start(self, metadata: EpisodeMetadata, obs_spec: ArraySpec, obs0: np.ndarray) -> None:
        record = {
            "schema_version": SCHEMA_VERSION,
            "metadata": metadata.to_json(),
            "observation_spec": _spec_json(obs_spec),
        }
        w = self._writer
        if obs_spec.is_frame:
            self._images = ImageCodec(obs_spec)
            self._obs_channel = 1
        else:
            record["reset_observation"] = base64.b64encode(obs0.tobytes()).decode()
        w.add_metadata(START_MARKER, record)
        if self._render is not None:
            if self._images is not None:
                raise DatasetError(
                    f"Expected a task without stored frames for a rendered topic, got "
                    f"{metadata.task_id}, whose frames are already in {OBS_TOPIC}; "
                    "record it without --render"
                )
            self._renderer = self._render(metadata, obs0)
            self._t0 = metadata.start_time or time.time()
            self._prefix = w.declare(*_render_declaration(), _RENDER_CHANNEL)
        if self._images is not None:
            prefix = w.declare(*_image_declaration(), 1)
            t0 = metadata.start_time or time.time()
            msg = self._images.encode(obs0, t0)
            head = _MSG.pack(_OP_MESSAGE, 22 + len(msg), 1, 0, _ns(t0), _ns(t0))
            w.add_chunk(prefix + head + msg, {1: np.array([_ns(t0)])}, {1: np.array([len(prefix)])})
        if self.flush_start:
            self._flush()

    def _declare(self, layout: Layout) -> None:
        sid = self._obs_channel + 1
        # Both cached: a writer's episodes share one layout object, whose hash is kept.
        self._codec = step_codec(layout, inline_observations=self._images is None)
        self._records = _step_records(self._codec, sid)
        self._layout_json = self._codec.layout.to_json()  # (an equal layout's, kept)
        self._step_channel = sid
        self._prefix += self._writer.declare(self._records.schema, self._records.channel, sid)

    def write_steps(self, layout: Layout, arrays: Mapping[str, np.ndarray]) -> None:
        if self._codec is None:
            self._declare(layout)
        assert self._codec is not None and self._records is not None
        n = len(arrays["actions"])
        if n == 0:
            return
        times = (np.asarray(arrays["timestamps"], np.float64) * 1e9).astype(np.int64)
        seq = self._steps + 1
        prefix, self._prefix = self._prefix, b""
        p = len(prefix)
        step = self._step_channel
        images = self._images
        if images is None:
            # Every record is the template with the step's values written over it.
            plan = self._records
            size = plan.dtype.itemsize
            buf = self._buffer(p + n * size)
            buf[:p] = np.frombuffer(prefix, np.uint8)
            buf[p:].reshape(n, size)[:] = plan.template
            rec = buf[p:].view(plan.dtype)
            rec["mcap.sequence"] = np.arange(seq, seq + n, dtype=np.uint32)
            rec["mcap.log_time"] = times
            rec["mcap.publish_time"] = times
            self._codec.fill(rec, arrays, self._steps)
            step_at = np.arange(p, p + n * size, size, dtype=np.int64)
            if self._renderer is None:
                self._writer.add_chunk(buf, {step: times}, {step: step_at})
            else:
                records, rtimes, rat = self._render_records(arrays, p + n * size)
                self._writer.add_chunk(
                    b"".join([buf.data, *records]),
                    {step: times, _RENDER_CHANNEL: rtimes},
                    {step: step_at, _RENDER_CHANNEL: rat},
                )
        else:
            size = self._codec.message_size
            msgs = self._codec.encode(arrays, self._steps).view(np.uint8).reshape(n, size)
            rec_dtype = self._frame_records(images)
            buf = self._buffer(p + n * rec_dtype.itemsize)
            buf[:p] = np.frombuffer(prefix, np.uint8)
            rec = buf[p:].view(rec_dtype)
            obs_ch = self._obs_channel
            sequence = np.arange(seq, seq + n, dtype=np.uint32)
            for part, channel in (("o", obs_ch), ("s", step)):
                rec[f"{part}_op"] = _OP_MESSAGE
                rec[f"{part}_channel"] = channel
                rec[f"{part}_sequence"] = sequence
                rec[f"{part}_log_time"] = times
                rec[f"{part}_publish_time"] = times
            split = self._step_record_at  # where the step's record starts in the pair
            rec["o_length"] = split - 9
            rec["s_length"] = rec_dtype.itemsize - split - 9
            rec["o_head"] = images.heads(arrays["timestamps"])
            rec["o_pix"] = np.ascontiguousarray(arrays["observations"]).reshape(n, -1)
            rec["s_data"] = msgs
            at = p + rec_dtype.itemsize * np.arange(n, dtype=np.int64)
            self._writer.add_chunk(
                buf,
                {obs_ch: times, step: times},
                {obs_ch: at, step: at + split},
            )
        self._steps += n
        if self.flush_steps:  # (not while finishing: the end marker's flush follows)
            self._flush()

    def _render_records(
        self, arrays: Mapping[str, np.ndarray] | None, at: int
    ) -> tuple[list[bytes], np.ndarray, np.ndarray]:
        """The ``/render`` message records of the frames not drawn yet, laid from ``at``.

        Returns the records, their log times and their offsets in the chunk.
        """
        assert self._renderer is not None
        images = self._renderer.frames(arrays)
        stamps = [] if self._rendered else [self._t0]
        if arrays is not None:
            stamps += np.asarray(arrays["timestamps"], np.float64).tolist()
        if len(images) != len(stamps):
            raise DatasetError(
                f"Expected {len(stamps)} rendered frames for {self.path.name}, got {len(images)}"
            )
        messages = compressed_images(
            images, self._renderer.image_format, np.asarray(stamps), "render"
        )
        times = np.array([_ns(t) for t in stamps], np.int64)
        records: list[bytes] = []
        offsets = np.empty(len(messages), np.int64)
        for k, msg in enumerate(messages):
            seq = self._rendered + k
            records.append(
                _MSG.pack(_OP_MESSAGE, 22 + len(msg), _RENDER_CHANNEL, seq, times[k], times[k])
                + msg
            )
            offsets[k] = at
            at += len(records[-1])
        self._rendered += len(messages)
        return records, times, offsets

    def _close_renderer(self) -> None:
        renderer, self._renderer = self._renderer, None
        if renderer is not None:
            renderer.close()

    def _frame_records(self, images: ImageCodec) -> np.dtype:
        """The dtype of a frame's message record followed by its step's message record."""
        if self._frame_dtype is None:
            assert self._codec is not None
            names: list[str] = []
            formats: list[Any] = []
            offsets: list[int] = []
            pos = 0
            for part, payload in (
                ("o", [("head", images.head_size), ("pix", images.frame_bytes)]),
                ("s", [("data", self._codec.message_size)]),
            ):
                fields: list[tuple[str, Any, int]] = [
                    ("op", "u1", 1), ("length", "<u8", 8), ("channel", "<u2", 2),
                    ("sequence", "<u4", 4), ("log_time", "<u8", 8), ("publish_time", "<u8", 8),
                ]  # fmt: skip
                fields += [(name, (np.uint8, (size,)), size) for name, size in payload]
                for name, fmt, size in fields:
                    names.append(f"{part}_{name}")
                    formats.append(fmt)
                    offsets.append(pos)
                    pos += size
            self._frame_dtype = np.dtype(
                {"names": names, "formats": formats, "offsets": offsets, "itemsize": pos}
            )
            self._step_record_at = offsets[names.index("s_op")]
        return self._frame_dtype

    def _buffer(self, size: int) -> np.ndarray:
        """``size`` bytes to lay a chunk out in, reused from batch to batch.

        Reusing touched memory spares a page fault per 4 KiB of frames.
        """
        if self._chunk is None or len(self._chunk) < size:
            self._chunk = np.empty(size, np.uint8)
        return self._chunk[:size]

    def declare_layout(self, layout: Layout) -> None:
        if self._codec is None:
            self._declare(layout)

    def finish(self, info: EpisodeInfo) -> None:
        if self._renderer is not None:
            try:
                if not self._rendered:  # no steps: the reset frame alone
                    prefix, self._prefix = self._prefix, b""
                    records, times, at = self._render_records(None, len(prefix))
                    self._writer.add_chunk(
                        b"".join([prefix, *records]),
                        {_RENDER_CHANNEL: times},
                        {_RENDER_CHANNEL: at},
                    )
            finally:
                self._close_renderer()
        self._writer.add_metadata(
            END_MARKER,
            {
                "metadata": info.metadata.to_json(),
                "length": str(info.length),
                "proxy_return": repr(info.proxy_return),
                "true_return": repr(info.true_return),
                "checksum": info.checksum,
                "layout": self._layout_json,
            },
        )
        self._writer.finish()
        self._flush()
        self._close_finished()

    def _close_finished(self) -> None:
        """Close the finished file: fsynced now, or by :attr:`syncer` soon."""
        fd, self._fd = self._fd, -1
        if self.syncer is None:
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        else:
            self.syncer.add_file(fd, self.path, take=True)

    def discard(self) -> None:
        try:
            self._close_renderer()
            self._close()
        finally:
            self.path.unlink(missing_ok=True)

    def release(self) -> None:
        """Write what is laid out and close the file, for the next writer to salvage."""
        try:
            self._close_renderer()
            self._flush()
        finally:
            self._close()

    def _close(self) -> None:
        fd, self._fd = self._fd, -1
        if fd >= 0:
            os.close(fd)


@functools.lru_cache(maxsize=64)
def _spec_json(spec: ArraySpec) -> str:
    return json.dumps(spec.to_json())


def _ns(t: float) -> int:
    return int(t * 1e9)


def write_episode_file(
    path: Path,
    episode: Episode,
    layout: Layout,
    checksum: str,
    level: int = ZSTD_LEVEL,
    syncer: Syncer | None = None,
    render: RenderFactory | None = None,
) -> EpisodeInfo:
    """Write a whole episode to ``path`` via a temporary file and ``os.replace``.

    The file is on disk before it replaces ``path``, or, with ``syncer``, soon after.
    With ``render``, its frames are drawn into the ``/render`` topic too.
    """
    tmp = path.with_name(path.name + ".tmp")
    if written_by_demokit(tmp, path.name):  # left by a killed write of this episode
        tmp.unlink()
    sink = McapEpisodeSink(tmp, level, render)  # any other file of that name is refused, kept
    sink.syncer = syncer
    info = EpisodeInfo(
        metadata=episode.metadata,
        length=episode.length,
        proxy_return=episode.proxy_return,
        true_return=episode.true_return,
        checksum=checksum,
        location=path.name,
    )
    sink.write_episode(episode, layout, info)
    os.replace(tmp, path)
    return info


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
    (their headers read by :mod:`demokit.datasets._images`); the first and the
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

    Every image goes through :func:`demokit.datasets._images.decode_image`.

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
