"""Removing finished episodes (an importer replacing its own) in both backends."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.verify import verify_dataset
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode


@pytest.mark.parametrize("images", [False, True])
def test_removed_episodes_are_gone_and_the_rest_unchanged(dataset_path: Path, images: bool) -> None:
    shape, dtype = ((24, 16, 3), "uint8") if images else ((2,), "float32")
    episodes = [
        make_episode(f"e{i}", length=10 + i, seed=i, obs_shape=shape, obs_dtype=dtype)
        for i in range(4)
    ]
    with open_writer(dataset_path, TASK) as w:
        for ep in episodes[:3]:
            w.add_episode(ep)
    with open_writer(dataset_path, TASK) as w:
        stream_episode(w, episodes[3])  # hdf5: still in the journal
        assert w.remove_episodes(["e1", "e3", "nope", "e1"]) == ["e1", "e3"]
        assert w.episode_ids() == {"e0", "e2"}
        w.add_episode(episodes[1])  # the id is free again
    with open_dataset(dataset_path) as ds:
        assert sorted(ds.episode_ids) == ["e0", "e1", "e2"]
        for ep in episodes[:3]:
            assert_episodes_equal(ds.load_episode(ep.episode_id), ep)
    assert verify_dataset(dataset_path).ok


def test_an_open_episode_cannot_be_removed(dataset_path: Path) -> None:
    ep = make_episode("a")
    with open_writer(dataset_path, TASK) as w:
        open_ep = w.begin_episode(ep.metadata, ep.observations[0])
        with pytest.raises(DatasetError, match="being written"):
            w.remove_episodes(["a"])
        open_ep.discard()
        assert w.remove_episodes(["a"]) == []
