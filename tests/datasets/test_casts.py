"""The streaming writer stores values under numpy's "safe" rule, as add_episode does."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets import EpisodeMetadata, open_dataset, open_writer
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, make_episode

OBS = np.zeros(2, np.float32)


def _step(ep: Any, action: Any = 1, obs: Any = OBS, chan: Any = 0.5, last: bool = False) -> None:
    ep.step(action, obs, -1.0, 0.0, False, last, {"c": chan})


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [("obs", np.full(2, 3.3e39), "float64 does not cast safely to float32"),
     ("obs", np.ones(2), "float64 does not cast safely to float32"),
     ("obs", [1.0, 2.0], "float64 does not cast safely"),
     ("action", 300, "300 out of bounds for int8"),
     ("action", -129, "out of bounds for int8"),
     ("action", np.int64(3), "int64 does not cast safely to int8"),
     ("action", 2.0, "does not fit the integer dtype int8"),
     ("chan", 3.3e39, "overflows float32"),
     ("chan", np.float64(0.5), "float64 does not cast safely to float32")],
)  # fmt: skip
def test_lossy_values_are_one_line_errors(
    dataset_path: Path, field: str, value: Any, match: str
) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning either
        with open_writer(dataset_path, TASK) as w:
            meta = EpisodeMetadata("a", TASK)
            with w.begin_episode(meta, OBS) as ep:
                _step(ep, np.int8(1), chan=np.float32(0.5))
                kwargs = {field: value}
                with pytest.raises(DatasetError, match=match) as exc:
                    _step(ep, **kwargs)
                assert "\n" not in str(exc.value) and "step 2 of episode a" in str(exc.value)
                _step(ep, 100, chan=1.5, last=True)  # Python numbers that fit are taken
    with open_dataset(dataset_path) as ds:
        episode = ds.load_episode("a")
    assert episode.actions.tolist() == [1, 100] and episode.actions.dtype == np.int8
    assert episode.channels["c"].dtype == np.float32 and episode.length == 2


def test_values_that_fit_keep_the_episode_layout(dataset_path: Path) -> None:
    with (
        open_writer(dataset_path, TASK) as w,
        w.begin_episode(EpisodeMetadata("a", TASK), OBS) as ep,
    ):
        _step(ep, np.int8(1), chan=np.float32(0.5))
        _step(ep, True, np.zeros(2, np.float16), chan=1)  # bool, float16 and int widen
        _step(ep, np.int8(-3), chan=float("inf"), last=True)  # infinity stays infinite
    with open_dataset(dataset_path) as ds:
        episode = ds.load_episode("a")
    assert episode.actions.tolist() == [1, 1, -3]
    assert episode.channels["c"].tolist() == [0.5, 1.0, float("inf")]


def test_a_lossy_reset_observation_leaves_no_episode(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        w.add_episode(make_episode("a"))  # float32 observations
        for obs in (np.full(2, 3.3e39), np.ones(2), [1e39, 0.0]):
            with pytest.raises(DatasetError, match="float32"):
                w.begin_episode(EpisodeMetadata("b", TASK), obs)
        with pytest.raises(DatasetError, match="the reset observation of episode b"):
            w.begin_episode(EpisodeMetadata("b", TASK), [0.5, 0.25])  # lists are float64
        w.begin_episode(EpisodeMetadata("b", TASK), np.ones(2, np.float16)).discard()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a"]


def test_an_hdf5_dataset_takes_python_numbers_of_its_dtypes(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        with w.begin_episode(EpisodeMetadata("a", TASK), OBS) as ep:
            _step(ep, np.int8(1), chan=np.float32(0.5), last=True)
        with w.begin_episode(EpisodeMetadata("b", TASK), OBS) as ep:
            _step(ep, 7, chan=0.25)  # weak Python numbers take the dataset's int8 / float32
            with pytest.raises(DatasetError, match="out of bounds for int8"):
                _step(ep, 300)
            _step(ep, 8, chan=0.75, last=True)
        with (
            pytest.raises(DatasetError, match=r"int8.*as in the rest of the dataset"),
            w.begin_episode(EpisodeMetadata("c", TASK), OBS) as ep,
        ):
            _step(ep, np.int64(1))  # a numpy dtype must cast safely
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["a", "b"]
        assert ds.load_episode("b").actions.tolist() == [7, 8]
