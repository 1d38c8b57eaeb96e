"""What a writer's episodes reuse from the one before: the step plan (layout, casts) and buffers.

An episode whose first step has the arrays, dtypes and shapes of the writer's
previous episode takes that episode's layout object and casts; any other
episode derives its own and is checked against the dataset exactly as before.
Reused buffers never carry values of an earlier episode into a later one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets import EpisodeMetadata, open_dataset, open_writer
from demokit.datasets.core._checksum import ChecksumAccumulator
from demokit.datasets.core._specs import ArraySpec, Layout
from demokit.datasets.core.schema import array_entry, array_entry_parts, episode_checksum
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode

OBS = np.zeros(2, np.float32)


def _one_step(writer: Any, episode_id: str, action: Any, channels: dict[str, Any]) -> Any:
    """Begin an episode and write one last step of it; returns the episode writer."""
    ep = writer.begin_episode(EpisodeMetadata(episode_id, TASK), OBS)
    ep.step(action, OBS, 1.0, 0.5, False, True, channels=channels)
    return ep


def _refused(
    writer: Any, episode_id: str, action: Any, channels: dict[str, Any], match: str
) -> None:
    """Begin an episode whose first step is refused (``match``), then discard it."""
    ep = writer.begin_episode(EpisodeMetadata(episode_id, TASK), OBS)
    with pytest.raises(DatasetError, match=match):
        ep.step(action, OBS, 1.0, 0.5, False, True, channels=channels)
    ep.discard()


def test_a_longer_episode_then_a_shorter_one_store_only_their_own_steps(
    dataset_path: Path, backend: str
) -> None:
    long = make_episode("long", length=30, seed=1)
    short = make_episode("short", length=4, seed=2)
    with open_writer(dataset_path, TASK, backend=backend) as w:
        infos = [
            stream_episode(w, ep) for ep in (long, short, long.with_metadata(episode_id="again"))
        ]
    assert [i.checksum for i in infos[:2]] == [long.checksum(), short.checksum()]
    assert infos[2].checksum == long.with_metadata(episode_id="again").checksum()
    assert infos[1].proxy_return == short.proxy_return
    with open_dataset(dataset_path) as ds:
        assert ds.verify().ok
        assert_episodes_equal(ds.load_episode("short"), short)
        assert_episodes_equal(ds.load_episode("long"), long)


def test_an_episode_like_the_one_before_takes_its_layout_object(
    dataset_path: Path, backend: str
) -> None:
    with open_writer(dataset_path, TASK, backend=backend) as w:
        layouts = []
        for i in range(3):
            ep = _one_step(w, f"e{i}", np.ones(3, np.float32), {"c": 0.5})
            layouts.append(ep.layout)
            ep.finish()
    assert layouts[1] is layouts[2]
    assert layouts[0] == layouts[1]


def test_another_action_dtype_or_shape_gets_its_own_layout(tmp_path: Path) -> None:
    path = tmp_path / "data"
    actions = [np.ones(3, np.float32), np.ones(3, np.float64), np.ones(2, np.float64), 1.5]
    with open_writer(path, TASK, backend="mcap") as w:
        for i, action in enumerate(actions):
            _one_step(w, f"e{i}", action, {"c": 0.5}).finish()
    with open_dataset(path) as ds:
        got = [ds.load_episode(f"e{i}").actions for i in range(4)]
    assert [(a.dtype.str, a.shape) for a in got] == [
        ("<f4", (1, 3)), ("<f8", (1, 3)), ("<f8", (1, 2)), ("<f8", (1,))
    ]  # fmt: skip


def test_other_channels_get_their_own_layout(tmp_path: Path) -> None:
    path = tmp_path / "data"
    with open_writer(path, TASK, backend="mcap") as w:
        _one_step(w, "a", 1, {"c": 0.5}).finish()
        b = _one_step(w, "b", 1, {"d": np.float32(0.5), "c": 0.5})
        assert b.layout.channel_names == ["c", "d"]
        b.finish()
        _one_step(w, "c", 1, {}).finish()
    with open_dataset(path) as ds:
        assert sorted(ds.load_episode("b").channels) == ["c", "d"]
        assert ds.load_episode("b").channels["d"].dtype == np.float32
        assert ds.load_episode("c").channels == {}
        assert ds.verify().ok


def test_hdf5_checks_each_new_layout_against_the_dataset(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        for eid in ("a", "b", "c"):  # the last two take the first one's plan
            _one_step(w, eid, np.int8(1), {"c": np.float32(0.5)}).finish()
        channels = r"arrays of the dataset.*same channels"
        _refused(w, "d", np.int8(1), {"c": np.float32(0.5), "x": 1.0}, channels)
        _refused(w, "e", np.int8(1), {}, channels)
        _one_step(w, "f", 7, {"c": 0.25}).finish()  # Python numbers take int8 / float32
        dtype = r"int8.*as in the rest of the dataset"
        _refused(w, "g", np.int64(7), {"c": 0.25}, dtype)  # f's specs, but of numpy values
        _refused(w, "h", 300, {"c": 0.25}, "out of bounds for int8")  # f's plan and casts
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a", "b", "c", "f"]
        assert ds.load_episode("f").actions.dtype == np.int8


def test_a_refused_first_step_is_not_kept_for_the_next_episode(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        _one_step(w, "a", np.int8(1), {}).finish()
        for eid in ("b", "c"):  # the same refused step twice: refused twice
            _refused(w, eid, np.int64(1), {}, r"int8.*as in the rest of the dataset")
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a"]


@pytest.mark.parametrize("row_shape", [(), (3,), (2, 3, 4), (1,)])
@pytest.mark.parametrize("dtype", ["<f8", "|u1", "|b1", "<i4"])
def test_entry_parts_format_the_entry_of_array_entry(
    row_shape: tuple[int, ...], dtype: str
) -> None:
    head, tail = array_entry_parts("channel:x", np.dtype(dtype), row_shape)
    for rows in (0, 1, 20, 12345):
        want = array_entry("channel:x", np.dtype(dtype), (rows, *row_shape), "ab12")
        assert f"{head}{rows}{tail}ab12;" == want


def test_the_accumulated_checksum_is_the_episode_checksum() -> None:
    ep = make_episode("a", length=7, obs_shape=(2, 3), obs_dtype="uint8")
    layout = Layout.of_episode(ep)
    acc = ChecksumAccumulator(layout)
    for name in layout.specs:
        arr = ep.get_array(name)
        acc.add(name, arr[:3])
        acc.add(name, arr[3:])
    assert acc.result(ep.metadata) == episode_checksum(ep)
    assert layout.specs["observations"] == ArraySpec(np.dtype(np.uint8), (2, 3))


def test_updated_metadata_is_from_dict_of_the_changed_dict() -> None:
    meta = EpisodeMetadata(
        "a", TASK, task_kwargs={"k": (1, np.float32(0.5))}, seed=3, extra={"n": np.int64(2)}
    )
    changes = {"status": "salvaged", "end_time": 12.5, "achieved_fps": np.float64(29.5)}
    got = meta.updated({**changes, "unknown": 1})
    want = EpisodeMetadata.from_dict({**meta.to_dict(), **changes})
    assert got == want
    assert got.to_json() == want.to_json()
    assert got.to_dict() == want.to_dict()
