"""Index rows are checked field by field against their episodes; a bad index line is one line.

Every test damages one index row (or line) the way a flipped bit or a crash does,
and checks that ``verify`` names it, that ``verify --repair`` rebuilds it, and
that the reads which rank by return (fit, stats --q) refuse it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import h5py
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.repair import repair_dataset
from demokit.datasets.tools.verify import check_rows, verify_dataset
from demokit.errors import IntegrityError
from tests.datasets.conftest import TASK, make_episode

Edit = Callable[[str], str]


def _dataset(path: Path, backend: str) -> Path:
    with open_writer(path, TASK, backend=backend) as w:
        for i in range(3):
            w.add_episode(make_episode(f"ep-{i}", length=8 + i, seed=i))
    return path


@pytest.fixture
def mcap(tmp_path: Path) -> Path:
    return _dataset(tmp_path / "d", "mcap")


@pytest.fixture
def h5(tmp_path: Path) -> Path:
    return _dataset(tmp_path / "d.h5", "hdf5")


def _flip_digit(text: str, key: str) -> str:
    """``text`` (one index row's JSON) with one bit of the first digit of ``key``'s value
    flipped: a digit XOR 1 is another digit."""
    at = text.index(f'"{key}":') + len(key) + 3
    while not text[at].isdigit():
        at += 1
    return text[:at] + chr(ord(text[at]) ^ 0x01) + text[at + 1 :]


def _edit_mcap_row(path: Path, line: int, edit: Edit) -> tuple[str, str]:
    index = path / "index.jsonl"
    lines = index.read_text().splitlines(keepends=True)
    old = lines[line]
    lines[line] = edit(old)
    index.write_text("".join(lines))
    return old, lines[line]


def _edit_h5_row(path: Path, row: int, edit: Edit) -> tuple[str, str]:
    with h5py.File(path, "a") as f:
        old = f["index/info"].asstr()[row]
        new = edit(old)
        f["index/info"][row] = new
    return old, new


def _edit(path: Path, backend: str, row: int, edit: Edit) -> tuple[str, str]:
    return (_edit_mcap_row if backend == "mcap" else _edit_h5_row)(path, row, edit)


def _data(tmp_path: Path, backend: str) -> Path:
    return _dataset(tmp_path / ("d.h5" if backend == "hdf5" else "d"), backend)


@pytest.mark.parametrize("key", ["proxy_return", "true_return"])
def test_a_flipped_return_digit_is_caught_and_repaired(
    tmp_path: Path, backend: str, key: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _data(tmp_path, backend)
    with open_dataset(path) as ds:
        before = {i.episode_id: getattr(i, key) for i in ds.episodes}
    _edit(path, backend, 1, lambda text: _flip_digit(text, key))
    with open_dataset(path) as ds:
        flipped = getattr(ds.episodes[1], key)
    assert flipped != before["ep-1"]
    report = verify_dataset(path)
    [problem] = report.problems
    assert (problem.kind, problem.episode_id) == ("mismatch", "ep-1")
    assert f"{key} {flipped!r} in the index, {before['ep-1']!r} in the episode" in problem.message
    assert main(["verify", str(path)]) == 1
    assert f"{key} {flipped!r} in the index" in capsys.readouterr().out
    repaired = repair_dataset(path)
    assert repaired.changed and "ep-1" in " ".join(repaired.actions)
    assert verify_dataset(path).ok
    with open_dataset(path) as ds:
        assert {i.episode_id: getattr(i, key) for i in ds.episodes} == before


def test_a_row_of_the_wrong_length_is_repaired(tmp_path: Path, backend: str) -> None:
    path = _data(tmp_path, backend)
    _edit(path, backend, 1, lambda text: text.replace('"length":9', '"length":8'))
    report = verify_dataset(path)
    assert not report.ok
    assert {p.episode_id for p in report.problems} == {"ep-1"}
    assert any("length" in p.message or "steps" in p.message for p in report.problems)
    repaired = repair_dataset(path)
    assert repaired.changed
    assert verify_dataset(path).ok
    with open_dataset(path) as ds:
        assert {i.episode_id: i.length for i in ds.episodes} == {"ep-0": 8, "ep-1": 9, "ep-2": 10}
        assert ds.load_episode("ep-1").length == 9


def test_metadata_that_differs_is_named(mcap: Path) -> None:
    _edit_mcap_row(mcap, 0, lambda text: text.replace('"scripted:test"', '"scripted:tess"'))
    [problem] = verify_dataset(mcap).problems
    assert problem.kind == "mismatch" and problem.episode_id == "ep-0"
    assert "metadata operator 'scripted:tess' in the index, 'scripted:test'" in problem.message
    assert "length" not in problem.message
    repair_dataset(mcap)
    assert verify_dataset(mcap).ok


def test_a_flipped_checksum_in_an_mcap_row_is_the_row_not_the_data(mcap: Path) -> None:
    def flip(text: str) -> str:
        at = text.index('"checksum":"') + len('"checksum":"')
        return text[:at] + ("0" if text[at] != "0" else "1") + text[at + 1 :]

    _edit_mcap_row(mcap, 2, flip)
    [problem] = verify_dataset(mcap).problems
    assert (problem.kind, problem.episode_id) == ("mismatch", "ep-2")
    assert "checksum" in problem.message
    repair_dataset(mcap)
    assert verify_dataset(mcap).ok


def test_a_wrong_hdf5_location_is_caught_and_repaired(h5: Path) -> None:
    _edit_h5_row(h5, 1, lambda text: text.replace('"index row 1"', '"index row 7"'))
    [problem] = verify_dataset(h5).problems
    assert problem.kind == "mismatch" and problem.episode_id == "ep-1"
    assert "location 'index row 7' in the index, 'index row 1'" in problem.message
    repair_dataset(h5)
    assert verify_dataset(h5).ok


def test_check_rows_reads_only_rewards_and_names_the_row(h5: Path) -> None:
    _edit_h5_row(h5, 1, lambda text: _flip_digit(text, "proxy_return"))
    with open_dataset(h5) as ds:
        [problem] = check_rows(ds)
        assert problem.episode_id == "ep-1" and "proxy_return" in problem.message
        assert check_rows(ds, [ds.episodes[0], ds.episodes[2]]) == []


def test_a_non_utf8_byte_in_the_index_is_one_line_everywhere(
    mcap: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    index = mcap / "index.jsonl"
    lines = index.read_bytes().splitlines(keepends=True)
    lines[1] = lines[1][:20] + b"\xff" + lines[1][21:]
    index.write_bytes(b"".join(lines))
    with pytest.raises(IntegrityError, match="line 2 of") as exc:
        open_dataset(mcap)
    assert "demokit verify --repair" in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(IntegrityError, match="verify --repair"):
        open_writer(mcap, TASK)  # record appends through this: it refuses in one line
    capsys.readouterr()
    for args in (["stats", str(mcap)], ["stats", str(mcap), "--q", "0.5"]):
        assert main(args) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert "line 2" in err and "0xff" in err
    report = verify_dataset(mcap)
    [problem] = report.problems
    assert problem.location == "index.jsonl:2" and "UTF-8" in problem.message
    repaired = repair_dataset(mcap)
    assert any("1 damaged lines (line 2)" in a for a in repaired.actions)
    assert verify_dataset(mcap).ok
    with open_dataset(mcap) as ds:
        assert sorted(ds.episode_ids) == ["ep-0", "ep-1", "ep-2"]


def test_an_index_line_that_is_not_json_is_reported(mcap: Path) -> None:
    _edit_mcap_row(mcap, 1, lambda text: "not json at all\n")
    [problem] = verify_dataset(mcap).problems
    assert problem.location == "index.jsonl:2" and "not" in problem.message
    repair_dataset(mcap)
    assert verify_dataset(mcap).ok


def test_a_torn_last_row_is_cut_before_the_next_row_is_appended(mcap: Path) -> None:
    index = mcap / "index.jsonl"
    lines = index.read_text().splitlines(keepends=True)
    index.write_text(lines[0] + lines[1] + lines[2][:30])  # ep-2's row cut off by a crash
    with open_dataset(mcap) as ds:
        assert len(ds) == 3  # (ep-2 from its file's end marker)
    with open_writer(mcap, TASK) as w:
        w.add_episode(make_episode("ep-3", length=5, seed=3))
    with open_dataset(mcap) as ds:
        assert sorted(ds.episode_ids) == ["ep-0", "ep-1", "ep-2", "ep-3"]
    assert verify_dataset(mcap).ok


def test_a_manifest_of_another_task_than_its_episodes_fails_verify(mcap: Path) -> None:
    manifest = json.loads((mcap / "manifest.json").read_text())
    manifest["task_id"] = "demokit/HopperRR-v0"
    (mcap / "manifest.json").write_text(json.dumps(manifest))
    report = verify_dataset(mcap, rewards=False)
    assert not report.ok
    assert {p.episode_id for p in report.problems if "another task" in p.message} == {
        "ep-0",
        "ep-1",
        "ep-2",
    }


def test_an_empty_episode_file_is_a_harmless_leftover(mcap: Path) -> None:
    (mcap / "episodes" / "ep-9.mcap").write_bytes(b"")
    report = verify_dataset(mcap)
    assert report.ok
    assert any("ep-9.mcap is an empty file" in n and "nothing is lost" in n for n in report.notes)
    repair_dataset(mcap)  # nothing proves the file is demokit's: it is kept, and still no alarm
    assert (mcap / "episodes" / "ep-9.mcap").read_bytes() == b""
    again = verify_dataset(mcap)
    assert again.ok and any("delete it yourself" in n for n in again.notes)


def test_fit_refuses_a_row_whose_return_disagrees(
    tmp_path: Path, backend: str, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("torch")
    from demokit.training.fit import FitConfig
    from demokit.training.select import select_episodes

    path = _data(tmp_path, backend)
    _edit(path, backend, 0, lambda text: _flip_digit(text, "proxy_return"))
    config = FitConfig(dataset=path, out=tmp_path / "out", qs=(0.5,), progress=False)
    with open_dataset(path) as ds, pytest.raises(IntegrityError, match="ep-0") as exc:
        select_episodes(
            ds,
            config.qs,
            rank_by=config.rank_by,
            statuses=config.statuses,
            verify=config.verify,
            source="d",
        )
    assert "proxy_return" in str(exc.value) and "verify --repair" in str(exc.value)
    unchecked = FitConfig(
        dataset=path, out=tmp_path / "out", qs=(0.5,), progress=False, verify=False
    )
    with open_dataset(path) as ds:
        select_episodes(
            ds,
            unchecked.qs,
            rank_by=unchecked.rank_by,
            statuses=unchecked.statuses,
            verify=False,
            source="d",
        )
    err = capsys.readouterr().err
    assert "not checked" in err and len(err.strip().splitlines()) == 1


def test_a_full_disk_names_the_file_and_the_write(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import errno
    import os

    from demokit import cli
    from demokit.datasets.core import _files

    target = tmp_path / "index.jsonl"
    fd = os.open(target, os.O_WRONLY | os.O_CREAT)

    def full(fd: int, data: object) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(_files.os, "write", full)
    try:
        with pytest.raises(OSError) as exc:
            _files.write_all(fd, [b"row\n"], target)
    finally:
        monkeypatch.undo()
        os.close(fd)
    assert exc.value.filename == str(target) and "writing 4 bytes" in str(exc.value.strerror)

    def invoke(args: list[str]) -> int:
        raise exc.value

    monkeypatch.setattr(cli, "_invoke", invoke)
    assert cli.main(["record"]) == 1
    [line] = capsys.readouterr().err.strip().splitlines()
    assert str(target) in line and "writing" in line and "free space" in line


def test_an_empty_journal_segment_is_not_damage(h5: Path) -> None:
    with open_writer(h5, TASK, backend="hdf5") as w:
        episode = make_episode("ep-3", length=6, seed=3)
        open_episode = w.begin_episode(episode.metadata, episode.observations[0])
        report = verify_dataset(h5)  # the writer's new segment holds no step yet
        assert report.ok, report.problems
        assert any("a writer has the dataset open" in n for n in report.notes)
        open_episode.discard()
    segment = h5.with_name(h5.name + ".journal") / "000009.jrnl"
    segment.parent.mkdir(exist_ok=True)
    segment.write_bytes(b"")  # what a kill leaves of a segment just created
    report = verify_dataset(h5)
    assert report.ok, report.problems  # no alarm: the segment holds no episode
    with open_writer(h5, TASK, backend="hdf5"):
        pass  # the next writer clears it
    assert not segment.exists()


def test_stats_q_refuses_a_row_whose_return_disagrees(
    mcap: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _edit_mcap_row(mcap, 1, lambda text: _flip_digit(text, "proxy_return"))
    assert main(["stats", str(mcap)]) == 0  # (no ranking: the index as stored)
    capsys.readouterr()
    assert main(["stats", str(mcap), "--q", "0.5"]) == 1
    [line] = capsys.readouterr().err.strip().splitlines()
    assert "ep-1" in line and "proxy_return -8.0 in the index, -9.0" in line
    assert "verify --repair" in line


def test_browse_refuses_a_row_whose_return_disagrees(h5: Path, tmp_path: Path) -> None:
    pytest.importorskip("PIL")
    from demokit.viewer.browse import BrowseConfig, browse

    _edit_h5_row(h5, 1, lambda text: _flip_digit(text, "proxy_return"))
    out = tmp_path / "site"
    with pytest.raises(IntegrityError, match=r"ep-1.*proxy_return"):
        browse(BrowseConfig(h5, out, qs=(1.0, 0.5), previews=0))
    assert not out.exists()


def test_a_new_episode_goes_past_a_kept_leftover_file(mcap: Path) -> None:
    # an empty file of the next id (a kill just after it was created, before its first
    # bytes): kept, since nothing proves it is demokit's, and the next id goes past it
    with open_dataset(mcap) as ds:
        n = len(ds)
    leftover = mcap / "episodes" / f"ep-{n:06d}.mcap"
    leftover.write_bytes(b"")
    with open_writer(mcap, TASK, backend="mcap") as w:
        new_id = w.next_episode_id()
        w.add_episode(make_episode(new_id, length=4, seed=9))
    assert new_id == f"ep-{n + 1:06d}" and leftover.read_bytes() == b""
    assert verify_dataset(mcap).ok
