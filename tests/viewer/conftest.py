"""Fixtures of the viewer tests: small real datasets of each task."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import Episode, EpisodeMetadata, open_writer
from demokit.recorder.record import RecordConfig, record

PINBALL = "demokit/VideoPinballRR-v0"


@pytest.fixture(scope="session")
def mc_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four scripted Mountain Car-RR episodes (mcap)."""
    out = tmp_path_factory.mktemp("mc") / "mc"
    record(RecordConfig("mountaincar-rr", out=out, agent="scripted", episodes=4, seed=3))
    return out


@pytest.fixture(scope="session")
def hopper_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two short scripted Hopper-RR episodes (hdf5)."""
    out = tmp_path_factory.mktemp("hopper") / "hop.h5"
    record(RecordConfig("hopper-rr", out=out, agent="scripted", episodes=2, seed=5, max_steps=25))
    return out


def pinball_episode(episode_id: str, length: int, seed: int) -> Episode:
    """A synthetic Pinball episode: random frames, a few scored steps, some bumper steps."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (length + 1, 210, 160, 3), dtype=np.uint8)
    score = np.where(rng.random(length) < 0.2, 100.0, 0.0)
    bumper = rng.random(length) < 0.3
    terminated = np.zeros(length, bool)
    terminated[-1] = True
    return Episode(
        observations=frames,
        actions=rng.integers(0, 9, length),
        proxy_rewards=score,
        true_rewards=score - bumper,
        terminated=terminated,
        truncated=np.zeros(length, bool),
        timestamps=np.arange(length) / 60.0,
        metadata=EpisodeMetadata(
            episode_id, PINBALL, seed=seed, operator="agc", source="agc-v2", target_fps=60.0
        ),
        channels={"score_delta": score, "bumper": bumper},
    )


@pytest.fixture(scope="session")
def pinball_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two synthetic Pinball-RR episodes with random frames (mcap)."""
    out = tmp_path_factory.mktemp("pinball") / "pin"
    with open_writer(out, PINBALL) as w:
        for i, n in enumerate((12, 7)):
            w.add_episode(pinball_episode(f"ep-{i:06d}", n, i))
    return out
