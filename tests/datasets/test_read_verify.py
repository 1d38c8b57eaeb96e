"""Read-side integrity: verify=True on loads, hdf5 episode views and attributes."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from demokit.datasets import Episode, open_dataset, open_writer
from demokit.datasets.hdf5._file import create_empty
from demokit.datasets.tools.verify import verify_dataset
from demokit.errors import IntegrityError
from tests.datasets.rollouts import rollout

MC = "demokit/MountainCarRR-v0"


def _write(path: Path, task: str, episodes: list[Episode]) -> Path:
    with open_writer(path, task) as w:
        for ep in episodes:
            w.add_episode(ep)
    return path


@pytest.fixture
def mc_h5(tmp_path: Path) -> Path:
    return _write(tmp_path / "mc.h5", MC, [rollout(MC, 40, seed=s) for s in range(3)])


@pytest.fixture
def mc_h5_groups(tmp_path: Path) -> Path:
    """A schema-1 file: a group of views per episode, which verify checks."""
    path = tmp_path / "mc1.h5"
    create_empty(path, MC, version="1")
    return _write(path, MC, [rollout(MC, 40, seed=s) for s in range(3)])


def test_sound_data_reads_the_same_verified(dataset_path: Path) -> None:
    _write(dataset_path, MC, [rollout(MC, 40, seed=s) for s in range(3)])
    with open_dataset(dataset_path) as ds:
        plain = ds.load_arrays(["actions", "channel:position"])
        checked = ds.load_arrays(["actions", "channel:position"], verify=True)
        assert sorted(checked.arrays) == ["actions", "channel:position"]
        for name in plain.arrays:
            assert np.array_equal(plain[name], checked[name])
        assert np.array_equal(ds.load_episode("ep-000001", verify=True).observations,
                              ds.load_episode("ep-000001").observations)  # fmt: skip


def test_a_flipped_observation_is_refused(mc_h5: Path) -> None:
    with h5py.File(mc_h5, "r+") as f:
        f["data/observations"][45, 1] = -f["data/observations"][45, 1] + 0.5
    with open_dataset(mc_h5) as ds:
        ds.load_episode("ep-000001")  # unchecked: the damaged value comes back
        with pytest.raises(IntegrityError, match=r"episode ep-000001 .* stored checksum"):
            ds.load_episode("ep-000001", verify=True)
        with pytest.raises(IntegrityError, match="ep-000001"):
            ds.load_arrays(["actions"], verify=True)
        ds.load_arrays(["actions"], ["ep-000000", "ep-000002"], verify=True)
    with open_dataset(mc_h5, verify=True) as ds, pytest.raises(IntegrityError):
        ds.load_arrays(["observations"])


def test_verify_reports_a_view_on_another_episode(mc_h5_groups: Path) -> None:
    mc_h5 = mc_h5_groups
    assert verify_dataset(mc_h5).ok
    with h5py.File(mc_h5, "r+") as f:
        g = f["episodes/ep-000002"]
        src = f["data/actions"]
        del g["actions"]
        view = h5py.VirtualLayout(shape=(40,), dtype=src.dtype)
        view[:] = h5py.VirtualSource(".", src.name, shape=src.shape)[0:40]
        g.create_virtual_dataset("actions", view)
    report = verify_dataset(mc_h5)
    [problem] = report.problems
    assert problem.kind == "view" and problem.episode_id == "ep-000002"
    assert "view actions shows /data/actions[0:40], the index gives /data/actions[80:120]" in (
        problem.message
    )


def test_verify_reports_group_attributes(mc_h5_groups: Path) -> None:
    mc_h5 = mc_h5_groups
    with h5py.File(mc_h5, "r+") as f:
        f["episodes/ep-000001"].attrs["step_start"] = 0
        info = json.loads(f["episodes/ep-000000"].attrs["info"])
        info["proxy_return"] = 1e6
        f["episodes/ep-000000"].attrs["info"] = json.dumps(info)
    problems = verify_dataset(mc_h5).problems
    messages = sorted((p.episode_id, p.message.split(": ", 1)[1]) for p in problems)
    assert messages == [
        ("ep-000000", "attribute info differs from the index row"),
        ("ep-000001", "attribute step_start is 0, the index gives 40"),
    ]


def test_verify_reports_a_missing_group(mc_h5_groups: Path) -> None:
    mc_h5 = mc_h5_groups
    with h5py.File(mc_h5, "r+") as f:
        del f["episodes/ep-000001"]
    [problem] = verify_dataset(mc_h5).problems
    assert problem.kind == "view" and "group is gone" in problem.message


def test_arrays_describe_themselves(mc_h5: Path) -> None:
    with h5py.File(mc_h5, "r") as f:
        obs = f["data/observations"].attrs
        assert list(obs["component_names"]) == ["position", "velocity"]
        assert len(obs["units"]) == 2 and obs["rows_per_episode"] == "T + 1"
        assert list(f["data/actions"].attrs["action_meanings"]) == [
            "push left", "no push", "push right"
        ]  # fmt: skip
        assert f["data/timestamps"].attrs["units"] == "s since 1970 (UTC)"
        assert "proxy" in f["data/proxy_rewards"].attrs["description"]
        assert f["data/channels/position"].attrs["units"].startswith("track units")


def test_pinball_and_hopper_attributes(tmp_path: Path) -> None:
    ep = rollout("pinball-rr", 5, seed=0)
    path = _write(tmp_path / "p.h5", "demokit/VideoPinballRR-v0", [ep])
    with h5py.File(path, "r") as f:
        meanings = list(f["data/actions"].attrs["action_meanings"])
        assert meanings[:2] == ["NOOP", "FIRE"] and len(meanings) == 9
    ep = rollout("hopper-rr", 5, seed=0)
    path = _write(tmp_path / "h.h5", "demokit/HopperRR-v0", [ep])
    with h5py.File(path, "r") as f:
        assert len(f["data/observations"].attrs["component_names"]) == 11
        assert f["data/channels/ankle_angle"].attrs["units"] == "rad"
