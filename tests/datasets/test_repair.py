"""Manifests and index rows are checked on open; ``verify --repair`` rebuilds them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.repair import repair_dataset
from demokit.datasets.tools.verify import verify_dataset
from demokit.errors import DatasetError, IntegrityError
from tests.datasets.conftest import TASK, make_episode


@pytest.fixture
def mcap_dataset(tmp_path: Path) -> Path:
    path = tmp_path / "d"
    with open_writer(path, TASK) as w:
        for i in range(3):
            w.add_episode(make_episode(f"ep-{i}", length=8 + i, seed=i))
    return path


def _one_line(exc: pytest.ExceptionInfo[BaseException]) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize("text", ["[1, 2, 3]", "null", '"x"', "7", "{not json"])
def test_manifest_of_the_wrong_shape_is_one_error(mcap_dataset: Path, text: str) -> None:
    (mcap_dataset / "manifest.json").write_text(text)
    for opener in (lambda: open_dataset(mcap_dataset), lambda: open_writer(mcap_dataset, TASK)):
        with pytest.raises(DatasetError) as exc:
            opener()
        assert f"demokit verify --repair {mcap_dataset}" in _one_line(exc)


@pytest.mark.parametrize(
    ("change", "match"),
    [({"schema_version": "99"}, "schema_version '1'.*got '99'"),
     ({"schema_version": 1}, "got 1;"),
     ({"task_id": 5}, "task_id.*got 5"),
     ({"task_id": ""}, "task_id")],
)  # fmt: skip
def test_manifest_version_and_task_are_checked(
    mcap_dataset: Path, change: dict[str, object], match: str
) -> None:
    file = mcap_dataset / "manifest.json"
    file.write_text(json.dumps({**json.loads(file.read_text()), **change}))
    before = _tree(mcap_dataset)
    for opener in (lambda: open_dataset(mcap_dataset), lambda: open_writer(mcap_dataset, TASK)):
        with pytest.raises(DatasetError, match=match) as exc:
            opener()
        _one_line(exc)
    assert _tree(mcap_dataset) == before  # nothing appended


def test_hdf5_schema_version_and_task_are_checked(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        w.add_episode(make_episode("a"))
    for key, value, match in (("schema_version", "99", "got '99'"), ("task_id", 5, "got 5")):
        with h5py.File(path, "a") as f:
            old = f.attrs[key]
            f.attrs[key] = value
        for opener in (lambda: open_dataset(path), lambda: open_writer(path, TASK)):
            with pytest.raises(DatasetError, match=match) as exc:
                opener()
            _one_line(exc)
        with h5py.File(path, "a") as f:
            f.attrs[key] = old
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a"]


@pytest.mark.parametrize(
    "row", ['{"metadata": 7}', "[]", "7", '{"length": "x"}', '"x"', "null", '{"metadata": {}}']
)
def test_damaged_index_row_is_one_error_and_repair_rebuilds_it(
    mcap_dataset: Path, row: str
) -> None:
    index = mcap_dataset / "index.jsonl"
    lines = index.read_text().splitlines(keepends=True)
    damaged = lines[0] + row + "\n" + lines[2]  # the row of ep-1 is replaced
    index.write_text(damaged)
    for opener in (lambda: open_dataset(mcap_dataset), lambda: open_writer(mcap_dataset, TASK)):
        with pytest.raises(IntegrityError, match="line 2 of") as exc:
            opener()
        assert "demokit verify --repair" in _one_line(exc)
    report = verify_dataset(mcap_dataset)
    assert not report.ok and report.problems[0].kind == "unreadable"
    repaired = repair_dataset(mcap_dataset)
    assert repaired.changed
    assert any("1 damaged lines (line 2)" in a for a in repaired.actions)
    assert any("ep-1.mcap: indexed" in a for a in repaired.actions)  # from its end marker
    with open_dataset(mcap_dataset) as ds:
        assert sorted(ds.episode_ids) == ["ep-0", "ep-1", "ep-2"]
    assert verify_dataset(mcap_dataset).ok
    kept = [p for p in mcap_dataset.iterdir() if p.name.startswith("index.jsonl.damaged")]
    assert len(kept) == 1 and kept[0].read_text() == damaged


def test_lost_manifest_is_rebuilt_from_the_episodes(mcap_dataset: Path, tmp_path: Path) -> None:
    with open_dataset(mcap_dataset) as ds:
        fingerprint = ds.fingerprint()
    (mcap_dataset / "manifest.json").unlink()
    (mcap_dataset / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"without its manifest\.json.*--repair") as exc:
        open_dataset(mcap_dataset)
    _one_line(exc)
    assert main(["verify", "--repair", str(mcap_dataset)]) == 0
    with open_dataset(mcap_dataset) as ds:
        assert ds.task_id == TASK and ds.fingerprint() == fingerprint
    assert (mcap_dataset / "notes.txt").read_text() == "mine"
    assert repair_dataset(mcap_dataset).actions == ()  # nothing left to do
    with open_writer(mcap_dataset, TASK) as w:  # and it takes new episodes again
        w.add_episode(make_episode("ep-3", seed=3))


def test_repair_refuses_what_it_cannot_rebuild(mcap_dataset: Path, tmp_path: Path) -> None:
    file = mcap_dataset / "manifest.json"
    for manifest, match in (
        ({"format": "other-tool"}, "another tool"),
        ({"format": "demokit-dataset", "backend": "mcap", "schema_version": "99"}, "'99'"),
    ):
        file.write_text(json.dumps(manifest))
        before = _tree(mcap_dataset)
        with pytest.raises(DatasetError, match=match):
            repair_dataset(mcap_dataset)
        assert _tree(mcap_dataset) == before
    mixed = tmp_path / "mixed"
    with open_writer(mixed, TASK) as w:
        w.add_episode(make_episode("a"))
    other = tmp_path / "other"
    with open_writer(other, "demokit/HopperRR-v0") as w:
        w.add_episode(make_episode("b", task_id="demokit/HopperRR-v0"))
    (other / "episodes" / "b.mcap").rename(mixed / "episodes" / "b.mcap")
    (mixed / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="one task"):
        repair_dataset(mixed)
    assert not (mixed / "manifest.json").exists()
    plain = tmp_path / "plain"
    plain.mkdir()
    with pytest.raises(DatasetError, match="Expected a demokit dataset to repair"):
        repair_dataset(plain)


def test_repair_takes_in_an_interrupted_hdf5_journal(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        w.add_episode(make_episode("a"))
    episode = make_episode("c", length=20, seed=1)
    with open_writer(tmp_path / "x.h5", TASK) as w:  # an episode cut off after a flush
        ep = w.begin_episode(episode.metadata, episode.observations[0])
        for t in range(10):
            ep.step(int(episode.actions[t]), episode.observations[t + 1], -1.0, 0.0, False, False,
                    {k: v[t] for k, v in episode.channels.items()})  # fmt: skip
        ep.flush()
        (segment,) = (tmp_path / "x.h5.journal").glob("*.jrnl")
        journal = segment.read_bytes()
        ep.discard()
    (tmp_path / "d.h5.journal").mkdir()
    (tmp_path / "d.h5.journal" / "c.jrnl").write_bytes(journal)
    report = repair_dataset(path)
    assert any("salvaged" in a for a in report.actions)
    assert not (tmp_path / "d.h5.journal").exists()
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a", "c"] and ds.episodes[1].metadata.status == "salvaged"
    assert repair_dataset(path).actions == ()
