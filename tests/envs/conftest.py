"""Fixtures for the task tests: small rollouts and emulator frame samples."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest


@dataclass
class Rollout:
    """One episode's per-step record, as a recorder would store it."""

    actions: list[Any] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    proxy: list[float] = field(default_factory=list)
    true: list[float] = field(default_factory=list)
    implicit: list[float] = field(default_factory=list)
    terminated: list[bool] = field(default_factory=list)
    truncated: list[bool] = field(default_factory=list)
    channels: dict[str, list[Any]] = field(default_factory=dict)
    observations: list[np.ndarray] = field(default_factory=list)
    last_info: dict[str, Any] = field(default_factory=dict)

    def channel_arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(values) for name, values in self.channels.items()}


def rollout(
    env: gym.Env,
    policy: Callable[[np.ndarray, int], Any],
    seed: int,
    max_steps: int = 100_000,
    before_step: Callable[[gym.Env, int], None] | None = None,
) -> Rollout:
    """Run one episode of ``policy(obs, t)`` and keep everything."""
    out = Rollout()
    obs, _ = env.reset(seed=seed)
    out.observations.append(obs)
    for t in range(max_steps):
        if before_step is not None:
            before_step(env, t)
        action = policy(obs, t)
        obs, reward, terminated, truncated, info = env.step(action)
        out.actions.append(action)
        out.rewards.append(float(reward))
        out.proxy.append(info["proxy_reward"])
        out.true.append(info["true_reward"])
        out.implicit.append(info["implicit_reward"])
        out.terminated.append(terminated)
        out.truncated.append(truncated)
        out.observations.append(obs)
        for name, value in info["channels"].items():
            out.channels.setdefault(name, []).append(value)
        out.last_info = info
        if terminated or truncated:
            break
    return out


@pytest.fixture(scope="session")
def pinball_samples() -> tuple[np.ndarray, np.ndarray]:
    """1,500 emulator frames with the ball all over the table, and their RAM."""
    pytest.importorskip("ale_py")
    from demokit.envs.bumper import emulator_samples

    return emulator_samples(1500, seed=11)
