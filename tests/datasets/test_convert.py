"""Converting between backends is lossless, atomic, and refuses to overwrite by default."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.convert import ConvertConfig, convert
from demokit.errors import ConfigError, DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode
from tests.datasets.kill_copy import run_and_kill


def _mixed_episodes() -> list:
    return [
        make_episode("a", length=30, seed=1),
        make_episode("b", length=1, seed=2, status="ended_by_operator"),
        make_episode("c", length=45, seed=3, status="salvaged"),
    ]


@pytest.mark.parametrize("images", [False, True])
def test_round_trip_is_lossless(tmp_path: Path, backend: str, images: bool) -> None:
    shape, dtype = ((20, 12, 3), "uint8") if images else ((11,), "float64")
    episodes = [
        make_episode(f"e{i}", length=20 + i, seed=i, obs_shape=shape, obs_dtype=dtype)
        for i in range(3)
    ]
    if not images:
        episodes = _mixed_episodes()
    src = tmp_path / ("src.h5" if backend == "hdf5" else "src")
    with open_writer(src, TASK, backend=backend) as w:
        stream_episode(w, episodes[0])
        for ep in episodes[1:]:
            w.add_episode(ep)
    other = "mcap" if backend == "hdf5" else "hdf5"
    mid = tmp_path / ("mid.h5" if other == "hdf5" else "mid")
    back = tmp_path / ("back.h5" if backend == "hdf5" else "back")
    calls: list[tuple[int, int]] = []
    r1 = convert(ConvertConfig(src, mid), progress=lambda d, t: calls.append((d, t)))
    assert r1.backend == other and r1.episodes == 3
    assert calls[-1] == (3, 3)
    r2 = convert(ConvertConfig(mid, back, backend=backend))
    assert r1.fingerprint == r2.fingerprint
    with open_dataset(src) as a, open_dataset(mid) as m, open_dataset(back) as b:
        assert m.backend == other and b.backend == backend
        assert a.episode_ids == m.episode_ids == b.episode_ids
        assert a.fingerprint() == m.fingerprint() == b.fingerprint()
        for eid in a.episode_ids:
            orig = a.load_episode(eid)
            assert_episodes_equal(m.load_episode(eid), orig)
            assert_episodes_equal(b.load_episode(eid), orig)
        for x, y in zip(a.episodes, b.episodes, strict=True):
            assert x.metadata == y.metadata and x.checksum == y.checksum


def test_existing_destination_needs_force(tmp_path: Path) -> None:
    src, dst = tmp_path / "src", tmp_path / "dst.h5"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    convert(ConvertConfig(src, dst))
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("b", seed=1))
    with pytest.raises(DatasetError, match="--force"):
        convert(ConvertConfig(src, dst))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["a"]  # untouched
    convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["a", "b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst.h5", "src"]


def test_failed_conversion_leaves_nothing(tmp_path: Path) -> None:
    src = tmp_path / "src"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a", length=10))
        w.add_episode(make_episode("b", length=10, seed=1, obs_shape=(3,)))  # another layout
    with pytest.raises(DatasetError, match="observations"):
        convert(ConvertConfig(src, tmp_path / "dst.h5"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src"]


def test_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--format"):
        ConvertConfig(tmp_path / "a", tmp_path / "b", backend="csv")
    with pytest.raises(DatasetError, match="Expected a dataset"):
        convert(ConvertConfig(tmp_path / "missing", tmp_path / "b"))
    src = tmp_path / "src"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with pytest.raises(DatasetError, match="other than SRC"):
        convert(ConvertConfig(src, src, force=True))


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_force_never_replaces_a_folder_of_user_files(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    src = runs / "alice.h5"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(runs / "bob.h5", TASK) as w:
        w.add_episode(make_episode("b", seed=1))
    (runs / "notes.txt").write_text("keep me")
    before = _tree(runs)
    with pytest.raises(DatasetError, match="holds"):
        convert(ConvertConfig(src, runs, backend="mcap", force=True))
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(DatasetError, match=r"folder of other files.*notes\.txt"):
        convert(ConvertConfig(src, other, backend="mcap", force=True))
    plain = tmp_path / "plain.h5"
    plain.write_text("not hdf5")
    with pytest.raises(DatasetError, match="not one"):
        convert(ConvertConfig(src, plain, force=True))
    folder = tmp_path / "folder"
    with open_writer(folder, TASK) as w:
        w.add_episode(make_episode("f"))
    with pytest.raises(DatasetError, match="inside the dataset"):
        convert(ConvertConfig(folder, folder / "copy.h5", force=True))
    assert _tree(runs) == before
    assert (other / "notes.txt").read_text() == "mine" and plain.read_text() == "not hdf5"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder", "other", "plain.h5", "runs"]
    assert sorted(p.name for p in folder.iterdir()) == ["episodes", "index.jsonl", "manifest.json"]


def test_force_refuses_a_dataset_holding_user_files(tmp_path: Path) -> None:
    src, dst = tmp_path / "src.h5", tmp_path / "dst"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
    (dst / "notes.txt").write_text("mine")
    (dst / "episodes" / "plot.png").write_bytes(b"png")
    with pytest.raises(DatasetError, match=r"2 other files.*notes\.txt"):
        convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["old"]
    (dst / "notes.txt").unlink()
    (dst / "episodes" / "plot.png").unlink()
    convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "src.h5"]


@pytest.mark.parametrize(
    "name",
    [
        "episodes/notes.tmp",
        "manifest.json.damaged-draft",
        "episodes/my-own-recording.mcap",
        "episodes/my-own-recording.mcap.tmp",
        ".index.jsonl.notes.tmp",
    ],
)
def test_force_refuses_user_files_named_like_demokits(tmp_path: Path, name: str) -> None:
    src, dst = tmp_path / "src.h5", tmp_path / "dst"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
    (dst / name).write_bytes(b"the user's own")
    with pytest.raises(DatasetError, match=r"1 other files") as err:
        convert(ConvertConfig(src, dst, force=True))
    assert name in str(err.value) and len(str(err.value).splitlines()) == 1
    assert (dst / name).read_bytes() == b"the user's own"
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["old"]


def test_force_refuses_a_user_file_in_an_hdf5_journal(tmp_path: Path) -> None:
    src, dst = tmp_path / "src", tmp_path / "dst.h5"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
    journal = tmp_path / "dst.h5.journal"
    journal.mkdir(exist_ok=True)
    (journal / "notes.tmp").write_text("mine")
    with pytest.raises(DatasetError, match=r"notes\.tmp"):
        convert(ConvertConfig(src, dst, force=True))
    assert (journal / "notes.tmp").read_text() == "mine"


def test_force_replaces_demokits_own_leftovers(tmp_path: Path) -> None:
    """An unindexed episode file, a cut-off write's .tmp and repair's damaged copy are ours."""
    src, dst = tmp_path / "src.h5", tmp_path / "dst"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
        w.add_episode(make_episode("gone", seed=4))
    episodes = dst / "episodes"
    (episodes / "gone.mcap").rename(episodes / "gone.mcap.tmp")  # the write was cut off
    (dst / "index.jsonl").write_text((dst / "index.jsonl").read_text().splitlines()[0] + "\n")
    (dst / "manifest.json.damaged-20260101T000000").write_text("{")
    convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "src.h5"]


def test_force_replaces_an_hdf5_dataset_and_its_journal(tmp_path: Path) -> None:
    src, dst = tmp_path / "src", tmp_path / "dst.h5"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    journal = tmp_path / "dst.h5.journal"
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
        stream_episode(w, make_episode("pending", seed=4))
        (segment,) = journal.glob("*.jrnl")
        kept = segment.read_bytes()  # "pending": finished, not merged yet
    journal.mkdir()
    segment.write_bytes(kept)
    with open_dataset(dst) as ds:
        assert sorted(ds.episode_ids) == ["old", "pending"]
    convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["a"]
    assert not journal.exists() and not (tmp_path / "dst.h5.lock").exists()
    assert not [p for p in tmp_path.iterdir() if "replaced" in p.name]


def test_force_waits_for_no_writer(tmp_path: Path) -> None:
    src, dst = tmp_path / "src", tmp_path / "dst"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("a"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=3))
        with pytest.raises(DatasetError, match="other writer"):
            convert(ConvertConfig(src, dst, force=True))
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["old"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "src"]


@pytest.mark.parametrize("to", ["dst", "dst.h5"])
def test_a_killed_conversion_leaves_a_copy_the_next_run_removes(tmp_path: Path, to: str) -> None:
    src, dst = tmp_path / "src", tmp_path / to
    with open_writer(src, TASK) as w:
        for i in range(3):
            w.add_episode(make_episode(f"e{i}", length=10, seed=i))
    (tmp_path / f".{to}.converting-12345").mkdir()  # not provably demokit's: kept
    run_and_kill("convert", src, dst, "copying")
    left = sorted(p.name for p in tmp_path.iterdir() if ".converting-" in p.name)
    assert any(n.endswith(".staging") for n in left) and len(left) >= 3, left
    convert(ConvertConfig(src, dst))
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(["src", to, f".{to}.converting-12345"])
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["e0", "e1", "e2"]


def test_a_conversion_killed_in_its_swap_puts_the_old_dataset_back(tmp_path: Path) -> None:
    src, dst = tmp_path / "src", tmp_path / "dst"
    with open_writer(src, TASK) as w:
        w.add_episode(make_episode("new"))
    with open_writer(dst, TASK) as w:
        w.add_episode(make_episode("old", seed=1))
    run_and_kill("convert", src, dst, "swapping")
    assert not dst.exists()  # moved aside, the copy not yet in place
    with pytest.raises(DatasetError, match="--force"):  # the old one is back, and kept
        convert(ConvertConfig(src, dst))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dst", "src"]
    with open_dataset(dst) as ds:
        assert ds.episode_ids == ["old"]
