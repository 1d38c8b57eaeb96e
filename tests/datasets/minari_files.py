"""Minari-format folders built byte by byte (``metadata.json`` and ``data/main_data.hdf5``).

:func:`build` writes a small foreign Minari dataset with JPEG-encoded frames, as
Minari's own hdf5 storage lays it out (``jpeg_encoding`` on, one group
``episode_N`` per episode, variable-length uint8 rows of JPEG bytes); the
crafted-file tests then damage one field of it.
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
Image = pytest.importorskip("PIL.Image")

#: The frames' shape: (height, width, 3).
FRAME = (8, 6, 3)
#: A one-line PostScript loop: what an EPS "frame" makes Ghostscript run forever.
EPS = b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 6 8\n{ } loop\n"


def jpeg(height: int = FRAME[0], width: int = FRAME[1], value: int = 100) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((height, width, 3), value, np.uint8)).save(buf, format="JPEG")
    return buf.getvalue()


def jpeg_claiming(width: int, height: int) -> bytes:
    """A real JPEG whose start-of-frame header is rewritten to claim another size."""
    data = bytearray(jpeg())
    at = data.index(b"\xff\xc0")
    struct.pack_into(">HH", data, at + 5, height, width)
    return bytes(data)


def png_claiming(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims ``width`` x ``height`` (8-bit RGB), with one tiny IDAT."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + body))
        return struct.pack(">I", len(body)) + kind + body + crc

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + chunk(b"IEND", b"")
    )


def metadata(**changes: Any) -> dict[str, Any]:
    """Minari's ``metadata.json`` for the built dataset (a key set to ``None`` is dropped)."""
    space = {"type": "Box", "dtype": "uint8", "shape": list(FRAME), "low": 0, "high": 255}
    meta: dict[str, Any] = {
        "dataset_id": "other/frames-v0",
        "data_format": "hdf5",
        "jpeg_encoding": True,
        "total_episodes": 2,
        "total_steps": 5,
        "observation_space": json.dumps(space),
        "action_space": json.dumps({"type": "Discrete", "dtype": "int64", "start": 0, "n": 2}),
        "minari_version": "0.5.4",
    }
    meta.update(changes)
    return {k: v for k, v in meta.items() if v is not None}


def build(root: Path, steps: tuple[int, ...] = (2, 3), meta: dict[str, Any] | None = None) -> Path:
    """A Minari dataset folder at ``root``: one episode of ``n`` steps per entry of ``steps``."""
    data = root / "data"
    data.mkdir(parents=True)
    (data / "metadata.json").write_text(json.dumps(metadata() if meta is None else meta))
    with h5py.File(data / "main_data.hdf5", "w") as f:
        for k, n in enumerate(steps):
            g = f.create_group(f"episode_{k}")
            obs = g.create_dataset("observations", (n + 1,), dtype=h5py.vlen_dtype(np.uint8))
            for i in range(n + 1):
                obs[i] = np.frombuffer(jpeg(value=20 * i), np.uint8)
            g["actions"] = np.arange(n, dtype=np.int64) % 2
            g["rewards"] = np.full(n, 0.5)
            g["terminations"] = np.arange(n) == n - 1
            g["truncations"] = np.zeros(n, bool)
            g.attrs["id"] = k
            g.attrs["seed"] = 10 + k
            g.attrs["total_steps"] = n
    return root


def set_frame(root: Path, episode: int, row: int, data: bytes) -> None:
    """Replace one frame's encoded bytes."""
    with h5py.File(root / "data" / "main_data.hdf5", "r+") as f:
        f[f"episode_{episode}/observations"][row] = np.frombuffer(data, np.uint8)
