"""Screen listing, checked decoding (fast and general paths), the worker pipeline."""

from __future__ import annotations

import io
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets.agc import screens
from demokit.datasets.agc.parse import AGCProblemError
from demokit.datasets.agc.screens import (
    DecodeSpec,
    Job,
    ScreenPipeline,
    _fast_rgb_png,
    decode_screens,
    list_screens,
)
from tests.datasets.agc.conftest import Tree
from tests.datasets.minari_files import EPS, png_claiming

Image = pytest.importorskip("PIL.Image")


def _frames(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    colours = rng.integers(0, 256, (5, 3), dtype=np.uint8)
    return colours[rng.integers(0, 5, (n, 210, 160))]


def _save(folder: Path, frames: np.ndarray, **kw: object) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        p = folder / f"{i}.png"
        Image.fromarray(f).save(p, **kw)
        paths.append(p)
    return paths


@pytest.mark.parametrize("level", [0, 1, 9])
def test_fast_path_equals_pil(level: int) -> None:
    for f in _frames(3, seed=level):
        buf = io.BytesIO()
        Image.fromarray(f).save(buf, format="PNG", compress_level=level)
        fast = _fast_rgb_png(Image, buf.getvalue())
        assert fast is not None
        np.testing.assert_array_equal(np.asarray(fast), f)


def test_fast_path_declines_what_it_does_not_handle() -> None:
    f = _frames(1)[0]
    buf = io.BytesIO()
    Image.fromarray(f).convert("P").save(buf, format="PNG")
    assert _fast_rgb_png(Image, buf.getvalue()) is None  # palette PNG
    buf = io.BytesIO()
    Image.fromarray(f).save(buf, format="PNG")
    data = bytearray(buf.getvalue())
    data[60] ^= 0xFF  # a flipped bit inside the image data: CRC mismatch
    assert _fast_rgb_png(Image, bytes(data)) is None
    assert _fast_rgb_png(Image, bytes(buf.getvalue()[:-30])) is None  # truncated


def test_without_pils_internal_decoder_the_public_api_decodes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = _frames(2, seed=4)
    paths = _save(tmp_path / "rgb", f)
    fast = decode_screens(paths)
    # A Pillow whose internal decoder API changed: the fast path declines...
    changed = types.SimpleNamespace(new=Image.new)  # no _getdecoder
    assert _fast_rgb_png(changed, paths[0].read_bytes()) is None
    # ...and every screen goes through Image.open, with the same pixels and digest.
    monkeypatch.setattr(screens, "_fast_rgb_png", lambda pil, data: None)
    general = decode_screens(paths)
    np.testing.assert_array_equal(general.frames, f)
    np.testing.assert_array_equal(fast.frames, f)
    assert general.digests == fast.digests


def test_decode_accepts_rgb_palette_and_opaque_rgba(tmp_path: Path) -> None:
    f = _frames(3)
    paths = _save(tmp_path / "rgb", f[:1])
    paths += [tmp_path / "p.png", tmp_path / "a.png"]
    Image.fromarray(f[1]).convert("P", palette=Image.Palette.ADAPTIVE, colors=8).save(paths[1])
    Image.fromarray(f[2]).convert("RGBA").save(paths[2])
    batch = decode_screens(paths)
    np.testing.assert_array_equal(batch.frames[0], f[0])
    np.testing.assert_array_equal(batch.frames[2], f[2])
    assert batch.frames.shape == (3, 210, 160, 3) and len(batch.digests) == 3 * 32


@pytest.mark.parametrize(
    "make,words",
    [
        (lambda p: Image.new("RGB", (160, 213)).save(p), "160x213"),
        (lambda p: Image.new("L", (160, 210)).save(p), "mode L"),
        (lambda p: Image.new("RGBA", (160, 210), (1, 2, 3, 0)).save(p), "transparent"),
        (lambda p: p.write_bytes(b"GIF89a...."), "expected a PNG"),
        (lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40), "cannot decode"),
        (lambda p: p.write_bytes(EPS), "expected a PNG image, got PostScript"),
        (lambda p: p.write_bytes(png_claiming(100_000, 100_000)), "got 100000x100000"),
        (lambda p: p.write_bytes(png_claiming(160, 210) + bytes(2 << 20)), "at most"),
    ],
)
def test_decode_rejects_bad_screens(tmp_path: Path, make, words: str) -> None:
    good = _save(tmp_path, _frames(1))[0]
    bad = tmp_path / "1.png"
    make(bad)
    with pytest.raises(AGCProblemError, match=words) as info:
        decode_screens([good, bad])
    assert info.value.kind == "png" and info.value.file == str(bad)


def test_list_screens_checks(tmp_path: Path) -> None:
    folder = tmp_path / "7"
    with pytest.raises(AGCProblemError, match="screens missing") as info:
        list_screens(folder, 3)
    assert info.value.kind == "screens"
    paths = _save(folder, _frames(3))
    assert list_screens(folder, 3) == paths
    with pytest.raises(AGCProblemError, match="more rows than screens") as info:
        list_screens(folder, 4)
    assert info.value.kind == "count"
    with pytest.raises(AGCProblemError, match="more screens than rows"):
        list_screens(folder, 2)
    paths[1].rename(folder / "3.png")
    with pytest.raises(AGCProblemError, match=r"1\.png is missing"):
        list_screens(folder, 3)
    (folder / "x.png").write_bytes(b"")
    with pytest.raises(AGCProblemError, match=r"named <frame>\.png"):
        list_screens(folder, 4)


@pytest.mark.parametrize("workers", [1, 2])
def test_pipeline_returns_every_batch_in_order(tmp_path: Path, workers: int) -> None:
    frames = {k: _frames(n, seed=k) for k, n in enumerate([7, 1, 12])}
    paths = {k: _save(tmp_path / str(k), f) for k, f in frames.items()}
    got: dict[int, list[np.ndarray]] = {k: [] for k in frames}
    order = []
    with ScreenPipeline(workers, batch_size=5, window=2) as pipe:
        for b in pipe.run(Job(k, paths[k], DecodeSpec()) for k in frames):
            assert not isinstance(b.result, AGCProblemError)
            order.append((b.key, b.start, b.last))
            got[b.key].append(b.result.frames.copy())
    assert order == [(0, 0, False), (0, 5, True), (1, 0, True), (2, 0, False), (2, 5, False),
                     (2, 10, True)]  # fmt: skip
    for k, f in frames.items():
        np.testing.assert_array_equal(np.concatenate(got[k]), f)


def test_crafted_screens_are_refused_before_pillow_and_gs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An EPS file named 1.png and a PNG header claiming 100000 x 100000 never reach a decoder:
    Pillow opens and allocates nothing, and no ``gs`` runs."""
    marker = tmp_path / "gs-ran"
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "gs").write_text(f"#!/bin/sh\necho ran >> '{marker}'\nexit 1\n")
    (bin_dir / "gs").chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{__import__('os').environ['PATH']}")
    eps, bomb = tmp_path / "0.png", tmp_path / "1.png"
    eps.write_bytes(EPS)
    bomb.write_bytes(png_claiming(100_000, 100_000))

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("Pillow was asked to open or allocate an image")

    for name in ("open", "new", "frombuffer", "_getdecoder"):
        monkeypatch.setattr(Image, name, refuse)
    with pytest.raises(AGCProblemError, match="PostScript"):
        decode_screens([eps])
    with pytest.raises(AGCProblemError, match="expected a 160x210 screen, got 100000x100000"):
        decode_screens([bomb])
    assert not marker.exists()


def test_pipeline_workers_start_while_the_caller_goes_on(tmp_path: Path) -> None:
    """Entering the pipeline spawns the workers without waiting for their start-up (the
    importer scans meanwhile); a worker that died before the first batch is a one-line
    DatasetError from run()."""
    import os
    import signal

    from demokit.errors import DatasetError

    paths = _save(tmp_path / "0", _frames(3))
    with ScreenPipeline(2, batch_size=2) as pipe:
        assert pipe._pool is not None and len(pipe._pings) == 2
        assert len(pipe._pool._processes) == 2  # spawned, start-up under way
        got = []
        for b in pipe.run([Job(0, paths, DecodeSpec())]):
            assert not isinstance(b.result, AGCProblemError)
            got.append(b.result.frames.copy())
    np.testing.assert_array_equal(np.concatenate(got), _frames(3))
    with ScreenPipeline(2, batch_size=2) as pipe:
        assert pipe._pool is not None
        os.kill(next(iter(pipe._pool._processes)), signal.SIGKILL)
        with pytest.raises(DatasetError, match="decoding workers to keep running"):
            list(pipe.run([Job(0, paths, DecodeSpec())]))


def test_import_scans_while_the_workers_start(
    agc_tree: Tree, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The importer enters the pipeline (spawning its workers) before the scan."""
    from demokit.datasets.agc import ImportConfig, import_agc, importer

    seen: list[bool] = []
    real_scan = importer.scan
    entered: list[ScreenPipeline] = []
    real_enter = ScreenPipeline.__enter__

    def enter(self: ScreenPipeline) -> ScreenPipeline:
        entered.append(self)
        return real_enter(self)

    def scan(*args: Any, **kwargs: Any) -> Any:
        seen.append(bool(entered) and entered[0]._pool is not None)
        return real_scan(*args, **kwargs)

    monkeypatch.setattr(ScreenPipeline, "__enter__", enter)
    monkeypatch.setattr(importer, "scan", scan)
    report = import_agc(
        ImportConfig(root=agc_tree.v2, out=tmp_path / "out", workers=2, batch_size=16, limit=1)
    )
    assert seen == [True] and report.imported
