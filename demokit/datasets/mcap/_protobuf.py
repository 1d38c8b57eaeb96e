"""Protobuf encodings of steps and frames, written and read with numpy.

Every step of an episode becomes one ``demokit.Step`` protobuf message whose
schema is generated from the episode's layout. Every field is always present
and has a fixed size, so all messages of an episode have the same bytes
layout: a batch of steps is encoded (and decoded) as one numpy structured
array, and any protobuf reader (Foxglove included) decodes the messages with
the schema stored in the file. Image observations go into
``foxglove.RawImage`` messages instead.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, timestamp_pb2

from demokit.datasets.core._specs import ArraySpec, Layout
from demokit.errors import DatasetError

_F = descriptor_pb2.FieldDescriptorProto

#: numpy kind+size -> (protobuf type, wire type, numpy storage dtype)
_STORAGE: dict[str, tuple[int, int, str]] = {
    "f8": (_F.TYPE_DOUBLE, 1, "<f8"),
    "f4": (_F.TYPE_FLOAT, 5, "<f4"),
    "f2": (_F.TYPE_FLOAT, 5, "<f4"),
    "i8": (_F.TYPE_SFIXED64, 1, "<i8"),
    "u8": (_F.TYPE_FIXED64, 1, "<u8"),
    "i4": (_F.TYPE_SFIXED32, 5, "<i4"),
    "i2": (_F.TYPE_SFIXED32, 5, "<i4"),
    "i1": (_F.TYPE_SFIXED32, 5, "<i4"),
    "u4": (_F.TYPE_FIXED32, 5, "<u4"),
    "u2": (_F.TYPE_FIXED32, 5, "<u4"),
    "u1": (_F.TYPE_FIXED32, 5, "<u4"),
    "b1": (_F.TYPE_BOOL, 0, "u1"),
}

STEP_SCHEMA_NAME = "demokit.Step"
RAW_IMAGE_SCHEMA_NAME = "foxglove.RawImage"
_IMAGE_ENCODINGS = {1: "mono8", 3: "rgb8", 4: "rgba8"}


def varint(value: int) -> bytes:
    """Protobuf base-128 varint of a non-negative integer."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _field_name(name: str, taken: set[str]) -> str:
    base = re.sub(r"\W", "_", name) or "_"
    if base[0].isdigit():
        base = "_" + base
    candidate, k = base, 1
    while candidate in taken:
        k += 1
        candidate = f"{base}_{k}"
    taken.add(candidate)
    return candidate


@dataclass(frozen=True)
class _Field:
    store_name: str  # "actions", "channel:x", "observations", "timestamps", "step", "implicit"
    proto_name: str
    number: int
    proto_type: int
    spec: ArraySpec
    storage: np.dtype


class StepCodec:
    """Encodes batches of steps as fixed-size ``demokit.Step`` messages and back.

    Args:
        layout: The episode's layout.
        inline_observations: Whether observations travel in the step message
            (low-dimensional) or in separate image messages.
    """

    def __init__(self, layout: Layout, inline_observations: bool) -> None:
        self.layout = layout
        self.inline_observations = inline_observations
        taken: set[str] = set()
        fields: list[_Field] = []

        def add(store: str, proto_name: str, number: int, spec: ArraySpec) -> None:
            key = spec.dtype.kind + str(spec.dtype.itemsize)
            if key not in _STORAGE:
                raise DatasetError(f"Expected a storable dtype for {store}, got {spec.dtype}")
            ptype, _, storage = _STORAGE[key]
            name = _field_name(proto_name, taken)
            fields.append(_Field(store, name, number, ptype, spec, np.dtype(storage)))

        f8 = ArraySpec(np.dtype("<f8"), ())
        add("timestamps", "timestamp", 1, f8)
        add("step", "step", 2, ArraySpec(np.dtype("<u8"), ()))
        if inline_observations:
            add("observations", "observation", 3, layout.specs["observations"])
        add("actions", "action", 4, layout.specs["actions"])
        add("proxy_rewards", "proxy_reward", 5, f8)
        add("true_rewards", "true_reward", 6, f8)
        add("implicit", "implicit_reward", 7, f8)
        add("terminated", "terminated", 8, layout.specs["terminated"])
        add("truncated", "truncated", 9, layout.specs["truncated"])
        for k, cname in enumerate(layout.channel_names):
            add(f"channel:{cname}", cname, 16 + k, layout.specs[f"channel:{cname}"])
        self.fields = fields

        names: list[str] = []
        formats: list[Any] = []
        offsets: list[int] = []
        self._prefixes: list[tuple[str, np.ndarray]] = []
        pos = 0
        for f in fields:
            count = math.prod(f.spec.shape)
            _, wire, _ = _STORAGE[f.spec.dtype.kind + str(f.spec.dtype.itemsize)]
            if f.spec.shape:
                prefix = varint(f.number << 3 | 2) + varint(count * f.storage.itemsize)
                fmt: Any = (f.storage, (count,))
            else:
                prefix = varint(f.number << 3 | wire)
                fmt = f.storage
            pname = f"_p{f.number}"
            names += [pname, f.proto_name]
            formats += [(np.uint8, (len(prefix),)), fmt]
            offsets += [pos, pos + len(prefix)]
            self._prefixes.append((pname, np.frombuffer(prefix, np.uint8)))
            pos += len(prefix) + count * f.storage.itemsize
        self.dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": pos}
        )
        self.message_size = pos

    def encode(self, arrays: Mapping[str, np.ndarray], first_step: int) -> np.ndarray:
        """A structured array of ``n`` messages (``.tobytes()`` gives their bytes back to back).

        ``arrays["observations"]`` holds the observations *after* each step.
        """
        rec = np.empty(len(arrays["actions"]), self.dtype)
        for pname, prefix in self._prefixes:
            rec[pname] = prefix
        self.fill(rec, arrays, first_step)
        return rec

    def template(self) -> np.ndarray:
        """One message with its constant bytes (field keys and lengths) set, values zero."""
        rec = np.zeros(1, self.dtype)
        for pname, prefix in self._prefixes:
            rec[pname] = prefix
        return rec

    def fill(self, rec: np.ndarray, arrays: Mapping[str, np.ndarray], first_step: int) -> None:
        """Write the values of ``n`` steps into ``rec``, whose constant bytes are set.

        ``rec`` is a structured array with this codec's value fields (its dtype,
        or a wider record holding them, as the mcap sink lays out).
        """
        n = len(arrays["actions"])
        for f in self.fields:
            if f.store_name == "step":
                value: np.ndarray = np.arange(first_step, first_step + n, dtype=np.uint64)
            elif f.store_name == "implicit":
                value = arrays["true_rewards"] - arrays["proxy_rewards"]
            else:
                value = arrays[f.store_name]
            rec[f.proto_name] = value.reshape(n, math.prod(f.spec.shape)) if f.spec.shape else value

    def decode(self, data: bytes | bytearray | memoryview, count: int) -> dict[str, np.ndarray]:
        """Arrays by store name from ``count`` messages laid back to back."""
        rec = np.frombuffer(data, self.dtype, count=count)
        out: dict[str, np.ndarray] = {}
        for f in self.fields:
            if f.store_name in ("step", "implicit"):
                continue
            col = rec[f.proto_name]
            out[f.store_name] = np.ascontiguousarray(col, dtype=f.spec.dtype).reshape(
                count, *f.spec.shape
            )
        return out

    @functools.cached_property
    def schema(self) -> bytes:
        """The ``FileDescriptorSet`` of ``demokit.Step`` for this layout."""
        fdp = descriptor_pb2.FileDescriptorProto(
            name="demokit/step.proto", package="demokit", syntax="proto3"
        )
        msg = fdp.message_type.add(name="Step")
        for f in self.fields:
            label = _F.LABEL_REPEATED if f.spec.shape else _F.LABEL_OPTIONAL
            msg.field.add(name=f.proto_name, number=f.number, type=f.proto_type, label=label)
        return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


@functools.lru_cache(maxsize=64)
def step_codec(layout: Layout, inline_observations: bool) -> StepCodec:
    """A cached :class:`StepCodec` (reading many episodes of one layout builds it once)."""
    return StepCodec(layout, inline_observations)


def _foxglove_schema(name: str, fields: list[tuple[str, int, int]]) -> bytes:
    """The ``FileDescriptorSet`` of ``foxglove.<name>``: a timestamp (field 1), then ``fields``
    (name, number, type), as Foxglove numbers them."""
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fdp = descriptor_pb2.FileDescriptorProto(
        name=f"foxglove/{name}.proto",
        package="foxglove",
        syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )
    msg = fdp.message_type.add(name=name)
    opt = _F.LABEL_OPTIONAL
    msg.field.add(
        name="timestamp", number=1, type=_F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp",
        label=opt,
    )  # fmt: skip
    for field_name, number, ftype in fields:
        msg.field.add(name=field_name, number=number, type=ftype, label=opt)
    return descriptor_pb2.FileDescriptorSet(file=[ts, fdp]).SerializeToString()


def raw_image_schema() -> bytes:
    """The ``FileDescriptorSet`` of ``foxglove.RawImage`` (field numbers as Foxglove's)."""
    return _foxglove_schema(
        "RawImage",
        [
            ("frame_id", 7, _F.TYPE_STRING),
            ("width", 2, _F.TYPE_FIXED32),
            ("height", 3, _F.TYPE_FIXED32),
            ("encoding", 4, _F.TYPE_STRING),
            ("step", 5, _F.TYPE_FIXED32),
            ("data", 6, _F.TYPE_BYTES),
        ],
    )


COMPRESSED_IMAGE_SCHEMA_NAME = "foxglove.CompressedImage"
#: The ``format`` of a compressed image by the signature its bytes start with.
COMPRESSED_FORMATS: dict[str, str] = {"png": "PNG", "jpeg": "JPEG"}


def compressed_image_schema() -> bytes:
    """The ``FileDescriptorSet`` of ``foxglove.CompressedImage`` (field numbers as Foxglove's)."""
    return _foxglove_schema(
        "CompressedImage",
        [
            ("frame_id", 4, _F.TYPE_STRING),
            ("data", 2, _F.TYPE_BYTES),
            ("format", 3, _F.TYPE_STRING),
        ],
    )


def compressed_images(
    images: list[bytes], image_format: str, timestamps: np.ndarray, frame_id: str
) -> list[bytes]:
    """``foxglove.CompressedImage`` messages of encoded ``images`` (one per timestamp).

    Args:
        images: The encoded images (``image_format``'s bytes).
        image_format: ``"png"`` or ``"jpeg"``.
        timestamps: Each image's time, in seconds since 1970.
        frame_id: The frame the images show (Foxglove's ``frame_id``).
    """
    if image_format not in COMPRESSED_FORMATS:
        raise DatasetError(
            f"Expected an image format in {sorted(COMPRESSED_FORMATS)}, got {image_format!r}"
        )
    if len(images) != len(timestamps):
        raise DatasetError(
            f"Expected one timestamp per image, got {len(timestamps)} for {len(images)}"
        )
    tail = b"\x22" + varint(len(frame_id)) + frame_id.encode()
    tail += b"\x1a" + varint(len(image_format)) + image_format.encode()
    stamps = timestamp_fields(timestamps)
    return [
        b"".join((stamps[k].tobytes(), tail, b"\x12", varint(len(image)), image))
        for k, image in enumerate(images)
    ]


def parse_compressed_image(
    message: bytes | memoryview, where: str = "an episode file"
) -> tuple[str, bytes, float]:
    """The ``format``, image bytes and time of one ``foxglove.CompressedImage`` message.

    Only the message's structure is read here; the image bytes are checked and
    decoded by :mod:`demokit.datasets.core._images` alone.

    Raises:
        DatasetError: Not such a message (a field cut off, no image, a format other
            than ``png`` or ``jpeg``).
    """
    fields = _walk(message, where)
    image = fields.get(2)
    fmt = fields.get(3)
    if not isinstance(image, bytes) or not image:
        raise DatasetError(
            f"Expected image bytes (field 2) in a foxglove.CompressedImage message of {where}, "
            "got none; the file is damaged or was not written by demokit"
        )
    name = fmt.decode("ascii", "replace") if isinstance(fmt, bytes) else ""
    if name not in COMPRESSED_FORMATS:
        raise DatasetError(
            f"Expected format png or jpeg in a foxglove.CompressedImage message of {where}, got "
            f"{name[:32]!r}; the file is damaged or was not written by demokit"
        )
    seconds = 0.0
    stamp = fields.get(1)
    if isinstance(stamp, bytes):
        inner = _walk(stamp, where)
        sec, nanos = inner.get(1, 0), inner.get(2, 0)
        if isinstance(sec, int) and isinstance(nanos, int):
            seconds = sec + nanos * 1e-9
    return name, image, seconds


def _walk(message: bytes | memoryview, where: str) -> dict[int, int | bytes]:
    """The fields of a whole protobuf message by number (the last of a repeated one):
    varints and fixed-size fields as ints, length-delimited ones as bytes.

    Raises:
        DatasetError: A field cut off, or of a wire type protobuf does not have.
    """
    fields, stop = _fields(message)
    n = len(message)
    if stop is None:
        out: dict[int, int | bytes] = {}
        for number, value in fields.items():
            if isinstance(value, tuple):
                start, length = value
                if start + length > n:
                    stop = f"field {number} cut off ({length} bytes from byte {start} of {n})"
                    break
                out[number] = bytes(message[start : start + length])
            else:
                out[number] = value
        else:
            return out
    raise DatasetError(
        f"Expected whole protobuf fields in a message of {where}, got {stop}; "
        "the file is damaged or was not written by demokit"
    )


def _fields(message: bytes | memoryview) -> tuple[dict[int, int | tuple[int, int]], str | None]:
    """Walk a protobuf message's fields: by number (the last of a repeated one), varints
    and fixed-size fields as ints, length-delimited ones as ``(start, length)`` (not checked
    against the message's end).

    Returns the fields read and, where the walk stopped early, why (a field cut off, a
    wire type protobuf does not have); ``None`` when it read to the end.
    """
    found: dict[int, int | tuple[int, int]] = {}
    pos, n = 0, len(message)
    try:
        while pos < n:
            key, pos = _read_varint(message, pos)
            number, wire = key >> 3, key & 7
            if wire == 0:
                found[number], pos = _read_varint(message, pos)
            elif wire in (1, 5):
                size = 8 if wire == 1 else 4
                if pos + size > n:
                    return found, f"field {number} cut off at byte {n}"
                found[number] = int.from_bytes(message[pos : pos + size], "little")
                pos += size
            elif wire == 2:
                length, pos = _read_varint(message, pos)
                found[number] = (pos, length)
                pos += length
            else:
                return found, f"wire type {wire} at byte {pos}"
    except IndexError:  # a varint cut off at the end
        return found, f"a varint cut off at byte {n}"
    return found, None


def timestamp_fields(timestamps: np.ndarray) -> np.ndarray:
    """Field 1 (a ``google.protobuf.Timestamp``) of each time, 14 bytes a row.

    The timestamp's ``seconds`` and ``nanos`` are always written, as 5-byte
    varints (padded with continuation bytes where the value is smaller, as
    protobuf parsers accept), so the field has one size whatever the time.

    Raises:
        DatasetError: A time before 1970 or too far ahead (not wall-clock seconds).
    """
    ts = np.asarray(timestamps, np.float64).reshape(-1)
    sec = np.floor(ts).astype(np.int64)
    nanos = np.rint((ts - sec) * 1e9).astype(np.int64)
    carry = nanos >= 1_000_000_000
    sec += carry
    nanos -= carry * 1_000_000_000
    if len(ts) and (int(sec.min()) < 0 or int(sec.max()) >= 1 << 35):
        raise DatasetError(
            f"Expected frame timestamps in seconds since 1970, got {float(ts.min())} to "
            f"{float(ts.max())}; store wall-clock times"
        )
    out = np.empty((len(ts), 14), np.uint8)
    out[:, 0], out[:, 1], out[:, 2], out[:, 8] = 0x0A, 12, 0x08, 0x10
    for k in range(5):
        more = 0x80 if k < 4 else 0
        out[:, 3 + k] = (sec >> (7 * k)) & 0x7F | more
        out[:, 9 + k] = (nanos >> (7 * k)) & 0x7F | more
    return out


class ImageCodec:
    """``foxglove.RawImage`` messages for one image shape."""

    def __init__(self, spec: ArraySpec) -> None:
        h, w = spec.shape[:2]
        c = spec.shape[2] if len(spec.shape) == 3 else 1
        self.spec = spec
        self.frame_bytes = h * w * c
        self.encoding = _IMAGE_ENCODINGS[c]
        encoding = self.encoding.encode()
        # fields after the timestamp: width, height, encoding, step, frame_id, data header
        self._tail = (
            b"\x15" + int(w).to_bytes(4, "little")
            + b"\x1d" + int(h).to_bytes(4, "little")
            + b"\x22" + varint(len(encoding)) + encoding
            + b"\x2d" + int(w * c).to_bytes(4, "little")
            + b"\x3a\x03obs"
            + b"\x32" + varint(self.frame_bytes)
        )  # fmt: skip

    @property
    def head_size(self) -> int:
        """Bytes of a message before its pixels (the same for every frame)."""
        return 2 + 12 + len(self._tail)

    def heads(self, timestamps: np.ndarray) -> np.ndarray:
        """The bytes before the pixels of each frame's message, one row per timestamp.

        The timestamp is :func:`timestamp_fields`' (always the same size), so every
        message of an episode has the same size and a batch of them is laid out
        with numpy.
        """
        stamps = timestamp_fields(timestamps)
        out = np.empty((len(stamps), self.head_size), np.uint8)
        out[:, :14] = stamps
        out[:, 14:] = np.frombuffer(self._tail, np.uint8)
        return out

    def encode(self, frame: np.ndarray, timestamp: float) -> bytes:
        head = self.heads(np.array([timestamp]))[0].tobytes()
        return head + np.ascontiguousarray(frame).tobytes()

    def data_offset(self, message: bytes | memoryview, where: str = "an episode file") -> int:
        """Where the pixel bytes start in an encoded message, after checking that it is a
        raw frame of this codec's width, height and encoding.

        The frames demokit writes all have the head :meth:`heads` makes, checked in one
        comparison; any other message is walked field by field. Frames are stored raw:
        a message of another encoding (``jpeg``, ``png``, anything) is refused, never
        decoded.

        Raises:
            DatasetError: Not such a frame (another encoding or size, or damaged).
        """
        head = self.head_size
        if message[:2] == b"\x0a\x0c" and message[14:head] == self._tail:
            return head
        fields, _ = _fields(message)  # a cut-off message is judged by what it holds
        found: dict[int, Any] = {k: v for k, v in fields.items() if k in (2, 3)}
        span = fields.get(4)
        if isinstance(span, tuple):
            found[4] = bytes(message[span[0] : span[0] + min(span[1], 64)])
            found[4] = found[4].decode("ascii", "replace")
        data = fields.get(6)
        if not isinstance(data, tuple):
            data = None
        n = len(message)
        h, w = self.spec.shape[:2]
        encoding = self.encoding
        if found.get(4) != encoding:
            raise DatasetError(
                f"Expected raw {encoding} frames (foxglove.RawImage) in {where}, got encoding "
                f"{found.get(4, '')!r}; demokit stores frames unencoded and decodes no image "
                "format from an episode file: the file is damaged or was not written by demokit"
            )
        if (found.get(2), found.get(3)) != (w, h):
            raise DatasetError(
                f"Expected {w}x{h} frames in {where}, got {found.get(2)}x{found.get(3)}; "
                "the file is damaged or was not written by demokit"
            )
        if data is None or data[1] != self.frame_bytes or data[0] + data[1] > n:
            got = "none" if data is None else f"{data[1]} (of which {max(0, n - data[0])} present)"
            raise DatasetError(
                f"Expected a frame of {self.frame_bytes} pixel bytes in {where}, got {got}; "
                "the file is damaged or was not written by demokit"
            )
        return data[0]


def _read_varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
