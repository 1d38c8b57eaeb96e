"""Images read from data files: only the allowed formats, sizes checked before any decoder.

Crafted bytes (an EPS "frame", PNG and JPEG headers claiming 100000 x 100000)
are refused by demokit's own header parse, before Pillow opens them, and no
``gs`` ever runs; mcap frames are raw pixels and an episode file whose frames
say another encoding is refused in one line.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core._images import (
    MAX_IMAGE_PIXELS,
    ImageError,
    check_header,
    decode_image,
    max_encoded_bytes,
    open_image,
)
from demokit.errors import DatasetError
from tests.datasets.conftest import make_episode
from tests.datasets.minari_files import EPS, jpeg, jpeg_claiming, png_claiming

Image = pytest.importorskip("PIL.Image")
ROOT = Path(__file__).resolve().parents[2]


def _refuse_pillow(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any use of Pillow's opening or allocating fail the test."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("Pillow was asked to open or allocate an image")

    for name in ("open", "new", "frombuffer", "frombytes"):
        monkeypatch.setattr(Image, name, refuse)


@pytest.fixture
def no_pillow_open(monkeypatch: pytest.MonkeyPatch) -> None:
    _refuse_pillow(monkeypatch)


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def test_frames_of_the_allowed_formats_decode_exactly() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (8, 6, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(_png(rgb), ["PNG"], (8, 6, 3)), rgb)
    grey = rgb[..., 0].copy()
    np.testing.assert_array_equal(decode_image(_png(grey), ["PNG"], (8, 6)), grey)
    frame = decode_image(jpeg(8, 6, value=100), ["JPEG"], (8, 6, 3))
    assert frame.shape == (8, 6, 3) and abs(int(frame.mean()) - 100) <= 2
    assert check_header(jpeg(40, 30), ["PNG", "JPEG"]) == ("JPEG", 30, 40)


@pytest.mark.parametrize(
    "data,formats,words",
    [
        (EPS, ["JPEG"], "expected a JPEG image, got PostScript (EPS) bytes"),
        (b"\xc5\xd0\xd3\xc6" + bytes(30), ["PNG", "JPEG"], "binary EPS"),
        (b"%PDF-1.4\n", ["PNG"], "PDF"),
        (b"GIF89a" + bytes(20), ["PNG"], "GIF"),
        (b"", ["PNG"], "no bytes"),
        (jpeg(), ["PNG"], "got JPEG bytes"),
        (png_claiming(100_000, 100_000), ["PNG"], f"1 to {MAX_IMAGE_PIXELS} pixels"),
        (jpeg_claiming(100_000 % 65536, 65535), ["JPEG"], "pixels"),
        (png_claiming(0, 5), ["PNG"], "got 0x5"),
        (b"\x89PNG\r\n\x1a\n" + bytes(40), ["PNG"], "damaged PNG header"),
        (b"\xff\xd8\xff\xe0" + bytes(10), ["JPEG"], "damaged or incomplete JPEG header"),
    ],
)
def test_other_formats_and_sizes_are_refused_before_pillow(
    no_pillow_open: None, data: bytes, formats: list[str], words: str
) -> None:
    with pytest.raises(ImageError, match=words.replace("(", r"\(").replace(")", r"\)")):
        open_image(data, formats)


def test_a_png_claiming_100000_squared_is_refused_before_allocation(no_pillow_open: None) -> None:
    bomb = png_claiming(100_000, 100_000)
    with pytest.raises(ImageError) as info:
        decode_image(bomb, ["PNG"])
    assert info.value.size == (100_000, 100_000)
    with pytest.raises(ImageError, match="a 6x8 image, got 100000x100000"):
        decode_image(bomb, ["PNG"], (8, 6, 3))
    assert info.value.message("frame 3").startswith(
        "Expected an image of 1 to 16777216 pixels in frame 3, got 100000x100000;"
    )


def test_an_encoding_longer_than_its_size_allows_is_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    data = jpeg(8, 6) + bytes(max_encoded_bytes(6, 8))
    _refuse_pillow(monkeypatch)
    with pytest.raises(ImageError, match="bytes for a 6x8 JPEG"):
        open_image(data, ["JPEG"], (6, 8))


def test_a_frame_of_another_size_or_colour_type_is_refused() -> None:
    with pytest.raises(ImageError, match="a 6x8 image, got 6x9"):
        decode_image(jpeg(9, 6), ["JPEG"], (8, 6, 3))
    grey = _png(np.zeros((8, 6), np.uint8))
    with pytest.raises(ImageError, match=r"shape \(8, 6\)"):
        decode_image(grey, ["PNG"], (8, 6, 3))
    noise = np.random.default_rng(1).integers(0, 256, (8, 6, 3), dtype=np.uint8)
    cut = _png(noise)
    with pytest.raises(ImageError, match="PNG"):
        decode_image(cut[: len(cut) // 2], ["PNG"], (8, 6, 3))


def _fake_gs(tmp_path: Path) -> tuple[dict[str, str], Path]:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    marker = tmp_path / "gs-ran"
    gs = bin_dir / "gs"
    gs.write_text(f"#!/bin/sh\necho \"$@\" >> '{marker}'\nexit 1\n")
    gs.chmod(0o755)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    return env, marker


def test_pillow_left_to_itself_would_run_gs_on_an_eps_frame(tmp_path: Path) -> None:
    """The threat the checks answer: Pillow with every format allowed starts ``gs``."""
    env, marker = _fake_gs(tmp_path)
    code = (
        "import io, sys; from PIL import Image\n"
        "im = Image.open(io.BytesIO(sys.stdin.buffer.read()))\n"
        "try:\n    im.load()\nexcept Exception:\n    pass\n"
    )
    subprocess.run([sys.executable, "-c", code], input=EPS, env=env, timeout=60, check=True)
    assert marker.exists()


def _eps_frames_episode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An mcap dataset whose frames claim the encoding ``eps`` and hold PostScript bytes."""
    from demokit.datasets.mcap import _protobuf

    episode = make_episode("ep-000001", length=4, obs_shape=(16, 16, 3), obs_dtype="uint8")
    flat = episode.observations.reshape(len(episode.observations), -1)
    flat[:, : len(EPS)] = np.frombuffer(EPS, np.uint8)
    with monkeypatch.context() as m:
        m.setitem(_protobuf._IMAGE_ENCODINGS, 3, "eps")
        with open_writer(tmp_path / "data", episode.metadata.task_id) as w:
            w.add_episode(episode)
    return tmp_path / "data"


def test_mcap_frames_of_another_encoding_are_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _eps_frames_episode(tmp_path, monkeypatch)
    with open_dataset(path) as ds:
        with pytest.raises(DatasetError, match=r"Expected raw rgb8 frames .* got encoding 'eps'"):
            ds.load_episode("ep-000001")
        with pytest.raises(DatasetError, match="got encoding 'eps'"):
            ds.load_arrays(["observations"])
    env, marker = _fake_gs(tmp_path)
    proc = subprocess.run(
        [sys.executable, "-m", "demokit", "verify", str(path)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1 and "Traceback" not in proc.stderr + proc.stdout
    assert "got encoding 'eps'" in proc.stdout + proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "demokit", "convert", str(path), str(tmp_path / "copy.h5")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "got encoding 'eps'" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "copy.h5").exists()
    assert not marker.exists()


def test_mcap_frames_as_written_still_read(tmp_path: Path) -> None:
    episode = make_episode("ep-000001", length=4, obs_shape=(16, 16, 3), obs_dtype="uint8")
    with open_writer(tmp_path / "data", episode.metadata.task_id) as w:
        w.add_episode(episode)
    with open_dataset(tmp_path / "data") as ds:
        np.testing.assert_array_equal(
            ds.load_episode("ep-000001").observations, episode.observations
        )
