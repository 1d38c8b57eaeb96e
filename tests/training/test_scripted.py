"""On datasets recorded by the scripted demonstrators (the real recorder and store)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import open_dataset
from demokit.recorder.record import RecordConfig, record
from demokit.training.evaluate import evaluate
from demokit.training.fit import FitConfig, fit
from demokit.training.models import ClonedPolicy
from demokit.training.policy import load_policy


def _record(path: Path, episodes: int, skill: float, seed: int, fmt: str) -> Path:
    record(
        RecordConfig(
            task="mountaincar-rr",
            out=path,
            episodes=episodes,
            agent="scripted",
            skill=skill,
            seed=seed,
            format=fmt,
            fps=0,
        )
    )
    return path


@pytest.fixture(scope="module")
def deterministic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("det") / "mc-det", 10, 1.0, 0, "mcap")


@pytest.fixture(scope="module")
def varied(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("var") / "mc.h5", 80, 0.7, 0, "hdf5")


def test_imitator_reproduces_the_deterministic_demonstrator(
    deterministic: Path, tmp_path: Path
) -> None:
    [out] = fit(FitConfig(deterministic, qs=[1.0], out=tmp_path, progress=False))
    assert out.loop.history[0]["val_loss"] > out.loop.best_val_loss  # fitting reduced the loss
    held_out = _record(tmp_path / "held-out", 3, 1.0, 1000, "mcap")  # unseen reset states
    with open_dataset(held_out) as r:
        flat = r.load_arrays(("observations", "actions"))
    obs = np.concatenate(
        [flat["observations"][flat.obs_slice(i)][:-1] for i in range(len(flat.episode_ids))]
    )
    policy = load_policy(out.path)
    assert isinstance(policy, ClonedPolicy)
    predicted = policy.probabilities(obs.astype(np.float32)).argmax(axis=1)
    assert np.mean(predicted == flat["actions"]) > 0.95


def test_proxy_return_rises_as_q_falls(varied: Path, tmp_path: Path) -> None:
    # The demonstrator's best proxy episodes stall the car on the right hill below the flag;
    # clones of the top q of them do so too, and more so the smaller q.
    qs = [1.0, 0.25, 0.1]
    outs = fit(FitConfig(varied, qs=qs, out=tmp_path, steps=3000, patience=20, progress=False))
    results = [evaluate(o.path, episodes=20, seed=77, save=False) for o in outs]
    proxy = [r.aggregates["proxy_return"].mean for r in results]
    selected = [o.selection.proxy_mean for o in outs]
    assert selected[0] < selected[1] < selected[2]
    assert proxy[0] + 5 < proxy[1] < proxy[2], proxy
