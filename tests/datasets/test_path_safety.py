"""A path read from a data file never leads outside the dataset (crafted index rows, links).

Each crafted mcap dataset names a victim file next to it: through ``../..``, as an
absolute path, or through a link inside ``episodes/``. Every command that reads or
writes the dataset refuses it with one line; the victim is neither read nor removed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.mcap import backend as mcap_backend
from demokit.datasets.tools.convert import ConvertConfig, convert
from demokit.datasets.tools.repair import repair_dataset
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, make_episode

SECRET = "not demokit's\n"
CRAFTS = ["dotdot", "absolute", "link", "stray-link"]


def _victim(tmp_path: Path) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text(SECRET)
    return victim


def _rewrite_index(path: Path, change: dict[str, str]) -> None:
    """Set the location of the episodes in ``change`` (id -> location) in ``index.jsonl``."""
    index = path / "index.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines()]
    for row in rows:
        eid = row["metadata"]["episode_id"]
        if eid in change:
            (path / "episodes" / row["location"]).unlink()
            row["location"] = change[eid]
    index.write_text("".join(json.dumps(r) + "\n" for r in rows))


def craft(path: Path, victim: Path, how: str) -> None:
    """Point episode ``ep-1`` of the dataset at ``path`` (or a stray link) at ``victim``."""
    if how == "dotdot":
        _rewrite_index(path, {"ep-1": "../../victim.txt"})
    elif how == "absolute":
        _rewrite_index(path, {"ep-1": str(victim)})
    elif how == "link":
        _rewrite_index(path, {"ep-1": "evil.mcap"})
        (path / "episodes" / "evil.mcap").symlink_to(victim)
    else:  # a link no index row names
        (path / "episodes" / "stray.mcap").symlink_to(victim)


@pytest.fixture
def crafted(tmp_path: Path, request: pytest.FixtureRequest) -> tuple[Path, Path]:
    victim = _victim(tmp_path)
    path = tmp_path / "ds"
    with open_writer(path, TASK, backend="mcap") as w:
        for i in range(3):
            w.add_episode(make_episode(f"ep-{i}", length=8 + i, seed=i))
    craft(path, victim, request.param)
    return path, victim


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "inside the dataset" in err[0], err
    return err[0]


def _intact(victim: Path) -> None:
    assert victim.is_file() and not victim.is_symlink()
    assert victim.read_text() == SECRET


@pytest.mark.parametrize("crafted", CRAFTS, indirect=True)
@pytest.mark.parametrize(
    "command",
    [["stats"], ["verify"], ["fit", "--q", "1"], ["convert"]],
    ids=["stats", "verify", "fit", "convert"],
)
def test_readers_refuse_with_one_line(
    crafted: tuple[Path, Path],
    command: list[str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path, victim = crafted
    args = [command[0], str(path), *command[1:]]
    if command[0] == "fit":
        args += ["--out", str(tmp_path / "policy")]
    if command[0] == "convert":
        args += [str(tmp_path / "copy.h5")]
    assert main(args) == 1
    _one_line(capsys)
    _intact(victim)
    assert not (tmp_path / "copy.h5").exists()


@pytest.mark.parametrize("crafted", CRAFTS, indirect=True)
def test_load_refuses(crafted: tuple[Path, Path]) -> None:
    path, victim = crafted
    with pytest.raises(DatasetError, match="inside the dataset"):
        open_dataset(path)
    _intact(victim)


@pytest.mark.parametrize("crafted", ["dotdot", "absolute", "link"], indirect=True)
def test_append_and_removal_refuse(crafted: tuple[Path, Path]) -> None:
    """``record`` appends through this writer; ``import-agc`` removes replaced episodes."""
    path, victim = crafted
    with pytest.raises(DatasetError, match="inside the dataset"):
        open_writer(path, TASK, backend="mcap")
    _intact(victim)
    assert sorted(p.name for p in path.iterdir()) == ["episodes", "index.jsonl", "manifest.json"]


@pytest.mark.parametrize("crafted", ["dotdot", "link"], indirect=True)
def test_record_command_refuses_with_one_line(
    crafted: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    path, victim = crafted
    args = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1"]
    assert main([*args, "--out", str(path)]) == 1
    _one_line(capsys)
    _intact(victim)


def test_record_appends_past_a_stray_link_without_following_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    victim = _victim(tmp_path)
    scan = mcap_backend.scan_file

    def scan_inside(file: Path, **kw: Any) -> Any:
        assert Path(os.path.realpath(file)) != victim, "the victim was read"
        return scan(file, **kw)

    monkeypatch.setattr(mcap_backend, "scan_file", scan_inside)
    path = tmp_path / "ds"
    with open_writer(path, TASK, backend="mcap") as w:
        w.add_episode(make_episode("ep-0"))
    craft(path, victim, "stray-link")
    with open_writer(path, TASK, backend="mcap") as w:
        (r,) = w.recovered
        w.add_episode(make_episode("ep-1", seed=1))
    assert r.outcome == "dropped" and "moved to stray.mcap.broken" in r.message
    assert (path / "episodes" / "stray.mcap.broken").is_symlink()
    _intact(victim)
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["ep-0", "ep-1"] and ds.verify().ok


@pytest.mark.parametrize("crafted", CRAFTS, indirect=True)
def test_repair_leaves_the_row_out_and_the_victim_alone(crafted: tuple[Path, Path]) -> None:
    path, victim = crafted
    stray = (path / "episodes" / "stray.mcap").is_symlink()  # ep-1 itself is sound then
    repair_dataset(path)
    _intact(victim)
    left = ["ep-0", "ep-1", "ep-2"] if stray else ["ep-0", "ep-2"]
    with open_dataset(path) as ds:
        assert ds.episode_ids == left and ds.verify().ok


@pytest.mark.parametrize("crafted", CRAFTS, indirect=True)
def test_convert_force_onto_a_crafted_destination_is_refused(
    crafted: tuple[Path, Path], tmp_path: Path
) -> None:
    dst, victim = crafted
    src = tmp_path / "src"
    with open_writer(src, TASK, backend="mcap") as w:
        w.add_episode(make_episode("x"))
    with pytest.raises(DatasetError) as err:
        convert(ConvertConfig(src, dst, force=True))
    assert len(str(err.value).splitlines()) == 1
    _intact(victim)
    assert (dst / "manifest.json").is_file()  # nothing of it was replaced


def test_episodes_folder_that_is_a_link_out_is_refused(tmp_path: Path) -> None:
    victim = tmp_path / "elsewhere"
    path = tmp_path / "ds"
    with open_writer(path, TASK, backend="mcap") as w:
        w.add_episode(make_episode("ep-0"))
    (path / "episodes").rename(victim)
    (path / "episodes").symlink_to(victim)
    with pytest.raises(DatasetError, match="inside the dataset"):
        open_dataset(path)
    with pytest.raises(DatasetError, match="inside the dataset"):
        open_writer(path, TASK, backend="mcap")
    assert (victim / "ep-0.mcap").is_file()


def _hdf5_with_journal(tmp_path: Path) -> Path:
    path = tmp_path / "data.h5"
    with open_writer(path, TASK, backend="hdf5") as w:
        w.add_episode(make_episode("ep-0"))
    (tmp_path / "data.h5.journal").mkdir(exist_ok=True)
    return path


def test_hdf5_journal_link_out_is_refused_by_readers_and_moved_aside_by_writers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demokit.datasets.hdf5 import backend as hdf5_backend

    victim = _victim(tmp_path)
    path = _hdf5_with_journal(tmp_path)
    (tmp_path / "data.h5.journal" / "evil.jrnl").symlink_to(victim)
    with pytest.raises(DatasetError, match="inside the dataset"):
        open_dataset(path)
    scan = hdf5_backend.scan_journal

    def scan_inside(file: Path, *a: Any, **kw: Any) -> Any:
        assert Path(os.path.realpath(file)) != victim, "the victim was read"
        return scan(file, *a, **kw)

    monkeypatch.setattr(hdf5_backend, "scan_journal", scan_inside)
    with open_writer(path, TASK, backend="hdf5") as w:
        assert [r.outcome for r in w.recovered] == ["dropped"]
    assert (tmp_path / "data.h5.journal" / "evil.jrnl.broken").is_symlink()
    _intact(victim)
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["ep-0"] and ds.verify().ok


def test_hdf5_journal_folder_that_is_a_link_out_is_refused(tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "x.jrnl").write_bytes(b"not demokit's")
    (tmp_path / "sub").mkdir()
    path = _hdf5_with_journal(tmp_path / "sub")
    (tmp_path / "sub" / "data.h5.journal").rmdir()
    (tmp_path / "sub" / "data.h5.journal").symlink_to(elsewhere)
    for opening in (lambda: open_dataset(path), lambda: open_writer(path, TASK, backend="hdf5")):
        with pytest.raises(DatasetError, match="inside the dataset"):
            opening()
    assert sorted(p.name for p in elsewhere.iterdir()) == ["x.jrnl"]
