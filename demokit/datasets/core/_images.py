"""Decoding an image read from a data file: only the formats a frame can be, only its size.

Frames stored encoded in a data file (Minari's JPEG frames, the Atari Grand
Challenge's PNG screens) are untrusted bytes. Pillow, asked to open them with
any format allowed, picks a decoder from the bytes themselves, and some of its
decoders run external programs (an EPS "image" runs Ghostscript on the file's
bytes). So every such image goes through this module:

1. the bytes are at most :func:`max_encoded_bytes` long and start with the
   signature of one of the formats the caller allows (``PNG``, ``JPEG``);
   anything else is refused without a decoder seeing it, and the message says
   what the bytes look like (PostScript, PDF, GIF...);
2. the width and height are read from the header by this module's own parse
   (PNG's ``IHDR``, JPEG's start-of-frame marker) and checked against the
   frame's size, or at least against :data:`MAX_IMAGE_PIXELS`, before anything
   is allocated; Pillow's own decompression-bomb check is never the guard;
3. only then does Pillow open them, restricted to that one format
   (``Image.open(..., formats=[...])``), and its idea of the size must agree.

:func:`open_image` returns the opened (not yet decoded) Pillow image for a
caller with checks of its own; :func:`decode_image` decodes to an array.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit.errors import DatasetError

#: The most pixels an image read from a data file may have (no task's frame is near it).
MAX_IMAGE_PIXELS = 4096 * 4096
#: The formats this module can check; a caller allows some of them.
FORMATS: tuple[str, ...] = ("PNG", "JPEG")

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_SIGNATURES = {"PNG": PNG_SIGNATURE, "JPEG": b"\xff\xd8\xff"}
#: What refused bytes look like, for the message (first match wins).
_LOOKS_LIKE: tuple[tuple[bytes, str], ...] = (
    (b"%!PS", "PostScript (EPS)"),
    (b"\xc5\xd0\xd3\xc6", "PostScript (binary EPS)"),
    (b"%PDF", "PDF"),
    (b"GIF8", "GIF"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"RIFF", "RIFF (WebP?)"),
    (b"BM", "BMP"),
    (b"\x00\x00\x00\x0cjP", "JPEG 2000"),
    (b"\xff\x4f\xff\x51", "JPEG 2000"),
    (b"<?xml", "XML (SVG?)"),
    (b"<svg", "SVG"),
    (PNG_SIGNATURE, "PNG"),
    (b"\xff\xd8\xff", "JPEG"),
)
#: JPEG start-of-frame markers (SOF0..SOF15 but DHT, JPG and DAC).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


class ImageError(DatasetError):
    """An image refused before or while decoding.

    Attributes:
        expected: What the image had to be (``"a JPEG image"``).
        got: What it was (``"PostScript (EPS) bytes"``).
        size: ``(width, height)`` from its header, when it was read.
    """

    def __init__(self, expected: str, got: str, size: tuple[int, int] | None = None) -> None:
        self.expected = expected
        self.got = got
        self.size = size
        super().__init__(f"expected {expected}, got {got}")

    def __reduce__(self) -> tuple[type[ImageError], tuple[str, str, tuple[int, int] | None]]:
        return (type(self), (self.expected, self.got, self.size))

    def message(self, what: str) -> str:
        """The one-line message for an image read from ``what``."""
        return (
            f"Expected {self.expected} in {what}, got {self.got}; "
            "the file is damaged or crafted: demokit decodes only frames of the format and size "
            "the data can hold"
        )


def max_encoded_bytes(width: int, height: int, channels: int = 4) -> int:
    """The longest encoding accepted for an image of that size: twice its raw bytes, plus
    room for headers and ancillary chunks. No real PNG or JPEG frame comes near it."""
    return 2 * width * height * channels + 256 * 1024


def _names(formats: Sequence[str]) -> str:
    return " or ".join(formats)


def _looks_like(data: bytes) -> str:
    for magic, name in _LOOKS_LIKE:
        if data.startswith(magic):
            return f"{name} bytes"
    if not data:
        return "no bytes"
    return f"other bytes (starting {data[:8].hex(' ')})"


def _png_size(data: bytes) -> tuple[int, int]:
    # The IHDR chunk must come first: length 13, then width and height.
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise ImageError("a PNG image with its IHDR header first", "a damaged PNG header")
    length, width, height = struct.unpack_from(">I4xII", data, 8)
    if length != 13:
        raise ImageError("a PNG IHDR header of 13 bytes", f"one of {length}")
    return width, height


def _jpeg_size(data: bytes) -> tuple[int, int]:
    pos, n = 2, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            break
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or scan data before any frame header
            break
        (length,) = struct.unpack_from(">H", data, pos + 2)
        if marker in _JPEG_SOF:
            if pos + 9 > n or length < 8:
                break
            height, width = struct.unpack_from(">HH", data, pos + 5)
            return width, height
        pos += 2 + length
    raise ImageError("a JPEG image with a frame header", "a damaged or incomplete JPEG header")


def check_header(
    data: bytes,
    formats: Sequence[str],
    size: tuple[int, int] | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
) -> tuple[str, int, int]:
    """The format, width and height of an encoded image, read without any decoder.

    Args:
        data: The encoded image.
        formats: The formats allowed (some of :data:`FORMATS`).
        size: The ``(width, height)`` it must have, when known.
        max_pixels: Otherwise, the most pixels it may have.

    Raises:
        ImageError: Another format, a damaged header, or another size.

    >>> check_header(PNG_SIGNATURE + bytes.fromhex("0000000d49484452000000a0000000d2") + 9 * b"\\0",
    ...              ["PNG"])
    ('PNG', 160, 210)
    >>> check_header(b"%!PS-Adobe-3.0 EPSF-3.0", ["JPEG"])
    Traceback (most recent call last):
    ...
    demokit.datasets.core._images.ImageError: expected a JPEG image, got PostScript (EPS) bytes
    """
    unknown = [f for f in formats if f not in _SIGNATURES]
    if unknown:
        raise ValueError(f"Expected formats among {FORMATS}, got {unknown[0]!r}")
    found = next((f for f in formats if data.startswith(_SIGNATURES[f])), None)
    if found is None:
        raise ImageError(f"a {_names(formats)} image", _looks_like(bytes(data[:16])))
    fmt = found
    width, height = _png_size(data) if fmt == "PNG" else _jpeg_size(data)
    if size is not None:
        if (width, height) != tuple(size):
            raise ImageError(f"a {size[0]}x{size[1]} image", f"{width}x{height}", (width, height))
    elif not (width and height) or width * height > max_pixels:
        raise ImageError(
            f"an image of 1 to {max_pixels} pixels", f"{width}x{height}", (width, height)
        )
    limit = max_encoded_bytes(width, height)
    if len(data) > limit:
        raise ImageError(
            f"at most {limit} bytes for a {width}x{height} {fmt}", f"{len(data)}", (width, height)
        )
    return fmt, width, height


def open_image(
    data: bytes,
    formats: Sequence[str],
    size: tuple[int, int] | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
    extra: str = "atari",
) -> Any:
    """The image opened by Pillow (its header read, its pixels not yet decoded).

    :func:`check_header` runs first; Pillow then opens the bytes with only the
    format found allowed, and must agree on the size.

    Args:
        data: The encoded image.
        formats: The formats allowed.
        size: The ``(width, height)`` it must have, when known.
        max_pixels: Otherwise, the most pixels it may have.
        extra: The extra that installs Pillow, for the message when it is missing.

    Raises:
        ImageError: As :func:`check_header`, or Pillow cannot open the bytes.
        MissingDependencyError: Pillow is not installed.
    """
    fmt, width, height = check_header(data, formats, size, max_pixels)
    pil = require_package("PIL.Image", extra)
    try:
        im = pil.open(io.BytesIO(data), formats=[fmt])
    except Exception as exc:  # Pillow raises many types on damaged bytes
        raise ImageError(f"a {fmt} image", f"bytes Pillow cannot open ({exc})") from None
    if im.size != (width, height):
        im.close()
        raise ImageError(
            f"a {fmt} image whose header says {width}x{height}", f"{im.size[0]}x{im.size[1]}"
        )
    return im


def decode_image(
    data: bytes,
    formats: Sequence[str],
    shape: tuple[int, ...] | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
    extra: str = "minari",
) -> np.ndarray:
    """Decode an image read from a data file to a uint8 array, ``(H, W)`` or ``(H, W, 3)``.

    Args:
        data: The encoded image.
        formats: The formats allowed (some of :data:`FORMATS`).
        shape: The frame's array shape, ``(H, W)`` (greyscale) or ``(H, W, 3)`` (RGB),
            when known; the header must match it before decoding.
        max_pixels: Without ``shape``, the most pixels the image may have.
        extra: The extra that installs Pillow, for the message when it is missing.

    Raises:
        ImageError: Another format, size or colour type, or bytes that do not decode.
    """
    size = (int(shape[1]), int(shape[0])) if shape is not None else None
    with open_image(data, formats, size, max_pixels, extra) as im:
        mode = im.mode
        try:
            if mode in ("P", "RGBA") and (shape is None or len(shape) == 3):
                im = im.convert("RGB")
            im.load()
            frame = np.asarray(im)
        except Exception as exc:
            raise ImageError(f"a decodable {im.format} image", f"bytes that fail ({exc})") from None
    if (
        frame.dtype != np.uint8
        or frame.ndim not in (2, 3)
        or (frame.ndim == 3 and frame.shape[2] != 3)
    ):
        raise ImageError("an 8-bit greyscale or RGB image", f"mode {mode}")
    if shape is not None and frame.shape != tuple(shape):
        raise ImageError(f"a frame of shape {tuple(shape)}", f"mode {mode}, shape {frame.shape}")
    return frame


__all__ = [
    "FORMATS",
    "MAX_IMAGE_PIXELS",
    "PNG_SIGNATURE",
    "ImageError",
    "check_header",
    "decode_image",
    "max_encoded_bytes",
    "open_image",
]
