"""One episode in one MCAP file, written: the streaming sink and the whole-episode writer.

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
loses at most that much. :mod:`demokit.datasets.mcap._scanner` reads them
back. Opcodes come from the ``mcap`` library; the records are laid out here,
a batch at a time.
"""

from __future__ import annotations

import base64
import functools
import json
import os
import struct
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from demokit.datasets.core._files import write_all
from demokit.datasets.core._specs import ArraySpec, Layout
from demokit.datasets.core._streaming import EpisodeSink
from demokit.datasets.core._sync import Syncer
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import SCHEMA_VERSION, Episode, EpisodeMetadata
from demokit.datasets.mcap._protobuf import (
    COMPRESSED_IMAGE_SCHEMA_NAME,
    RAW_IMAGE_SCHEMA_NAME,
    STEP_SCHEMA_NAME,
    ImageCodec,
    StepCodec,
    compressed_image_schema,
    compressed_images,
    raw_image_schema,
    step_codec,
)
from demokit.datasets.mcap._records import (
    _COMP,
    _MAGIC,
    _MSG,
    _MSG_FIELDS,
    _MSG_HEAD,
    _OP_CHANNEL,
    _OP_CHUNK,
    _OP_CHUNK_INDEX,
    _OP_DATA_END,
    _OP_FOOTER,
    _OP_HEADER,
    _OP_MESSAGE,
    _OP_MESSAGE_INDEX,
    _OP_METADATA,
    _OP_METADATA_INDEX,
    _OP_SCHEMA,
    _OP_STATISTICS,
    _OP_SUMMARY_OFFSET,
    _REC,
    _RENDER_CHANNEL,
    _U8,
    END_MARKER,
    OBS_TOPIC,
    RENDER_TOPIC,
    START_MARKER,
    STEP_TOPIC,
    ZSTD_LEVEL,
    _compressors,
    _library,
)
from demokit.datasets.mcap._scanner import written_by_demokit
from demokit.errors import DatasetError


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
