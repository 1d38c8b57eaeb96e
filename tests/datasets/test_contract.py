"""The store's contract, run against every backend (the ``backend`` fixture)."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import EpisodeMetadata, open_dataset, open_writer
from demokit.datasets.core import _files
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode


def test_streamed_episodes_read_back_equal(dataset_path: Path, backend: str) -> None:
    episodes = [make_episode(f"ep-{i:06d}", length=40 + i, seed=i) for i in range(3)]
    with open_writer(dataset_path, TASK, backend=backend) as w:
        infos = [stream_episode(w, ep) for ep in episodes]
    with open_dataset(dataset_path) as ds:
        assert ds.backend == backend
        assert ds.task_id == TASK
        assert ds.episode_ids == [e.episode_id for e in episodes]
        for ep, info, row in zip(episodes, infos, ds.episodes, strict=True):
            assert row.length == ep.length
            assert row.proxy_return == pytest.approx(ep.proxy_return)
            assert row.true_return == pytest.approx(ep.true_return)
            assert row.implicit_return == pytest.approx(ep.implicit_return)
            assert row.checksum == info.checksum == ep.checksum()
            assert_episodes_equal(ds.load_episode(ep.episode_id), ep)


def test_added_episodes_keep_dtypes_and_metadata(dataset_path: Path, backend: str) -> None:
    ep = make_episode("a", obs_shape=(3, 4), obs_dtype="float64", seed=3)
    ep2 = make_episode(
        "b", obs_shape=(3, 4), obs_dtype="float64", seed=4, status="ended_by_operator"
    )
    with open_writer(dataset_path, TASK, backend=backend) as w:
        info = w.add_episode(ep)
        w.add_episode(ep2)
        assert info.checksum == ep.checksum()
    with open_dataset(dataset_path) as ds:
        assert_episodes_equal(ds.load_episode("a"), ep)
        back = ds.load_episode("b")
        assert back.metadata.status == "ended_by_operator"
        assert_episodes_equal(back, ep2)


def test_image_observations_round_trip(dataset_path: Path, backend: str) -> None:
    ep = make_episode("img", length=20, obs_shape=(24, 16, 3), obs_dtype="uint8")
    with open_writer(dataset_path, TASK, backend=backend) as w:
        stream_episode(w, ep)
        w.add_episode(make_episode("img2", length=5, obs_shape=(24, 16, 3), obs_dtype="uint8"))
    with open_dataset(dataset_path) as ds:
        assert_episodes_equal(ds.load_episode("img"), ep)
        flat = ds.load_arrays(["observations", "actions"])
        assert flat["observations"].shape == (21 + 6, 24, 16, 3)
        np.testing.assert_array_equal(flat["observations"][flat.obs_slice(0)], ep.observations)


def test_load_arrays_offsets_and_subsets(dataset_path: Path, backend: str) -> None:
    episodes = [make_episode(f"e{i}", length=10 + 5 * i, seed=i) for i in range(4)]
    with open_writer(dataset_path, TASK, backend=backend) as w:
        for ep in episodes:
            w.add_episode(ep)
    names = [
        "observations",
        "actions",
        "proxy_rewards",
        "true_rewards",
        "terminated",
        "truncated",
        "timestamps",
        "channel:position",
        "channel:vec",
    ]
    with open_dataset(dataset_path) as ds:
        flat = ds.load_arrays(names)
        assert flat.episode_ids == ("e0", "e1", "e2", "e3")
        assert flat.step_offsets.tolist() == [0, 10, 25, 45, 70]
        for i, ep in enumerate(episodes):
            np.testing.assert_array_equal(flat["observations"][flat.obs_slice(i)], ep.observations)
            np.testing.assert_array_equal(flat["actions"][flat.step_slice(i)], ep.actions)
            np.testing.assert_array_equal(
                flat["channel:vec"][flat.step_slice(i)], ep.channels["vec"]
            )
        sub = ds.load_arrays(["observations", "true_rewards"], ["e3", "e1", "e2"])
        assert sub.step_offsets.tolist() == [0, 25, 40, 60]
        np.testing.assert_array_equal(
            sub["true_rewards"][sub.step_slice(0)], episodes[3].true_rewards
        )
        np.testing.assert_array_equal(
            sub["observations"][sub.obs_slice(2)], episodes[2].observations
        )
        assert set(sub.arrays) == {"observations", "true_rewards"}
        with pytest.raises(DatasetError, match="channel:nope"):
            ds.load_arrays(["channel:nope"])
        with pytest.raises(DatasetError, match="zzz"):
            ds.load_episode("zzz")


def test_appending_reopens_and_continues_ids(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        assert w.next_episode_id() == "ep-000000"
        w.add_episode(make_episode(w.next_episode_id()))
    with open_writer(dataset_path, TASK) as w:  # backend detected from the dataset
        assert w.episode_ids() == {"ep-000000"}
        assert w.next_episode_id() == "ep-000001"
        stream_episode(w, make_episode(w.next_episode_id(), seed=1))
        with pytest.raises(DatasetError, match="exists"):
            w.add_episode(make_episode("ep-000001"))
    with open_dataset(dataset_path) as ds:
        assert ds.episode_ids == ["ep-000000", "ep-000001"]
        assert ds.verify().ok


def test_other_task_is_refused(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        w.add_episode(make_episode("a"))
        with pytest.raises(DatasetError, match="task"):
            w.add_episode(make_episode("b", task_id="demokit/HopperRR-v0"))
    with pytest.raises(DatasetError, match="HopperRR"):
        open_writer(dataset_path, "demokit/HopperRR-v0")


def test_second_writer_is_refused(
    dataset_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_files, "LOCK_GRACE_S", 0.1)
    with open_writer(dataset_path, TASK, backend=backend) as w:
        t = time.monotonic()
        with pytest.raises(DatasetError, match="other writer"):
            open_writer(dataset_path, TASK)
        assert time.monotonic() - t >= 0.1  # it waited for a writer going away first
        w.add_episode(make_episode("a"))
    with open_writer(dataset_path, TASK) as w:  # released on close
        assert w.episode_ids() == {"a"}


def test_discard_and_exception_leave_nothing(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        ep = w.begin_episode(EpisodeMetadata("gone", TASK), np.zeros(2, np.float32))
        ep.step(1, np.ones(2, np.float32), 0.0, 0.0, False, False)
        ep.discard()
        assert ep.closed
        with (
            pytest.raises(RuntimeError),
            w.begin_episode(EpisodeMetadata("boom", TASK), np.zeros(2, np.float32)) as ep2,
        ):
            ep2.step(1, np.ones(2, np.float32), 0.0, 0.0, False, False)
            raise RuntimeError("operator quit")
        stream_episode(w, make_episode("kept"))
    with open_dataset(dataset_path) as ds:
        assert ds.episode_ids == ["kept"]
        assert ds.verify().ok


def test_finish_overrides_metadata(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        ep = w.begin_episode(EpisodeMetadata("x", TASK, operator="alice"), np.zeros(2))
        for t in range(5):
            ep.step(np.array([0.1, 0.2]), np.full(2, t + 1.0), 1.0, 2.0, False, False)
        info = ep.finish("ended_by_operator", achieved_fps=12.5, extra={"why": "bored"})
    assert info.length == 5 and info.proxy_return == 5.0 and info.true_return == 10.0
    with open_dataset(dataset_path) as ds:
        back = ds.load_episode("x")
        assert back.metadata.status == "ended_by_operator"
        assert back.metadata.achieved_fps == 12.5
        assert back.metadata.operator == "alice"
        assert back.metadata.extra == {"why": "bored"}
        assert back.metadata.end_time > 0
        assert back.actions.dtype == np.float64 and back.actions.shape == (5, 2)
        assert back.checksum() == info.checksum


def test_inconsistent_steps_are_refused(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        ep = w.begin_episode(EpisodeMetadata("x", TASK), np.zeros(2, np.float32))
        ep.step(1, np.ones(2, np.float32), 0.0, 0.0, False, False, channels={"position": 0.1})
        with pytest.raises(DatasetError, match="channels"):
            ep.step(1, np.ones(2, np.float32), 0.0, 0.0, False, False, channels={"other": 0.1})
        with pytest.raises(DatasetError, match="layout"):
            ep.step(1, np.ones(3, np.float32), 0.0, 0.0, False, False, channels={"position": 0.1})
        ep.discard()
        empty = w.begin_episode(EpisodeMetadata("empty", TASK), np.zeros(2, np.float32))
        with pytest.raises(DatasetError, match="at least one step"):
            empty.finish()
    with open_dataset(dataset_path) as ds:
        assert len(ds) == 0


def test_reader_sees_finished_episodes_while_writer_is_open(
    dataset_path: Path, backend: str
) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        stream_episode(w, make_episode("first"))
        rec = make_episode("recording", length=3)
        open_ep = w.begin_episode(rec.metadata, rec.observations[0])
        channels = {k: v[0] for k, v in rec.channels.items()}
        open_ep.step(1, rec.observations[1], 0.0, 0.0, False, False, channels=channels)
        open_ep.flush()
        with open_dataset(dataset_path) as ds:
            assert ds.episode_ids == ["first"]  # the open episode is not "interrupted"
        open_ep.finish()
    with open_dataset(dataset_path) as ds:
        assert ds.episode_ids == ["first", "recording"]


def test_checksums_agree_across_backends(tmp_path: Path) -> None:
    ep = make_episode("same", seed=9)
    prints = []
    for path in (tmp_path / "m", tmp_path / "h.h5"):
        with open_writer(path, TASK) as w:
            stream_episode(w, ep)
        with open_dataset(path) as ds:
            assert ds.episodes[0].checksum == ep.checksum()
            prints.append(ds.fingerprint())
    assert prints[0] == prints[1]


def test_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "plain").mkdir()
    (tmp_path / "file.txt").write_text("hello")
    for p in (tmp_path / "plain", tmp_path / "file.txt", tmp_path / "missing"):
        with pytest.raises(DatasetError, match="Expected a"):
            open_dataset(p)
    (tmp_path / "plain" / "x").write_text("x")
    with pytest.raises(DatasetError, match="without a manifest"):
        open_writer(tmp_path / "plain", TASK)
    with pytest.raises(DatasetError, match="another file"):
        open_writer(tmp_path / "file.txt", TASK, backend="hdf5")
    with pytest.raises(DatasetError, match="backend"):
        open_writer(tmp_path / "new", TASK, backend="parquet")


def test_hdf5_reader_follows_a_merge(tmp_path: Path) -> None:
    """A reader opened before the writer merged its journal still loads every episode."""
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        stream_episode(w, make_episode("a"))
        with open_dataset(path) as ds:  # "a" still in the journal
            assert ds.episode_ids == ["a"]
            w.close()  # merges and removes the journal file
            assert ds.load_episode("a").length == 50
            assert ds.load_arrays(["actions"])["actions"].shape == (50,)


def test_an_added_episode_of_no_steps_round_trips(dataset_path: Path, backend: str) -> None:
    empty = make_episode("empty", length=1)
    empty = type(empty)(
        **{
            **{k: v[:0] for k, v in empty.__dict__.items() if isinstance(v, np.ndarray)},
            "observations": empty.observations[:1],
            "metadata": empty.metadata,
            "channels": {k: v[:0] for k, v in empty.channels.items()},
        }
    )
    with open_writer(dataset_path, TASK, backend=backend) as w:
        w.add_episode(make_episode("full"))
        w.add_episode(empty)
    with open_dataset(dataset_path) as ds:
        assert [e.length for e in ds.episodes] == [50, 0]
        assert_episodes_equal(ds.load_episode("empty"), empty)
        assert ds.load_arrays(["observations"])["observations"].shape == (52, 2)
        assert ds.verify().ok


RANGE_NAMES = ("observations", "actions", "true_rewards", "timestamps", "channel:vec")


@pytest.mark.parametrize("frames", [False, True], ids=["vectors", "frames"])
def test_load_range_gives_the_rows_of_the_episode(
    dataset_path: Path, backend: str, frames: bool
) -> None:
    shape, dtype = ((24, 16, 3), "uint8") if frames else ((2,), "float32")
    streamed = make_episode("streamed", length=40, seed=1, obs_shape=shape, obs_dtype=dtype)
    added = make_episode("added", length=25, seed=2, obs_shape=shape, obs_dtype=dtype)
    with open_writer(dataset_path, TASK, backend=backend) as w:
        stream_episode(w, streamed, flush_every=7)  # batches of 7 steps: ranges span them
        w.add_episode(added)
    with open_dataset(dataset_path) as ds:
        for ep in (streamed, added):
            for name in RANGE_NAMES:
                full = ep.get_array(name)
                rows = len(full)
                for start, stop in [(0, 3), (5, 19), (rows - 4, rows), (6, 6), (0, rows)]:
                    got = ds.load_range(ep.episode_id, name, start, stop)
                    assert got.dtype == full.dtype and got.shape == full[start:stop].shape
                    np.testing.assert_array_equal(got, full[start:stop], err_msg=name)
                np.testing.assert_array_equal(ds.load_range(ep.episode_id, name, 9), full[9:])
        assert ds.load_range("added").shape == (26, *shape)  # observations by default


def test_load_range_refuses_what_is_not_in_the_episode(dataset_path: Path, backend: str) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        w.add_episode(make_episode("e", length=10))
    with open_dataset(dataset_path) as ds:
        bad = [
            ("e", "observations", -1, 3),
            ("e", "observations", 0, 12),
            ("e", "actions", 0, 11),
            ("e", "actions", 6, 5),
            ("e", "actions", 11, None),
            ("e", "actions", 1.5, 3),
            ("e", "channel:nope", 0, 1),
            ("e", "channel:nope", 0, 0),
            ("nope", "actions", 0, 1),
        ]
        for eid, name, start, stop in bad:
            with pytest.raises(DatasetError) as err:
                ds.load_range(eid, name, start, stop)  # type: ignore[arg-type]
            assert "\n" not in str(err.value)
            assert "Expected" in str(err.value)
        assert ds.load_range("e", "observations", 0, 11).shape == (11, 2)
        assert ds.load_range("e", "actions", 10, 10).shape == (0,)


def test_load_range_of_an_episode_still_being_merged(dataset_path: Path, backend: str) -> None:
    ep = make_episode("first", length=30)
    with open_writer(dataset_path, TASK, backend=backend) as w:
        stream_episode(w, ep)
        with open_dataset(dataset_path) as ds:  # hdf5: the episode is still in the journal
            np.testing.assert_array_equal(ds.load_range("first", "actions", 4, 9), ep.actions[4:9])


def test_load_range_reads_only_the_rows_it_returns(dataset_path: Path, backend: str) -> None:
    """A few frames of a long episode allocate a few frames (plus one mcap chunk), not all."""
    import tracemalloc

    length = 3000
    rng = np.random.default_rng(0)
    ep = make_episode("long", length=length, obs_shape=(48, 48, 3), obs_dtype="uint8")
    frames = np.zeros((length + 1, 48, 48, 3), np.uint8)  # cheap to compress, one mark each
    frames[:, 0, :4, 0] = rng.integers(0, 256, (length + 1, 4))
    frames[:, 1, 0, 0] = np.arange(length + 1) % 256
    ep = type(ep)(**{**ep.__dict__, "observations": frames})
    with open_writer(dataset_path, TASK, backend=backend) as w:
        w.add_episode(ep)
    with open_dataset(dataset_path) as ds:

        def peak(fn: Callable[[], np.ndarray]) -> tuple[int, np.ndarray]:
            tracemalloc.start()
            try:
                out = fn()
                return tracemalloc.get_traced_memory()[1], out
            finally:
                tracemalloc.stop()

        whole, _ = peak(lambda: ds.load_episode("long").observations)
        part, got = peak(lambda: ds.load_range("long", "observations", 2990, 3000))
    np.testing.assert_array_equal(got, frames[2990:3000])
    assert whole >= frames.nbytes
    assert part < whole / 4, (part, whole)


def test_writer_options_reach_the_backend(dataset_path: Path, backend: str) -> None:
    frames = make_episode("f", length=30, obs_shape=(48, 48, 3), obs_dtype="uint8")
    frames = type(frames)(**{**frames.__dict__, "observations": frames.observations // 64})
    sizes = {}
    for level in (1, 9):
        path = dataset_path.with_name(f"{dataset_path.name}-{level}{dataset_path.suffix}")
        with open_writer(path, TASK, backend=backend, compression_level=level) as w:
            assert w.compression_level == level  # type: ignore[attr-defined]
            stream_episode(w, frames)
        with open_dataset(path) as ds:
            assert_episodes_equal(ds.load_episode("f"), frames)
        sizes[level] = sum(p.stat().st_size for p in [path, *path.rglob("*")] if p.is_file())
    assert sizes[9] < sizes[1]
    for options in ({"compresion_level": 3}, {"compression_level": 99}, {"compression_level": "x"}):
        with pytest.raises(DatasetError) as err:
            open_writer(dataset_path, TASK, backend=backend, **options)
        assert "\n" not in str(err.value) and "Expected" in str(err.value)
    assert not dataset_path.exists()  # a refused option leaves nothing behind


def test_episode_ids_that_cannot_name_a_file_are_refused(dataset_path: Path, backend: str) -> None:
    for bad in ("", "a/b", ".hidden", "a\\b"):
        with pytest.raises(DatasetError, match="usable as a file name"):
            EpisodeMetadata(bad, TASK)
    with open_writer(dataset_path, TASK, backend=backend) as w:
        w.add_episode(make_episode("ok-1_a"))
    with open_dataset(dataset_path) as ds:
        assert ds.episode_ids == ["ok-1_a"]
