"""Fixtures of the store tests: small synthetic episodes and a dataset path per backend."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import DatasetWriter, Episode, EpisodeInfo, EpisodeMetadata
from demokit.datasets.backends import backend_names, get_backend

TASK = "demokit/MountainCarRR-v0"
#: Every registered backend: the contract tests run against each.
BACKENDS = backend_names()


def make_episode(
    episode_id: str,
    length: int = 50,
    seed: int = 0,
    task_id: str = TASK,
    obs_shape: tuple[int, ...] = (2,),
    obs_dtype: str = "float32",
    status: str = "complete",
) -> Episode:
    """A synthetic episode with random arrays, a scalar and a vector channel."""
    rng = np.random.default_rng(seed)
    if np.dtype(obs_dtype) == np.uint8:
        obs = rng.integers(0, 256, (length + 1, *obs_shape), dtype=np.uint8)
    else:
        obs = rng.normal(size=(length + 1, *obs_shape)).astype(obs_dtype)
    terminated = np.zeros(length, bool)
    terminated[-1] = True
    meta = EpisodeMetadata(
        episode_id=episode_id,
        task_id=task_id,
        task_kwargs={"max_steps": 200, "nested": {"a": [1, 2]}},
        reward_version="v1",
        seed=seed,
        operator="scripted:test",
        source="test",
        start_time=1000.0 + seed,
        end_time=1010.0 + seed,
        target_fps=30.0,
        achieved_fps=29.5,
        status=status,
        keymap={"left": ["LEFT"]},
        versions={"demokit": "0.1.0"},
        extra={"note": "synthetic"},
    )
    return Episode(
        observations=obs,
        actions=rng.integers(0, 3, length),
        proxy_rewards=-np.ones(length),
        true_rewards=rng.normal(size=length),
        terminated=terminated,
        truncated=np.zeros(length, bool),
        timestamps=1000.0 + np.arange(length) / 30.0,
        metadata=meta,
        channels={
            "position": rng.normal(size=length),
            "bumper": rng.random(length) < 0.3,
            "vec": rng.normal(size=(length, 3)).astype(np.float32),
        },
    )


def stream_episode(
    writer: DatasetWriter, episode: Episode, pace: float = 0.0, flush_every: int = 0
) -> EpisodeInfo:
    """Write ``episode`` through the per-step API; returns the EpisodeInfo.

    ``pace`` sleeps that many seconds every 10 steps (crash tests: spread the writing out);
    ``flush_every`` flushes after that many steps (many small batches: mcap chunks).
    """
    m = episode.metadata
    ep = writer.begin_episode(m, episode.observations[0])
    for t in range(episode.length):
        ep.step(
            episode.actions[t],
            episode.observations[t + 1],
            float(episode.proxy_rewards[t]),
            float(episode.true_rewards[t]),
            bool(episode.terminated[t]),
            bool(episode.truncated[t]),
            channels={k: v[t] for k, v in episode.channels.items()},
            timestamp=float(episode.timestamps[t]),
        )
        if pace and t % 10 == 0:
            time.sleep(pace)
        if flush_every and (t + 1) % flush_every == 0:
            ep.flush()
    return ep.finish(status=m.status, end_time=m.end_time, achieved_fps=m.achieved_fps)


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def dataset_path(tmp_path: Path, backend: str) -> Path:
    suffixes = get_backend(backend).suffixes
    return tmp_path / ("data" + (suffixes[0] if suffixes else ""))


@pytest.fixture
def episode_factory() -> Callable[..., Episode]:
    return make_episode


def assert_episodes_equal(a: Episode, b: Episode, check_status: bool = True) -> None:
    """Equal arrays (values, dtypes, shapes), channels and metadata."""
    for name in (
        "observations",
        "actions",
        "proxy_rewards",
        "true_rewards",
        "terminated",
        "truncated",
        "timestamps",
    ):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, (name, x.dtype, y.dtype)
        assert x.shape == y.shape, (name, x.shape, y.shape)
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert sorted(a.channels) == sorted(b.channels)
    for k in a.channels:
        assert a.channels[k].dtype == b.channels[k].dtype, k
        np.testing.assert_array_equal(a.channels[k], b.channels[k], err_msg=k)
    da, db = a.metadata.to_dict(), b.metadata.to_dict()
    if not check_status:
        da.pop("status")
        db.pop("status")
    assert da == db
