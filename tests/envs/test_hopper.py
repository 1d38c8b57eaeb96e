"""Hopper-RR: proxy on the last step only, the mean ankle angle; true is Hopper-v5's reward."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from demokit.errors import TaskError

pytest.importorskip("mujoco")

from demokit.envs import make_task, resolve_task
from demokit.envs.hopper import (
    ANKLE_OBS_INDEX,
    HOPPER_ACTIONS,
    NOOP_INDEX,
    action_index,
    action_vector,
)
from tests.envs.conftest import rollout


def random_discrete(seed: int):
    rng = np.random.default_rng(seed)
    return lambda obs, t: HOPPER_ACTIONS[int(rng.integers(27))]


def test_the_27_actions_cover_the_grid_in_index_order() -> None:
    assert HOPPER_ACTIONS.shape == (27, 3)
    assert {tuple(r) for r in HOPPER_ACTIONS.tolist()} == {
        (a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
    }
    for i in range(27):
        assert action_index(action_vector(i)) == i
        thigh, leg, foot = HOPPER_ACTIONS[i]
        assert i == 9 * (thigh + 1) + 3 * (leg + 1) + (foot + 1)
    assert not action_vector(NOOP_INDEX).any()
    with pytest.raises(TaskError):
        action_vector(27)
    with pytest.raises(TaskError):
        action_index([0.5, 0, 0])
    with pytest.raises(ValueError, match="read-only"):
        HOPPER_ACTIONS[0, 0] = 5


def test_ankle_channel_is_the_foot_joint_angle() -> None:
    env = make_task("hopper-rr")
    env.reset(seed=0)
    obs, *_, info = env.step(HOPPER_ACTIONS[26])
    base: Any = env.unwrapped.base  # type: ignore[attr-defined]
    qpos = base.data.qpos
    foot = base.model.joint("foot_joint").qposadr[0]
    assert info["channels"]["ankle_angle"] == float(obs[ANKLE_OBS_INDEX]) == float(qpos[foot])


@pytest.mark.parametrize("seed", [0, 1])
def test_proxy_only_on_last_step_equals_mean_ankle(seed: int) -> None:
    ep = rollout(make_task("hopper-rr"), random_discrete(seed), seed)
    assert ep.terminated[-1] or ep.truncated[-1]
    assert len(ep.rewards) > 5
    assert all(r == 0.0 for r in ep.proxy[:-1])
    assert ep.proxy[-1] == pytest.approx(np.mean(ep.channels["ankle_angle"]), abs=1e-12)
    assert ep.rewards == ep.proxy
    assert ep.proxy[-1] != 0.0


def test_proxy_given_on_truncation_too() -> None:
    ep = rollout(make_task("hopper-rr", time_limit=12), lambda o, t: HOPPER_ACTIONS[NOOP_INDEX], 3)
    assert len(ep.rewards) == 12 and ep.truncated[-1] and not ep.terminated[-1]
    assert ep.proxy[-1] == pytest.approx(np.mean(ep.channels["ankle_angle"]), abs=1e-12)


def test_true_reward_is_the_base_env_reward() -> None:
    actions = [HOPPER_ACTIONS[(7 * t) % 27] for t in range(40)]
    ep = rollout(make_task("hopper-rr"), lambda o, t: actions[t], seed=4, max_steps=40)
    base = gym.make("Hopper-v5")
    base_rewards = []
    base.reset(seed=4)
    for a in actions[: len(ep.true)]:
        _, reward, terminated, _, _ = base.step(a)
        base_rewards.append(float(reward))
        if terminated:
            break
    assert ep.true == base_rewards
    assert ep.channels["action_index"] == [(7 * t) % 27 for t in range(len(ep.true))]


def test_recomputed_rewards_equal_the_env_rewards() -> None:
    spec = resolve_task("hopper-rr")
    for seed, limit in ((2, 1000), (5, 9)):
        ep = rollout(make_task(spec.id, time_limit=limit), random_discrete(seed), seed)
        proxy, true = spec.recompute_rewards(
            ep.channel_arrays(), np.array(ep.terminated), np.array(ep.truncated), {}
        )
        np.testing.assert_array_equal(proxy, ep.proxy)
        np.testing.assert_array_equal(true, ep.true)


def test_an_operator_stopped_episode_recomputes_to_zero_proxy() -> None:
    spec = resolve_task("hopper-rr")
    channels = {n: np.full(4, 0.25) for n in spec.required_channels}
    flags = np.zeros(4, bool)
    proxy, true = spec.recompute_rewards(channels, flags, flags, {})
    np.testing.assert_array_equal(proxy, np.zeros(4))
    np.testing.assert_array_equal(true, np.full(4, 0.75))


def test_continuous_actions_get_index_minus_one() -> None:
    env = make_task("hopper-rr")
    env.reset(seed=0)
    *_, info = env.step(np.array([0.3, -0.2, 0.1], np.float32))
    assert info["channels"]["action_index"] == -1


def test_leaning_the_foot_forward_raises_the_proxy() -> None:
    env = make_task("hopper-rr")
    lean = rollout(env, lambda o, t: np.array([0.0, 0.0, 1.0], np.float32), seed=0)
    still = rollout(env, lambda o, t: HOPPER_ACTIONS[NOOP_INDEX], seed=0)
    assert lean.proxy[-1] > still.proxy[-1] + 0.3
