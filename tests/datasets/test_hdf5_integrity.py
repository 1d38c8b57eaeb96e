"""Damaged hdf5 files: the layout attribute, the index arrays and journal segments.

Each case damages a small dataset the way a crafted or damaged file would, then
runs what reads it: a reader, a writer (what ``record`` opens), ``verify`` and
``verify --repair``. Each answers with one line and no traceback; a file they
cannot read is left as it is, and a journal segment they cannot read is set
aside without stopping the repair.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core._index import info_of_episode
from demokit.datasets.core._specs import Layout
from demokit.datasets.hdf5._file import journal_dir
from demokit.datasets.hdf5._journal import MAGIC, START, STEPS, create_segment, write_journal
from demokit.datasets.hdf5._undo import MAGIC as UNDO_MAGIC
from demokit.datasets.hdf5._undo import StaleUndoError, undo_path
from demokit.datasets.tools.repair import repair_dataset
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, make_episode

IDS = ["ep-0", "ep-1", "ep-2"]
RECORD = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1"]


def _dataset(path: Path) -> Path:
    with open_writer(path, TASK) as w:
        for k, eid in enumerate(IDS):
            w.add_episode(make_episode(eid, length=20, seed=k))
    return path


def _attr(value: Any) -> Callable[[Any], None]:
    def damage(f: Any) -> None:
        f.attrs["layout"] = value

    return damage


def _replace(name: str, data: Any) -> Callable[[Any], None]:
    def damage(f: Any) -> None:
        del f[name]
        f[name] = data

    return damage


def _resize(name: str, n: int) -> Callable[[Any], None]:
    def damage(f: Any) -> None:
        f[name].resize((n,))

    return damage


def _delete(name: str) -> Callable[[Any], None]:
    def damage(f: Any) -> None:
        del f[name]

    return damage


def _shift_last_offset(f: Any) -> None:
    f["index/step_offset"][-1] += 5


def _wrong_id(f: Any) -> None:
    f["index/episode_id"][1] = "ep-9"


def _info_row(text: str) -> Callable[[Any], None]:
    def damage(f: Any) -> None:
        f["index/info"][1] = text

    return damage


GOOD_LAYOUT = Layout.of_episode(make_episode("x", length=2)).to_json()
DAMAGE: dict[str, Callable[[Any], None]] = {
    "layout []": _attr("[]"),
    "layout {observations: 7}": _attr('{"observations": 7}'),
    "layout missing": lambda f: f.attrs.__delitem__("layout"),
    "layout nested deep": _attr("[" * 100_000 + "]" * 100_000),
    "layout not text": _attr(np.int64(7)),
    "layout of objects": _attr(GOOD_LAYOUT.replace('"<i8"', '"|O"', 1)),
    "layout of huge rows": _attr(GOOD_LAYOUT.replace("[2]", "[100000, 100000]", 1)),
    "layout not UTF-8": _attr(b'{"\xff": 1}'),
    "layout opaque": _attr(np.void(b"{}")),
    "step_offset missing": _delete("index/step_offset"),
    "step_offset short": _resize("index/step_offset", 2),
    "step_offset of floats": _replace("index/step_offset", np.array([0.0, 20, 40, 60])),
    "step_offset of strings": _replace("index/step_offset", np.array([b"0", b"20", b"40", b"60"])),
    "step_offset past the rows": _shift_last_offset,
    "episode_id missing": _delete("index/episode_id"),
    "episode_id short": _resize("index/episode_id", 1),
    "episode_id of integers": _replace("index/episode_id", np.arange(3)),
    "episode_id not the row's": _wrong_id,
    "info missing": _delete("index/info"),
    "info short": _resize("index/info", 2),
    "info 2-d": _replace("index/info", np.array([[b"{}"] * 2] * 3)),
    "info row nested deep": _info_row("[" * 100_000 + "]" * 100_000),
    "info row metadata 7": _info_row('{"metadata": 7}'),
    "an array missing": _delete("data/true_rewards"),
}


def _one_line(text: str) -> None:
    assert "Traceback" not in text and text.strip(), text
    assert len(text.strip().splitlines()) == 1, text


#: What ``verify --repair`` cannot rebuild: the index rows of a schema 2 file, an array.
UNREPAIRABLE = {
    "info missing",
    "info short",
    "info 2-d",
    "info row nested deep",
    "info row metadata 7",
    "an array missing",
}


@pytest.mark.parametrize("case", sorted(DAMAGE))
def test_a_damaged_file_gives_one_line_and_repair_rebuilds_or_refuses(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    path = _dataset(tmp_path / "d.h5")
    with open_dataset(path) as ds:
        checksums = [i.checksum for i in ds.episodes]
    with h5py.File(path, "a") as f:
        DAMAGE[case](f)
    before = path.read_bytes()
    for run in (lambda: open_dataset(path), lambda: open_writer(path, TASK)):
        with pytest.raises(DatasetError) as info:
            run()
        _one_line(str(info.value))
    capsys.readouterr()
    for argv in (["verify", str(path)], [*RECORD, "--out", str(path)]):
        assert main(argv) == 1, argv
        out, err = capsys.readouterr()
        assert "Traceback" not in out + err, (argv, out, err)
    _one_line(err)  # (record's; verify prints its report)
    assert path.read_bytes() == before  # nothing wrote the file

    code = main(["verify", str(path), "--repair"])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    if case in UNREPAIRABLE:
        assert code == 1
        _one_line(err)
        assert "cannot" not in err or "restore" in err
        assert path.read_bytes() == before
        return
    assert code == 0, (out, err)
    (kept,) = tmp_path.glob("d.h5.damaged-*")  # the damaged file kept beside
    assert kept.read_bytes() == before
    with open_dataset(path) as ds:
        assert list(ds.episode_ids) == IDS and [i.checksum for i in ds.episodes] == checksums
        assert ds.verify().ok


def _frame(kind: int, payload: bytes) -> bytes:
    return struct.pack("<BII", kind, len(payload), zlib.crc32(payload)) + payload


def _bad_start(payload: bytes) -> Callable[[Path], None]:
    def write(jdir: Path) -> None:
        (jdir / "000009.jrnl").write_bytes(MAGIC + _frame(START, payload))

    return write


def _steps_too_many(jdir: Path) -> None:
    """A real episode whose steps frame claims one step more than its bytes hold."""
    ep = make_episode("ep-bad", length=20, seed=7)
    layout = Layout.of_episode(ep)
    seg = create_segment(jdir)
    write_journal(seg, ep, layout, info_of_episode(ep, ep.checksum(), seg.path.name))
    seg.close()
    data = bytearray(seg.path.read_bytes())
    pos = len(MAGIC)
    while pos < len(data):
        kind, length, _ = struct.unpack_from("<BII", data, pos)
        if kind == STEPS:
            n = struct.unpack_from("<I", data, pos + 9)[0]
            struct.pack_into("<I", data, pos + 9, n + 1)
            body = bytes(data[pos + 9 : pos + 9 + length])
            struct.pack_into("<I", data, pos + 5, zlib.crc32(body))
            break
        pos += 9 + length
    seg.path.write_bytes(bytes(data))


SEGMENTS: dict[str, Callable[[Path], None]] = {
    "start {}": _bad_start(b"{}"),
    "start []": _bad_start(b"[]"),
    "start metadata 7": _bad_start(b'{"metadata": 7}'),
    "start without a spec": _bad_start(
        b'{"metadata": {"episode_id": "e", "task_id": "demokit/MountainCarRR-v0"}}'
    ),
    "start nested deep": _bad_start(b"[" * 100_000 + b"]" * 100_000),
    "steps past their bytes": _steps_too_many,
}


@pytest.mark.parametrize("case", sorted(SEGMENTS))
def test_a_bad_journal_segment_is_set_aside_not_fatal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    path = _dataset(tmp_path / "d.h5")
    jdir = journal_dir(path)
    jdir.mkdir()
    SEGMENTS[case](jdir)
    (name,) = (p.name for p in jdir.iterdir())
    with open_dataset(path) as ds:  # a reader: the main file's episodes, the segment reported
        assert list(ds.episode_ids) == IDS
        problems = [(p.kind, p.location) for p in ds.verify().problems]
        assert problems == [("unreadable", name)], problems
    capsys.readouterr()
    assert main(["verify", str(path)]) == 1
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err and name in out + err
    report = repair_dataset(path)  # set aside, reported, and the repair goes on
    assert any(a.startswith(f"{name}: dropped") for a in report.actions), report.actions
    assert (jdir / f"{name}.broken").exists() and not (jdir / name).exists()
    with open_dataset(path) as ds:
        assert list(ds.episode_ids) == IDS and ds.verify().ok


def test_segments_cut_off_empty_are_no_alarm_and_leave_nothing(tmp_path: Path) -> None:
    """A writer killed right after it made a segment: 0 bytes or the magic alone."""
    path = _dataset(tmp_path / "d.h5")
    jdir = journal_dir(path)
    jdir.mkdir()
    (jdir / "000004.jrnl").write_bytes(b"")
    (jdir / "000005.jrnl").write_bytes(MAGIC)
    (jdir / "000006.jrnl").write_bytes(MAGIC[:3])
    (jdir / "000001.jrnl.broken").write_bytes(b"")  # what earlier versions set aside
    (jdir / "000002.jrnl.broken").write_bytes(MAGIC + b"x")  # (not empty: kept)
    with open_dataset(path) as ds:
        assert ds.verify().ok, ds.verify().problems
    with open_writer(path, TASK) as w:
        assert [r.location for r in w.recovered] == ["000001.jrnl.broken"]
        w.add_episode(make_episode("ep-3", length=20, seed=3))
    assert sorted(p.name for p in jdir.iterdir()) == ["000002.jrnl.broken"]
    with open_dataset(path) as ds:
        assert list(ds.episode_ids) == [*IDS, "ep-3"] and ds.verify().ok


def test_a_new_segment_holds_its_magic_at_once(tmp_path: Path) -> None:
    seg = create_segment(tmp_path)
    try:
        assert seg.path.read_bytes() == MAGIC  # a kill now leaves no empty file
    finally:
        seg.close()


def _huge_undo(undo: Path) -> None:
    with open(undo, "wb") as f:
        f.write(UNDO_MAGIC)
        f.truncate(64 << 20)  # (sparse: more than any undo file of the dataset holds)


UNDO_FILES: dict[str, Callable[[Path], object]] = {
    "a folder": lambda undo: undo.mkdir(),
    "someone else's": lambda undo: undo.write_bytes(b"my notes\n"),
    "too large": _huge_undo,
}


@pytest.mark.parametrize("case", sorted(UNDO_FILES))
def test_an_undo_file_that_is_not_one_is_refused_and_kept(tmp_path: Path, case: str) -> None:
    path = _dataset(tmp_path / "d.h5")
    undo = undo_path(path)
    UNDO_FILES[case](undo)
    before = path.read_bytes()
    with pytest.raises(StaleUndoError) as info:
        open_writer(path, TASK)
    _one_line(str(info.value))
    with open_dataset(path) as ds:  # read as it is, the undo file reported
        assert list(ds.episode_ids) == IDS
        assert [p.kind for p in ds.verify().problems] == ["mismatch"]
    assert path.read_bytes() == before and (undo.exists() or undo.is_dir())


def test_an_undo_file_cut_off_in_its_header_is_removed(tmp_path: Path) -> None:
    """Its merge had changed nothing: the writer removes it and goes on."""
    path = _dataset(tmp_path / "d.h5")
    undo_path(path).write_bytes(UNDO_MAGIC[:5])
    with open_writer(path, TASK) as w:
        assert [r.outcome for r in w.recovered] == ["rolled back"]
        w.add_episode(make_episode("ep-3", length=20, seed=3))
    assert not undo_path(path).exists()
    with open_dataset(path) as ds:
        assert len(ds) == 4 and ds.verify().ok


def test_a_writer_removes_only_the_copies_of_killed_rewrites(tmp_path: Path) -> None:
    import subprocess
    import sys

    h5 = _dataset(tmp_path / "data.h5")
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    dead = int(gone.stdout)  # a process that has ended
    killed = [h5.with_name(f".data.h5.{what}-{dead}.tmp") for what in ("rebuild", "repair", "new")]
    kept = [
        h5.with_name(f".data.h5.rebuild-{os.getpid()}.tmp"),  # a live process's
        h5.with_name(".data.h5.my-notes.tmp"),  # a user's file that looks alike
        h5.with_name(".data.h5.backup.tmp"),
    ]
    for p in killed + kept:
        p.write_bytes(b"x")
    with open_writer(h5, TASK, backend="hdf5"):
        pass
    assert not any(p.exists() for p in killed)
    assert all(p.read_bytes() == b"x" for p in kept)
