"""Hopper-RR and Video Pinball-RR end to end: fit on real task episodes, then play."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from demokit.errors import DatasetError
from demokit.training.evaluate import evaluate
from demokit.training.fit import FitConfig, fit
from demokit.training.models import ClonedPolicy
from demokit.training.policy import load_policy
from tests.training.synthetic_data import MemoryReader, rollout

HOPPER = "demokit/HopperRR-v0"
PINBALL = "demokit/VideoPinballRR-v0"


def test_hopper_fit_and_play(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    from demokit.envs import make_task
    from demokit.envs.hopper import HOPPER_ACTIONS

    env = make_task("hopper-rr")

    def agent(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        # Deterministic per joint: thigh follows the sign of the first velocity, foot pushes.
        return np.array([1.0 if obs[5] > 0 else -1.0, 0.0, 1.0], np.float32)

    eps = [rollout(env, agent, f"ep-{i:06d}", i, HOPPER) for i in range(12)]
    assert all(tuple(a) in {tuple(r) for r in HOPPER_ACTIONS} for a in eps[0].actions)
    [out] = fit(
        FitConfig(tmp_path / "hop", qs=[1.0], out=tmp_path, steps=600, progress=False),
        MemoryReader(eps, HOPPER),
    )
    assert out.loop.best_val_loss < 0.5
    policy = load_policy(out.path)
    assert isinstance(policy, ClonedPolicy) and policy.act_mode == "expected"
    obs = eps[0].observations[3]
    action = policy.act(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1)
    assert np.sign(action[0]) == agent(obs, np.random.default_rng())[0]
    result = evaluate(out.path, episodes=2, seed=0, save=False)
    assert all(r.length > 0 for r in result.rows)

    # Streamed: the network's input size comes from the data, and a dataset whose
    # observations do not match the task is one clear error.
    streamed = FitConfig(
        tmp_path / "hop", qs=[1.0], out=tmp_path / "s", steps=5, max_memory_mb=0.01, progress=False
    )
    [s] = fit(streamed, MemoryReader(eps, HOPPER))
    assert s.streamed and load_policy(s.path).spec["in_dim"] == 11
    pad = [np.hstack([e.observations, np.ones((len(e.observations), 1))]) for e in eps]
    wide = [dataclasses.replace(e, observations=o) for e, o in zip(eps, pad, strict=True)]
    with pytest.raises(DatasetError, match="observations of 11 numbers, got 12"):
        fit(streamed, MemoryReader(wide, HOPPER))


def test_pinball_fit_streamed_and_play(tmp_path: Path) -> None:
    pytest.importorskip("ale_py")
    import gymnasium as gym

    from demokit.envs import make_task
    from demokit.envs.pinball import PLAY_KWARGS

    env = gym.wrappers.TimeLimit(make_task("pinball-rr", **PLAY_KWARGS), 60)

    def agent(obs: np.ndarray, rng: np.random.Generator) -> int:
        return int(rng.integers(9))

    eps = [
        rollout(env, agent, f"ep-{i:06d}", i, PINBALL, task_kwargs=dict(PLAY_KWARGS))
        for i in range(3)
    ]
    reader = MemoryReader(eps, PINBALL)
    cfg = dict(qs=[1.0], out=tmp_path, steps=4, batch_size=8, eval_every=2, progress=False)
    [streamed] = fit(FitConfig(tmp_path / "pin", max_memory_mb=0.001, **cfg), reader)
    [in_memory] = fit(FitConfig(tmp_path / "pin2", **cfg), reader)
    assert streamed.streamed and not in_memory.streamed
    # Both count the decisions they train on (every 4th step), not the steps.
    assert streamed.train_steps == in_memory.train_steps
    assert in_memory.train_steps + in_memory.val_steps == sum(-(-e.length // 4) for e in eps)
    assert streamed.loop.steps == 4 and streamed.val_steps > 0
    policy = load_policy(in_memory.path)
    assert isinstance(policy, ClonedPolicy) and policy.spec["frames_per_step"] == 1
    result = evaluate(in_memory.path, episodes=1, seed=0, max_steps=30, save=False)
    assert result.rows[0].length == 30 and result.rows[0].truncated
    assert result.task_kwargs["frameskip"] == 1
