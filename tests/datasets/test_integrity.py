"""Integrity: damaged, truncated and interrupted data is found and named, the rest readable."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.verify import verify_dataset
from demokit.errors import DatasetError, IntegrityError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode


def _three(path: Path, backend: str) -> list:
    episodes = [make_episode(f"ep-{i}", length=200, seed=i) for i in range(3)]
    with open_writer(path, TASK, backend=backend) as w:
        for ep in episodes:
            stream_episode(w, ep)
    return episodes


def _assert_rest_readable(path: Path, episodes: list, bad: str) -> None:
    with open_dataset(path) as ds:
        for ep in episodes:
            if ep.episode_id != bad:
                assert_episodes_equal(ds.load_episode(ep.episode_id), ep)


@pytest.mark.parametrize("cut", [0.5, 0.97])
def test_truncated_mcap_file_is_reported(tmp_path: Path, cut: float) -> None:
    path = tmp_path / "d"
    episodes = _three(path, "mcap")
    f = path / "episodes" / "ep-1.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * cut)])
    report = verify_dataset(path)
    assert not report.ok
    [problem] = report.problems
    assert problem.episode_id == "ep-1" and problem.location == "ep-1.mcap"
    assert problem.kind in ("truncated", "interrupted")
    _assert_rest_readable(path, episodes, "ep-1")
    if cut < 0.9:
        with open_dataset(path) as ds, pytest.raises(IntegrityError, match="ep-1"):
            ds.load_episode("ep-1")


@pytest.mark.parametrize("where", [0.1, 0.3, 0.5, 0.7, 0.9, 0.99])
def test_bit_flip_anywhere_in_mcap_file_is_reported(tmp_path: Path, where: float) -> None:
    path = tmp_path / "d"
    episodes = _three(path, "mcap")
    f = path / "episodes" / "ep-2.mcap"
    data = bytearray(f.read_bytes())
    data[int(len(data) * where)] ^= 0x10
    f.write_bytes(bytes(data))
    report = verify_dataset(path)
    assert [(p.episode_id, p.location) for p in report.problems] == [("ep-2", "ep-2.mcap")]
    _assert_rest_readable(path, episodes, "ep-2")


def test_changed_value_in_hdf5_fails_its_checksum_only(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    episodes = _three(path, "hdf5")
    with h5py.File(path, "r") as f:  # find the bytes of episode 1's first true reward
        ds = f["data/true_rewards"]
        chunk = ds.id.get_chunk_info(0)
        assert ds.compression is None
        offset = chunk.byte_offset + 200 * 8
    data = bytearray(path.read_bytes())
    data[offset + 3] ^= 0x01
    path.write_bytes(bytes(data))
    report = verify_dataset(path)
    assert [(p.kind, p.episode_id) for p in report.problems] == [("checksum", "ep-1")]
    assert "d.h5" in report.problems[0].message
    _assert_rest_readable(path, episodes, "ep-1")


@pytest.mark.parametrize("cut", [0.3, 0.9])
def test_truncated_hdf5_file_is_one_clear_error(tmp_path: Path, cut: float) -> None:
    path = tmp_path / "d.h5"
    _three(path, "hdf5")
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(IntegrityError, match="damaged or truncated"):
        open_dataset(path)
    report = verify_dataset(path)
    assert not report.ok and report.problems[0].kind == "unreadable"


def test_tampered_hdf5_index_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    _three(path, "hdf5")
    with h5py.File(path, "a") as f:
        f["index/step_offset"][1] = 190  # episode 0 now looks 10 steps short
    with open_dataset(path) as ds:
        with pytest.raises(IntegrityError, match="ep-0"):
            ds.load_episode("ep-0")
        assert {p.episode_id for p in ds.verify().problems} >= {"ep-0"}


def test_interrupted_episode_is_salvaged_and_reported(tmp_path: Path, backend: str) -> None:
    """Copy a dataset while an episode is open: the copy holds an interrupted episode."""
    path = tmp_path / ("d.h5" if backend == "hdf5" else "d")
    copy = tmp_path / ("c.h5" if backend == "hdf5" else "c")
    full = make_episode("open", length=100, seed=5)
    with open_writer(path, TASK, backend=backend) as w:
        stream_episode(w, make_episode("done", length=30, seed=1))
        ep = w.begin_episode(full.metadata, full.observations[0])
        for t in range(60):
            ep.step(
                full.actions[t],
                full.observations[t + 1],
                float(full.proxy_rewards[t]),
                float(full.true_rewards[t]),
                False,
                False,
                {k: v[t] for k, v in full.channels.items()},
                float(full.timestamps[t]),
            )
            if t == 39:
                ep.flush()
        if backend == "hdf5":
            shutil.copy(path, copy)
            shutil.copytree(path.with_name(path.name + ".journal"), copy.with_name("c.h5.journal"))
        else:
            shutil.copytree(path, copy, ignore=shutil.ignore_patterns(".lock"))
        ep.discard()
    with open_dataset(copy) as ds:
        assert ds.episode_ids == ["done", "open"]
        info = ds.episodes[1]
        assert info.metadata.status == "salvaged" and info.length == 40
        back = ds.load_episode("open")
        np.testing.assert_array_equal(back.observations, full.observations[:41])
        report = ds.verify()
        assert [(p.kind, p.episode_id) for p in report.problems] == [("interrupted", "open")]
    with open_writer(copy, TASK) as w:
        outcomes = {r.episode_id: r.outcome for r in w.recovered}
        assert outcomes["open"] == "salvaged"
    assert verify_dataset(copy).ok
    with open_dataset(copy) as ds:
        assert ds.episodes[1].metadata.status == "salvaged"
        assert ds.episodes[1].checksum == ds.load_episode("open").checksum()


def test_arrays_that_disagree_in_length_are_refused() -> None:
    ep = make_episode("x", length=10)
    with pytest.raises(IntegrityError, match="Expected 10 rows of true_rewards in episode x"):
        type(ep)(**{**ep.__dict__, "true_rewards": ep.true_rewards[:9]})


def test_open_dataset_messages_say_what_to_do(tmp_path: Path) -> None:
    bogus = tmp_path / "bogus.h5"
    bogus.write_bytes(b"not hdf5 at all")
    with pytest.raises(DatasetError, match="Expected a demokit dataset"):
        open_dataset(bogus)
    manifest_only = tmp_path / "m"
    manifest_only.mkdir()
    (manifest_only / "manifest.json").write_text("{broken")
    with pytest.raises(DatasetError, match=r"manifest\.json"):
        open_dataset(manifest_only)


def test_every_flipped_byte_of_an_episode_file_is_caught(tmp_path: Path) -> None:
    """Fuzz: one flipped bit at many random places; verify names the episode every time."""
    path = tmp_path / "d"
    with open_writer(path, TASK) as w:
        stream_episode(w, make_episode("ep-0", length=40))
    f = path / "episodes" / "ep-0.mcap"
    clean = f.read_bytes()
    rng = np.random.default_rng(1)
    for pos in rng.choice(len(clean), 60, replace=False):
        data = bytearray(clean)
        data[pos] ^= 1 << int(rng.integers(8))
        f.write_bytes(bytes(data))
        report = verify_dataset(path)
        assert {p.episode_id for p in report.problems} == {"ep-0"}, (pos, report)
    f.write_bytes(clean)
    assert verify_dataset(path).ok


@pytest.mark.parametrize(
    ("find", "flip"),
    [
        (b"reset_observation", 0),  # the key of the reset observation in the start marker
        (bytes([0x0F, 4, 0, 0, 0, 0, 0, 0, 0]), 1),  # the length of the data end record
    ],
)
def test_a_flip_in_a_marker_or_the_data_end_is_caught(
    tmp_path: Path, find: bytes, flip: int
) -> None:
    path = tmp_path / "d"
    with open_writer(path, TASK) as w:
        stream_episode(w, make_episode("ep-0", length=40))
    f = path / "episodes" / "ep-0.mcap"
    data = bytearray(f.read_bytes())
    data[data.index(find) + flip] ^= 0x80
    f.write_bytes(bytes(data))
    report = verify_dataset(path)
    assert [(p.kind, p.episode_id) for p in report.problems] == [("checksum", "ep-0")], report


def test_flipped_bytes_in_the_hdf5_journal_are_caught(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    full = make_episode("ep-0", length=40)
    with open_writer(path, TASK) as w:
        ep = w.begin_episode(full.metadata, full.observations[0])
        for t in range(40):
            ep.step(
                full.actions[t],
                full.observations[t + 1],
                0.0,
                0.0,
                False,
                False,
                {k: v[t] for k, v in full.channels.items()},
                float(full.timestamps[t]),
            )
        ep.flush()
        (journal,) = path.with_name("d.h5.journal").glob("*.jrnl")
        clean = journal.read_bytes()
        ep.discard()
    journal.parent.mkdir()
    rng = np.random.default_rng(2)
    for pos in rng.choice(len(clean), 40, replace=False):
        data = bytearray(clean)
        data[pos] ^= 1 << int(rng.integers(8))
        journal.write_bytes(bytes(data))
        with open_dataset(path) as ds:  # never an exception: salvaged up to the damage, or reported
            report = ds.verify()
            assert [p.episode_id for p in report.problems] in (["ep-0"], [None]), pos
            assert report.problems[0].location == journal.name
            for info in ds.episodes:
                assert info.metadata.status == "salvaged" and info.length <= 40
