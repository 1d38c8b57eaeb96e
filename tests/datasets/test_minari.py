"""Export to and import from Minari: round trips, minari.load_dataset, and no pickles."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import Episode, open_dataset, open_writer
from demokit.datasets.minari.format import (
    MinariExportConfig,
    MinariImportConfig,
    export_minari,
    import_minari,
)
from demokit.errors import ConfigError, DatasetError
from tests.datasets.rollouts import rollout

minari = pytest.importorskip("minari")
h5py = pytest.importorskip("h5py")

MC = "demokit/MountainCarRR-v0"


@pytest.fixture
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def _write(path: Path, task: str, episodes: list[Episode]) -> Path:
    with open_writer(path, task) as w:
        for ep in episodes:
            w.add_episode(ep)
    return path


@pytest.fixture
def mc(dataset_path: Path) -> Path:
    eps = [rollout(MC, 30 + 10 * s, seed=s) for s in range(3)]
    eps[2] = eps[2].with_metadata(status="ended_by_operator", operator="alice", seed=None)
    return _write(dataset_path, MC, eps)


def test_round_trip_is_exact(mc: Path, root: Path, tmp_path: Path) -> None:
    res = export_minari(MinariExportConfig(mc, "demokit/mc-v0"))
    assert res.path == root / "demokit" / "mc-v0" and res.episodes == 3
    back = import_minari(MinariImportConfig("demokit/mc-v0", tmp_path / "back.h5"))
    with open_dataset(mc) as a, open_dataset(back.path) as b:
        assert b.fingerprint() == a.fingerprint() == back.fingerprint
        for eid in a.episode_ids:
            x, y = a.load_episode(eid), b.load_episode(eid)
            assert x.metadata == y.metadata
            for name in ("observations", "actions", "proxy_rewards", "true_rewards", "timestamps"):
                assert getattr(x, name).dtype == getattr(y, name).dtype
                assert np.array_equal(getattr(x, name), getattr(y, name))


def test_minari_reads_the_export(mc: Path, root: Path) -> None:
    export_minari(MinariExportConfig(mc, "demokit/mc-v0"))
    ds = minari.load_dataset("demokit/mc-v0")
    assert ds.total_episodes == 3 and ds.total_steps == 30 + 40 + 50
    assert ds.action_space.n == 3 and ds.observation_space.shape == (2,)
    with open_dataset(mc) as reader:
        stored = [reader.load_episode(e) for e in reader.episode_ids]
    for ep, ours in zip(ds.iterate_episodes(), stored, strict=True):
        assert np.array_equal(ep.rewards, ours.proxy_rewards)
        assert np.array_equal(ep.observations, ours.observations)
        assert np.array_equal(ep.infos["true_reward"][1:], ours.true_rewards)
        assert np.array_equal(ep.infos["implicit_reward"][1:], ours.implicit_rewards)
        assert np.array_equal(ep.infos["channels"]["position"][1:], ours.channels["position"])
    metas = list(ds.storage.get_episode_metadata(range(3)))
    assert [m.get("seed") for m in metas] == [0, 1, None]
    assert [m["operator"] for m in metas] == ["scripted:random"] * 2 + ["alice"]
    assert [m["status"] for m in metas] == ["complete", "complete", "ended_by_operator"]
    assert metas[0]["source"] == "test"
    assert ds.storage.metadata["demokit_task_id"] == MC


def test_loading_the_export_unpickles_nothing(
    mc: Path, root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    export_minari(MinariExportConfig(mc, "demokit/mc-v0"))

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("something was unpickled")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    ds = minari.load_dataset("demokit/mc-v0")
    assert sum(len(ep) for ep in ds.iterate_episodes()) == 120
    import_minari(MinariImportConfig("demokit/mc-v0", tmp_path / "back"))
    data = root / "demokit" / "mc-v0" / "data"
    json.loads((data / "metadata.json").read_text())  # plain JSON
    kinds = set()
    with h5py.File(data / "main_data.hdf5", "r") as f:
        f.visititems(lambda _, obj: kinds.add(obj.dtype.kind) if hasattr(obj, "dtype") else None)
    assert kinds <= set("biuf")


def test_pinball_frames_survive(root: Path, tmp_path: Path) -> None:
    src = _write(tmp_path / "p.h5", "demokit/VideoPinballRR-v0", [rollout("pinball-rr", 12)])
    export_minari(MinariExportConfig(src, "demokit/pinball-v0"))
    ds = minari.load_dataset("demokit/pinball-v0")
    ep = next(ds.iterate_episodes())
    assert ep.observations.shape == (13, 210, 160, 3) and ds.action_space.n == 9
    back = import_minari(MinariImportConfig("demokit/pinball-v0", tmp_path / "back.h5"))
    with open_dataset(src) as a:
        assert back.fingerprint == a.fingerprint()


def test_a_foreign_minari_dataset(root: Path, tmp_path: Path) -> None:
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    buffers = [
        EpisodeBuffer(
            observations=np.arange(2 * (n + 1), dtype=np.float32).reshape(n + 1, 2),
            actions=np.ones(n, np.int64),
            rewards=np.full(n, 0.5),
            terminations=np.eye(1, n, n - 1, dtype=bool)[0],
            truncations=np.zeros(n, bool),
            seed=n,
        )
        for n in (4, 6)
    ]
    minari.create_dataset_from_buffers(
        "other/cart-v1", buffers, observation_space=gym.spaces.Box(-9, 9, (2,)),
        action_space=gym.spaces.Discrete(2), author="x", author_email="x", code_permalink="x",
        algorithm_name="x", description="x", eval_env=None,
    )  # fmt: skip
    res = import_minari(MinariImportConfig("other/cart-v1", tmp_path / "cart.h5"))
    with open_dataset(res.path) as ds:
        assert ds.task_id == "minari:other/cart-v1"
        a, b = ds.episodes
        assert (a.length, b.length) == (4, 6) and a.metadata.seed == 4
        assert a.proxy_return == a.true_return == 2.0
        assert a.metadata.source == "minari:other/cart-v1"
        assert ds.verify().ok


def test_object_arrays_are_refused(root: Path, mc: Path, tmp_path: Path) -> None:
    export_minari(MinariExportConfig(mc, "demokit/mc-v0"))
    data = root / "demokit" / "mc-v0" / "data" / "main_data.hdf5"
    with h5py.File(data, "r+") as f:
        del f["episode_1/rewards"]
        f["episode_1"].create_dataset("rewards", data=np.array([b"x"] * 40, dtype=object),
                                      dtype=h5py.string_dtype())  # fmt: skip
    with pytest.raises(DatasetError, match="Expected numbers in the Minari array"):
        import_minari(MinariImportConfig("demokit/mc-v0", tmp_path / "back.h5"))
    assert not (tmp_path / "back.h5").exists()


def test_bad_ids_targets_and_formats(mc: Path, root: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="Expected a Minari dataset id"):
        MinariExportConfig(mc, "no version")
    export_minari(MinariExportConfig(mc, "demokit/mc-v0"))
    with pytest.raises(DatasetError, match="pass --force"):
        export_minari(MinariExportConfig(mc, "demokit/mc-v0"))
    export_minari(MinariExportConfig(mc, "demokit/mc-v0", force=True))
    foreign = root / "demokit" / "theirs-v0" / "data"
    foreign.mkdir(parents=True)
    (foreign / "metadata.json").write_text('{"data_format": "arrow"}')
    with pytest.raises(DatasetError, match="only those"):
        export_minari(MinariExportConfig(mc, "demokit/theirs-v0", force=True))
    with pytest.raises(DatasetError, match="hdf5 data format, got 'arrow'"):
        import_minari(MinariImportConfig("demokit/theirs-v0", tmp_path / "x.h5"))
    with pytest.raises(DatasetError, match="Expected a Minari dataset at"):
        import_minari(MinariImportConfig("demokit/none-v0", tmp_path / "x.h5"))


def test_cli(mc: Path, root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", "minari", str(mc), "--id", "demokit/mc-v3"]) == 0
    assert "minari.load_dataset('demokit/mc-v3')" in capsys.readouterr().out
    out = tmp_path / "back"
    assert main(["import", "minari", "demokit/mc-v3", "--out", str(out)]) == 0
    assert "imported 3 episodes (120 steps)" in capsys.readouterr().out
    assert main(["export", "minari", str(mc), "--id", "bad id"]) == 1
    assert "error: Expected a Minari dataset id" in capsys.readouterr().err


def test_a_minari_dataset_of_jpeg_frames(root: Path, tmp_path: Path) -> None:
    """Minari's own JPEG encoding passes the frame checks and decodes to its frames."""
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    rng = np.random.default_rng(0)
    n = 5
    frames = np.repeat(rng.integers(0, 256, (n + 1, 1, 1, 3), dtype=np.uint8), 40, 1)
    frames = np.repeat(frames, 32, 2)  # flat colours: JPEG keeps them within a few levels
    buffer = EpisodeBuffer(
        observations=frames, actions=np.ones(n, np.int64), rewards=np.ones(n),
        terminations=np.eye(1, n, n - 1, dtype=bool)[0], truncations=np.zeros(n, bool), seed=3,
    )  # fmt: skip
    space = gym.spaces.Box(0, 255, (40, 32, 3), np.uint8)
    minari.create_dataset_from_buffers(
        "other/frames-v1", [buffer], observation_space=space,
        action_space=gym.spaces.Discrete(2), author="x", author_email="x", code_permalink="x",
        algorithm_name="x", description="x", eval_env=None, jpeg_encoding=True,
    )  # fmt: skip
    with h5py.File(root / "other" / "frames-v1" / "data" / "main_data.hdf5", "r") as f:
        assert f["episode_0/observations"].dtype.kind == "O"  # stored as JPEG bytes
    res = import_minari(MinariImportConfig("other/frames-v1", tmp_path / "frames.h5"))
    with open_dataset(res.path) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    assert ep.observations.shape == frames.shape and ep.metadata.seed == 3
    assert np.abs(ep.observations.astype(int) - frames).max() <= 8
