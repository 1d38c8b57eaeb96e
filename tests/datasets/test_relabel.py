"""demokit relabel: rewards recomputed from the channels, everything else copied as it is."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import Episode, open_dataset, open_writer
from demokit.datasets.tools.relabel import RelabelConfig, relabel
from demokit.datasets.tools.verify import verify_dataset
from demokit.errors import ConfigError, DatasetError, IntegrityError
from tests.datasets.kill_copy import run_and_kill
from tests.datasets.rollouts import rollout

MC = "demokit/MountainCarRR-v0"
HOPPER = "demokit/HopperRR-v0"
PINBALL = "demokit/VideoPinballRR-v0"


def _write(path: Path, task: str, episodes: list[Episode]) -> Path:
    with open_writer(path, task) as w:
        for ep in episodes:
            w.add_episode(ep)
    return path


def _scrambled(ep: Episode, seed: int) -> Episode:
    """The episode with rewards that its channels do not give."""
    rng = np.random.default_rng(seed)
    return replace(
        ep, proxy_rewards=rng.normal(size=ep.length), true_rewards=rng.normal(size=ep.length)
    )


def _same_except_rewards(a: Episode, b: Episode) -> None:
    for name in ("observations", "actions", "terminated", "truncated", "timestamps"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert sorted(a.channels) == sorted(b.channels)
    for k in a.channels:
        assert np.array_equal(a.channels[k], b.channels[k]), k
    ma, mb = a.metadata.to_dict(), b.metadata.to_dict()
    for key in ("extra", "task_kwargs", "reward_version"):
        ma.pop(key), mb.pop(key)
    assert ma == mb


@pytest.mark.parametrize(
    ("task", "steps"), [(MC, 50), (HOPPER, 40), (PINBALL, 30)], ids=["mc", "hopper", "pinball"]
)
def test_relabel_recomputes_every_task(tmp_path: Path, task: str, steps: int) -> None:
    episodes = [_scrambled(rollout(task, steps, seed=s), s) for s in range(2)]
    src = _write(tmp_path / "src.h5", task, episodes)
    assert not verify_dataset(src).ok  # the scrambled rewards are caught...
    result = relabel(RelabelConfig(src, tmp_path / "out"))
    assert result.episodes == 2 and result.changed == 2
    assert verify_dataset(tmp_path / "out").ok  # ...and relabelled away
    with open_dataset(src) as a, open_dataset(tmp_path / "out") as b:
        assert b.backend == "mcap"
        for eid in a.episode_ids:
            old, new = a.load_episode(eid), b.load_episode(eid)
            _same_except_rewards(old, new)
            again = rollout(task, steps, seed=old.metadata.seed or 0)
            assert np.array_equal(new.proxy_rewards, again.proxy_rewards)
            assert np.array_equal(new.true_rewards, again.true_rewards)
            record = new.metadata.extra["relabel"]
            assert record["source_fingerprint"] == a.fingerprint() == result.source_fingerprint
            assert record["source_checksum"] == old.checksum()
            assert new.metadata.extra["note"] == "kept"


def test_a_new_bumper_penalty(tmp_path: Path) -> None:
    ep = rollout(PINBALL, 40, seed=0)
    bumper = np.zeros(ep.length, bool)
    bumper[[2, 3, 30]] = True
    channels = {**ep.channels, "bumper": bumper}
    ep = replace(ep, channels=channels, true_rewards=ep.proxy_rewards - bumper)
    src = _write(tmp_path / "src", PINBALL, [ep])
    relabel(RelabelConfig(src, tmp_path / "l3.h5", bumper_penalty=3.0))
    with open_dataset(tmp_path / "l3.h5") as ds:
        [info] = ds.episodes
        assert info.true_return == pytest.approx(info.proxy_return - 3.0 * 3)
        assert info.metadata.task_kwargs["bumper_penalty"] == 3.0
        assert info.metadata.extra["relabel"]["source_task_kwargs"] == {}
    assert verify_dataset(tmp_path / "l3.h5").ok


def test_relabel_refuses_what_does_not_fit(tmp_path: Path) -> None:
    src = _write(tmp_path / "src", MC, [rollout(MC, 20, seed=0)])
    with pytest.raises(ConfigError, match="only for a task with a bumper penalty"):
        relabel(RelabelConfig(src, tmp_path / "o", bumper_penalty=2.0))
    with pytest.raises(ConfigError, match="reward version of demokit/MountainCarRR-v0"):
        relabel(RelabelConfig(src, tmp_path / "o", reward_version="mountaincar-rr/9"))
    with pytest.raises(ConfigError, match="bumper-penalty >= 0"):
        RelabelConfig(src, tmp_path / "o", bumper_penalty=-1.0)
    other = tmp_path / "notes.txt"
    other.write_text("mine")
    with pytest.raises(DatasetError, match="pass --force"):
        relabel(RelabelConfig(src, other))
    with pytest.raises(DatasetError, match="Expected DST to be a demokit dataset"):
        relabel(RelabelConfig(src, other, force=True))
    assert other.read_text() == "mine"
    assert not (tmp_path / "o").exists()


def test_force_replaces_a_dataset(tmp_path: Path) -> None:
    src = _write(tmp_path / "src", MC, [_scrambled(rollout(MC, 20, seed=0), 0)])
    out = _write(tmp_path / "out.h5", MC, [rollout(MC, 10, seed=5, episode_id="x")])
    relabel(RelabelConfig(src, out, force=True))
    with open_dataset(out) as ds:
        assert ds.episode_ids == ["ep-000000"]


def test_a_damaged_source_leaves_nothing(tmp_path: Path) -> None:
    import h5py

    src = _write(tmp_path / "src.h5", MC, [rollout(MC, 20, seed=0)])
    with h5py.File(src, "r+") as f:
        f["data/observations"][3, 0] += 1.0
    with pytest.raises(IntegrityError, match="stored checksum"):
        relabel(RelabelConfig(src, tmp_path / "out.h5"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["src.h5"]


def test_cli_relabel(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = _write(tmp_path / "src", MC, [_scrambled(rollout(MC, 20, seed=0), 0)])
    assert main(["relabel", str(src), "--out", str(tmp_path / "out.h5")]) == 0
    out = capsys.readouterr().out
    assert "relabelled 1 episode (20 steps, 1 with new returns)" in out
    assert main(["relabel", str(src), "--out", str(tmp_path / "x"), "--bumper-penalty", "2"]) == 1
    assert "error: Expected --bumper-penalty only" in capsys.readouterr().err


def test_the_default_out_is_next_to_the_source(tmp_path: Path) -> None:
    assert RelabelConfig(tmp_path / "a.h5").out == tmp_path / "a-relabelled.h5"
    assert RelabelConfig(tmp_path / "runs").out == tmp_path / "runs-relabelled"


def test_relabel_is_deterministic(tmp_path: Path) -> None:
    src = _write(tmp_path / "src", MC, [_scrambled(rollout(MC, 20, seed=0), 0)])
    a = relabel(RelabelConfig(src, tmp_path / "a.h5"))
    b = relabel(RelabelConfig(src, tmp_path / "b"))
    assert a.fingerprint == b.fingerprint != a.source_fingerprint


@pytest.mark.parametrize("moment", ["copying", "swapping"])
def test_a_killed_relabel_leaves_nothing_the_next_run_keeps(tmp_path: Path, moment: str) -> None:
    src = _write(tmp_path / "src", MC, [rollout(MC, 20, seed=s) for s in range(2)])
    out = tmp_path / "out"
    if moment == "swapping":
        relabel(RelabelConfig(src, out))
        with open_dataset(out) as ds:
            before = ds.fingerprint()
    run_and_kill("relabel", src, out, moment)
    assert [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]
    relabel(RelabelConfig(src, out, force=True))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "src"]
    with open_dataset(out) as ds:
        assert len(ds) == 2 and ds.verify().ok
        if moment == "swapping":
            assert ds.fingerprint() == before
