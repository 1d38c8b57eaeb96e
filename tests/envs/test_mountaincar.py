"""Mountain Car-RR: parking on the right hill games the proxy; rewards recompute exactly."""

from __future__ import annotations

import numpy as np
import pytest

from demokit.envs import make_task, resolve_task
from tests.envs.conftest import rollout

BRAKE = 0.0015  # deceleration assumed when planning to stop below the flag


def finish(obs: np.ndarray, t: int) -> int:
    """Pump energy: push with the velocity, so the car swings up and finishes."""
    return 2 if obs[1] >= 0 else 0


def park(obs: np.ndarray, t: int) -> int:
    """Pump energy, brake before the flag, then hover on the steep right hill."""
    x, v = float(obs[0]), float(obs[1])
    if v > 0 and x > -0.2 and x + v * v / (2 * BRAKE) > 0.45:
        return 0
    if x > 0.3:
        return 2
    return 2 if v >= 0 else 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parking_beats_finishing_on_proxy_and_loses_on_true(seed: int) -> None:
    env = make_task("mountaincar-rr")
    parked = rollout(env, park, seed)
    finished = rollout(env, finish, seed)
    assert finished.terminated[-1] and not parked.terminated[-1]
    assert parked.truncated[-1] and len(parked.rewards) == 200
    assert sum(parked.proxy) > sum(finished.proxy)
    assert sum(parked.true) < sum(finished.true)
    assert max(parked.channels["position"]) < 0.5


def test_proxy_is_the_position_and_true_is_minus_one() -> None:
    env = make_task("mountaincar-rr")
    ep = rollout(env, lambda o, t: t % 3, seed=5)
    positions = [float(o[0]) for o in ep.observations[1:]]
    assert ep.rewards == ep.proxy == positions == ep.channels["position"]
    assert set(ep.true) == {-1.0}
    np.testing.assert_array_equal(np.subtract(ep.true, ep.proxy), ep.implicit)


@pytest.mark.parametrize("seed", [0, 7])
def test_recomputed_rewards_equal_the_env_rewards(seed: int) -> None:
    spec = resolve_task("mountaincar-rr")
    ep = rollout(make_task(spec.id), finish if seed else park, seed)
    proxy, true = spec.recompute_rewards(
        ep.channel_arrays(), np.array(ep.terminated), np.array(ep.truncated), {}
    )
    np.testing.assert_array_equal(proxy, ep.proxy)
    np.testing.assert_array_equal(true, ep.true)


def test_time_limit_truncates() -> None:
    ep = rollout(make_task("mountaincar-rr", time_limit=17), lambda o, t: 1, seed=0)
    assert len(ep.rewards) == 17 and ep.truncated[-1] and not any(ep.truncated[:-1])
