"""The on-disk cache of Pinball decision frames: built once, reused, never half written."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.training import frame_cache
from demokit.training.data import concat_examples, pinball_cached_examples, pinball_examples
from demokit.training.frame_cache import CachedFrames, FrameCache, default_cache_dir
from demokit.training.preprocess import preprocess_episode
from tests.training.synthetic_data import pinball_episode

TASK = "demokit/VideoPinballRR-v0"


def _screens(n: int, seed: int) -> np.ndarray:
    """Blocky screens that compress a little, as emulator screens do."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (n, 21, 16, 3), dtype=np.uint8)
    return np.repeat(np.repeat(small, 10, axis=1), 10, axis=2)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four short Pinball episodes: frameskip 1 (three) and frameskip 4 (one)."""
    path = tmp_path_factory.mktemp("ds") / "pinball.h5"
    with open_writer(path, TASK, backend="hdf5") as w:
        for i, (steps, fps) in enumerate([(37, 1), (9, 1), (64, 1), (13, 4)]):
            acts = np.random.default_rng(i).integers(0, 9, steps)
            kwargs = {"frameskip": fps, "repeat_action_probability": 0.0}
            w.add_episode(pinball_episode(i, _screens(steps + 1, seed=i), acts, task_kwargs=kwargs))
    return path


class RangeOnly:
    """A reader that refuses to load an episode's screens whole, and records the ranges."""

    def __init__(self, reader: Any) -> None:
        self.reader = reader
        self.ranges: list[tuple[str, str, int, int]] = []
        self.fail_after: int | None = None

    def __getattr__(self, name: str) -> Any:
        if name in ("load_episode", "load_arrays"):
            raise AssertionError(f"{name} loads whole episodes")
        return getattr(self.reader, name)

    def load_range(self, eid: str, name: str, start: int = 0, stop: int | None = None) -> Any:
        if self.fail_after is not None and len(self.ranges) >= self.fail_after:
            raise KeyboardInterrupt  # as a Ctrl-C in the middle of an episode
        out = self.reader.load_range(eid, name, start, stop)
        self.ranges.append((eid, name, start, start + len(out)))
        return out


def test_cached_frames_equal_the_preprocessing_and_are_reused(
    dataset: Path, tmp_path: Path
) -> None:
    cache = FrameCache(tmp_path / "frames", block=4)
    with open_dataset(dataset) as ds:
        reader = RangeOnly(ds)
        for info in ds.episodes:
            fps = int(info.metadata.task_kwargs["frameskip"])
            got = cache.frames(reader, info.episode_id, fps)
            want = preprocess_episode(ds.load_episode(info.episode_id).observations, fps)
            assert isinstance(got, np.memmap) and not got.flags.writeable
            np.testing.assert_array_equal(got, want.frames)
        assert cache.built == 4
        # Screens were read a block at a time, never a whole long episode.
        screens = [r for r in reader.ranges if r[1] == "observations"]
        assert max(stop - start for _, _, start, stop in screens) <= 4 * 4
        assert len([r for r in screens if r[0] == "ep-000002"]) == 4  # 16 decisions
        reader.ranges.clear()
        again = FrameCache(tmp_path / "frames")
        for info in ds.episodes:
            again.frames(reader, info.episode_id, int(info.metadata.task_kwargs["frameskip"]))
        assert again.built == 0 and reader.ranges == []
    usage = cache.usage()
    assert usage.entries == 4 and usage.stray_files == 0 and usage.size_bytes > 4 * 84 * 84


def _entry(cache: FrameCache, ds: Any, eid: str) -> tuple[Path, Path]:
    info = next(e for e in ds.episodes if e.episode_id == eid)
    key = cache.key(eid, str(info.checksum), info.length, 1)
    return cache.root / key[:2] / f"{key}.npy", cache.root / key[:2] / f"{key}.json"


@pytest.mark.parametrize("damage", ["truncate", "flip", "manifest", "no-manifest", "shape"])
def test_a_damaged_entry_is_detected_and_rebuilt(
    dataset: Path, tmp_path: Path, damage: str
) -> None:
    cache = FrameCache(tmp_path / "frames")
    with open_dataset(dataset) as ds:
        first = np.array(cache.frames(ds, "ep-000000", 1))
        npy, manifest = _entry(cache, ds, "ep-000000")
        data = bytearray(npy.read_bytes())
        if damage == "truncate":
            npy.write_bytes(data[: len(data) // 2])
        elif damage == "flip":
            data[-100] ^= 0x10
            npy.write_bytes(bytes(data))
        elif damage == "manifest":
            manifest.write_text("{not json")
        elif damage == "no-manifest":
            manifest.unlink()
        else:
            meta = json.loads(manifest.read_text())
            meta["shape"][0] += 1
            manifest.write_text(json.dumps(meta))
        fresh = FrameCache(tmp_path / "frames")
        np.testing.assert_array_equal(fresh.frames(ds, "ep-000000", 1), first)
        assert fresh.built == 1 and fresh.rebuilt == 1
        assert FrameCache(tmp_path / "frames").usage().stray_files == 0


def test_an_interrupted_build_leaves_nothing(dataset: Path, tmp_path: Path) -> None:
    cache = FrameCache(tmp_path / "frames", block=4)
    with open_dataset(dataset) as ds:
        reader = RangeOnly(ds)
        reader.fail_after = 1  # the second block of screens never comes
        with pytest.raises(KeyboardInterrupt):
            cache.frames(reader, "ep-000002", 1)
        files = [p for p in (tmp_path / "frames").rglob("*") if p.is_file()]
        assert files == []
        reader.fail_after = None
        np.testing.assert_array_equal(
            cache.frames(reader, "ep-000002", 1),
            preprocess_episode(ds.load_episode("ep-000002").observations, 1).frames,
        )


def test_keys_follow_the_episode_and_the_preprocessing(monkeypatch: pytest.MonkeyPatch) -> None:
    k = FrameCache.key("ep-1", "abc", 10, 1)
    assert k != FrameCache.key("ep-1", "abd", 10, 1)
    assert k != FrameCache.key("ep-2", "abc", 10, 1)
    assert k != FrameCache.key("ep-1", "abc", 10, 4)
    monkeypatch.setattr(frame_cache, "PREPROCESS_VERSION", "changed/2")
    assert k != FrameCache.key("ep-1", "abc", 10, 1)


def test_examples_through_the_cache_equal_the_in_memory_ones(dataset: Path, tmp_path: Path) -> None:
    with open_dataset(dataset) as ds:
        ids = ["ep-000002", "ep-000000", "ep-000003"]
        want = concat_examples(
            [
                pinball_examples(
                    ds.load_episode(e).observations,
                    ds.load_episode(e).actions,
                    e,
                    int(ds.load_episode(e).metadata.task_kwargs["frameskip"]),
                    9,
                )
                for e in ids
            ]
        )
        for cache in (FrameCache(tmp_path / "frames"), None, FrameCache(tmp_path / "frames")):
            got = pinball_cached_examples(RangeOnly(ds), ids, cache=cache, workers=1)
            assert got.episode_ids == want.episode_ids
            everything = np.arange(len(want.inputs))
            np.testing.assert_array_equal(got.inputs[everything], want.inputs)
            np.testing.assert_array_equal(got.targets, want.targets)
            np.testing.assert_array_equal(got.episode, want.episode)
            assert got.stack_index is not None and want.stack_index is not None
            np.testing.assert_array_equal(got.stack_index, want.stack_index)
            # Batches gather the same stacks, read from the cache or held in memory.
            idx = np.array([0, 5, 3, len(want) - 1, 5])
            np.testing.assert_array_equal(got.batch(idx)[0].numpy(), want.batch(idx)[0].numpy())
            if cache is None:
                assert isinstance(got.inputs, np.ndarray)
            else:  # read from the entries on demand: nothing of the frames held
                assert isinstance(got.inputs, CachedFrames) and got.nbytes < len(want) * 100


def test_an_unwritable_cache_falls_back_to_memory(dataset: Path, tmp_path: Path) -> None:
    blocked = tmp_path / "file"
    blocked.write_text("a file where the cache folder would be")
    cache = FrameCache(blocked / "frames")
    with open_dataset(dataset) as ds, pytest.warns(RuntimeWarning, match="cannot be written"):
        got = cache.frames(ds, "ep-000001", 1)
        want = preprocess_episode(ds.load_episode("ep-000001").observations, 1).frames
    np.testing.assert_array_equal(got, want)


def test_clear_removes_only_the_caches_files(dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "frames"
    cache = FrameCache(root)
    with open_dataset(dataset) as ds:
        cache.frames(ds, "ep-000001", 1)
    npy, _ = _entry(cache, ds, "ep-000001")
    (npy.parent / f".{npy.stem}.abc.tmp").write_bytes(b"left by a crash")
    (root / "notes.txt").write_text("mine")
    (npy.parent / "other.npy").write_bytes(b"not ours")
    (npy.parent / f"{npy.stem}.txt").write_bytes(b"not ours either")
    usage = cache.usage()
    assert usage.entries == 1 and usage.stray_files == 1
    removed = cache.clear()
    assert removed.entries == 1
    left = sorted(p.name for p in root.rglob("*") if p.is_file())
    assert left == sorted(["notes.txt", "other.npy", f"{npy.stem}.txt"])


def test_cache_folder_from_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("DEMOKIT_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c" / "frames"
    monkeypatch.setenv("DEMOKIT_CACHE_DIR", "off")
    assert default_cache_dir() is None and frame_cache.default_cache() is None
    monkeypatch.delenv("DEMOKIT_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "demokit" / "frames"


def test_cache_command_shows_and_clears(
    dataset: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from demokit.cli import main

    monkeypatch.setenv("DEMOKIT_CACHE_DIR", str(tmp_path / "c"))
    with open_dataset(dataset) as ds:
        pinball_cached_examples(ds, ["ep-000000", "ep-000001"])
    assert main(["cache"]) == 0
    assert "holds 2 episodes" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert "removed 2 episodes" in capsys.readouterr().out
    assert main(["cache"]) == 0
    assert "holds 0 episodes" in capsys.readouterr().out
    monkeypatch.setenv("DEMOKIT_CACHE_DIR", "off")
    assert main(["cache", "--clear"]) == 0
    assert "off" in capsys.readouterr().out


def _entry_bytes(root: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(root.rglob("*.npy"))}


def test_workers_build_the_same_entries_as_one_process(dataset: Path, tmp_path: Path) -> None:
    with open_dataset(dataset) as ds:
        wanted = [(e.episode_id, int(e.metadata.task_kwargs["frameskip"])) for e in ds.episodes]
        serial = FrameCache(tmp_path / "one")
        one = serial.build(ds, wanted, workers=1)
        parallel = FrameCache(tmp_path / "two")
        seen: list[str] = []
        two = parallel.build(ds, wanted, workers=2, on_episode=seen.append)
        assert (one.built, one.workers, two.built, two.workers) == (4, 1, 4, 2)
        assert sorted(seen) == sorted(e for e, _ in wanted)
        assert one.screens == two.screens == sum(e.length + 1 for e in ds.episodes)
        assert parallel.built == 4 and two.cpu_seconds > 0
        assert _entry_bytes(tmp_path / "one") == _entry_bytes(tmp_path / "two")
        for p in ("one", "two"):  # manifests too, CRCs and digests included
            texts = sorted(q.read_text() for q in (tmp_path / p).rglob("*.json"))
            assert texts == sorted(q.read_text() for q in (tmp_path / "one").rglob("*.json"))
        again = FrameCache(tmp_path / "two").build(ds, wanted, workers=2)
        assert (again.built, again.screens) == (0, 0)


def test_cached_frames_read_any_indices(dataset: Path, tmp_path: Path) -> None:
    cache = FrameCache(tmp_path / "frames")
    with open_dataset(dataset) as ds:
        ids = ["ep-000002", "ep-000001", "ep-000000"]
        entries = [cache.entry(ds, e, 1) for e in ids]
        whole = np.concatenate([cache.frames(ds, e, 1) for e in ids])
    frames = CachedFrames([e for e in entries if e is not None], max_open=1)
    assert len(frames) == len(whole) and frames.shape == whole.shape
    rng = np.random.default_rng(0)
    for idx in (rng.integers(0, len(whole), (7, 4)), np.arange(len(whole)), np.array([3])):
        np.testing.assert_array_equal(frames[idx], whole[idx])
    both = CachedFrames.concat([frames, frames])
    np.testing.assert_array_equal(both[np.array([0, len(whole)])], whole[[0, 0]])
    with pytest.raises(IndexError, match="Expected frame indices"):
        frames[np.array([len(whole)])]
    frames.close()


def _damage_screen(path: Path, row: int, tmp_path: Path) -> Path:
    """A copy of the dataset with screen ``row`` of its first episode changed, index kept."""
    import shutil

    import h5py

    out = tmp_path / "damaged.h5"
    shutil.copy(path, out)
    with h5py.File(out, "r+") as f:
        data = f["data/observations"]
        data[row] = 255 - np.asarray(data[row])
    return out


def test_verify_checks_the_screens_an_entry_is_built_from(dataset: Path, tmp_path: Path) -> None:
    from demokit.errors import IntegrityError

    with open_dataset(dataset) as ds:
        cache = FrameCache(tmp_path / "frames")
        for e in ds.episodes:  # an intact episode passes, with the cache or without
            fps = int(e.metadata.task_kwargs["frameskip"])
            np.testing.assert_array_equal(
                cache.frames(ds, e.episode_id, fps, verify=True),
                frame_cache.episode_frames(ds, e.episode_id, fps, None, verify=True),
            )
    # Screen 5 is none of the frames a decision uses (4 and 3, 8 and 7): only the
    # episode's checksum sees it.
    damaged = _damage_screen(dataset, 5, tmp_path)
    with open_dataset(damaged) as ds:
        bad = next(e for e in ds.episodes if e.episode_id == "ep-000000")
        for cache in (FrameCache(tmp_path / "fresh"), None):
            with pytest.raises(IntegrityError, match="stored checksum"):
                frame_cache.episode_frames(ds, bad.episode_id, 1, cache, verify=True)
        fresh = FrameCache(tmp_path / "fresh")
        assert fresh.usage().entries == 0  # nothing kept of the damaged episode
        frame_cache.episode_frames(ds, bad.episode_id, 1, fresh)  # unchecked: built
        with pytest.raises(IntegrityError, match="stored checksum"):  # raised in a worker
            pinball_cached_examples(
                ds, [bad.episode_id, "ep-000002"], cache=fresh, verify=True, workers=2
            )


def test_verify_reads_every_array_of_an_mcap_episode(dataset: Path, tmp_path: Path) -> None:
    with open_dataset(dataset) as ds:
        episodes = [ds.load_episode(e) for e in ds.episode_ids[:2]]
        names = ds.array_names(episodes[0].episode_id)
    path = tmp_path / "pinball-mcap"
    with open_writer(path, TASK, backend="mcap") as w:
        for ep in episodes:
            w.add_episode(ep)
    with open_dataset(path) as ds:
        assert ds.array_names(episodes[0].episode_id) == names
        assert names[0] == "observations" and "actions" in names
        cache = FrameCache(tmp_path / "frames")
        built = cache.build(ds, [(e.episode_id, 1) for e in episodes], workers=1, verify=True)
        assert built.built == 2
        for ep in episodes:
            np.testing.assert_array_equal(
                cache.frames(ds, ep.episode_id, 1, verify=True),
                preprocess_episode(ep.observations, 1).frames,
            )
