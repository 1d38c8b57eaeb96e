"""An hdf5 merge killed at each phase: the dataset opens, every finished episode is there.

The merge appends to the main file in place under an undo file. A writer killed
before, during or after writing its changed pages leaves a file that readers
see as it was before the merge (plus the journal, which still holds the merged
episodes), and that the next writer rolls back and merges again.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.hdf5 import backend as hdf5_backend
from demokit.datasets.hdf5._undo import MAGIC_V1, StaleUndoError, undo_path
from demokit.datasets.tools.repair import repair_dataset
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, make_episode
from tests.datasets.kill_merge import BEFORE, MERGED, episode_id

ROOT = Path(__file__).resolve().parents[2]
IDS = [episode_id(k) for k in range(BEFORE + MERGED)]


def _start(path: Path, phase: str) -> subprocess.Popen[str]:
    """The writer, stopped at ``phase`` of its merge (it has said so)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.datasets.kill_merge", str(path), phase],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    lines = []
    while (line := proc.stdout.readline().strip()) != "stop":
        assert line, proc.stderr.read() if proc.stderr else "no output"
        lines.append(line)
    assert lines == [f"done {eid}" for eid in IDS[BEFORE:]]
    return proc


def _kill(proc: subprocess.Popen[str]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def _check_episodes(path: Path, cut_off: bool = False) -> None:
    with open_dataset(path) as ds:
        assert sorted(ds.episode_ids) == IDS
        for k, eid in enumerate(IDS):
            assert (
                ds.load_episode(eid).checksum() == make_episode(eid, length=40, seed=k).checksum()
            )
        assert ds.load_arrays(["actions"])["actions"].shape == (40 * len(IDS),)
        problems = [(p.kind, p.location) for p in ds.verify().problems]
        assert problems == ([("interrupted", "d.h5.undo")] if cut_off else []), problems


@pytest.mark.parametrize("phase", ["append", "apply", "applied"])
def test_a_merge_killed_at_any_phase_loses_nothing(tmp_path: Path, phase: str) -> None:
    path = tmp_path / "d.h5"
    _kill(_start(path, phase))
    assert undo_path(path).exists()
    _check_episodes(path, cut_off=True)  # a reader: the file as before, plus the journal
    assert undo_path(path).exists()  # readers change nothing
    report = repair_dataset(path)
    assert any("rolled back" in a for a in report.actions), report.actions
    assert not undo_path(path).exists() and not hdf5_backend.journal_dir(path).exists()
    _check_episodes(path)
    with open_writer(path, TASK) as w:  # and the file takes more episodes
        w.add_episode(make_episode("more", length=40, seed=9))
    with open_dataset(path) as ds:
        assert len(ds) == len(IDS) + 1 and ds.verify().ok


def test_a_reader_waits_for_a_merge_under_way(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "d.h5"
    proc = _start(path, "apply")
    try:
        monkeypatch.setattr(hdf5_backend, "MERGE_WAIT_S", 0.2)
        with pytest.raises(DatasetError, match="finish its merge"):
            open_dataset(path)
    finally:
        _kill(proc)
    _check_episodes(path, cut_off=True)


def _healthy_copy(folder: Path, episodes: int) -> Path:
    """A healthy dataset of its own, larger than the one the merge was cut off in."""
    folder.mkdir()
    other = folder / "d.h5"
    with open_writer(other, TASK) as w:
        for k in range(episodes):
            w.add_episode(make_episode(f"backup-{k}", length=40, seed=100 + k))
    return other


@pytest.mark.parametrize("restore", ["copied over", "moved in"])
@pytest.mark.parametrize("phase", ["append", "apply"])
def test_a_stale_undo_file_leaves_a_restored_file_untouched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], phase: str, restore: str
) -> None:
    """A merge cut off, then the .h5 restored from a backup: nothing writes the backup."""
    path = tmp_path / "d.h5"
    _kill(_start(path, phase))
    backup = _healthy_copy(tmp_path / "backup", 12)
    assert backup.stat().st_size > path.stat().st_size  # (the stale undo would cut it)
    if restore == "copied over":
        shutil.copyfile(backup, path)  # the same inode, other bytes
    else:
        os.replace(backup, path)  # another file in its place
    before = path.read_bytes()
    undo_before = undo_path(path).read_bytes()

    with open_dataset(path) as ds:  # a reader: the file as it is, and the undo file reported
        assert {f"backup-{k}" for k in range(12)} <= set(ds.episode_ids)
        problems = [(p.kind, p.location) for p in ds.verify().problems]
        assert problems == [("mismatch", "d.h5.undo")], problems
    with pytest.raises(StaleUndoError, match=r"was replaced or restored since.*move d\.h5\.undo"):
        repair_dataset(path)
    with pytest.raises(StaleUndoError, match="left as they are"):
        open_writer(path, TASK)
    capsys.readouterr()
    record = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1"]
    for argv in (
        ["verify", str(path), "--repair"],
        [*record, "--out", str(path)],
        ["verify", str(path)],
    ):
        assert main(argv) == 1, argv
        out, err = capsys.readouterr()
        assert "Traceback" not in out + err and "d.h5.undo" in out + err, (argv, out, err)
    assert path.read_bytes() == before  # untouched, and the undo file kept
    assert undo_path(path).read_bytes() == undo_before

    undo_path(path).rename(tmp_path / "kept.undo")  # what the message says to do
    with open_writer(path, TASK) as w:
        assert w.recovered and not any(r.outcome == "rolled back" for r in w.recovered)
    with open_dataset(path) as ds:  # the backup's episodes, and the journal's merged in
        assert set(ds.episode_ids) == {f"backup-{k}" for k in range(12)} | set(IDS)
        assert ds.verify().ok


def test_an_undo_file_of_an_earlier_version_is_refused(tmp_path: Path) -> None:
    path = _healthy_copy(tmp_path / "set", 3)
    undo_path(path).write_bytes(MAGIC_V1 + (4096).to_bytes(8, "little") + bytes(4))
    before = path.read_bytes()
    with pytest.raises(StaleUndoError, match="earlier demokit version"):
        open_writer(path, TASK)
    with open_dataset(path) as ds:
        assert len(ds) == 3 and [p.kind for p in ds.verify().problems] == ["mismatch"]
    assert path.read_bytes() == before and undo_path(path).exists()
