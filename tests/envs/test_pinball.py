"""Video Pinball-RR: implicit = -λ x flagged steps; action maps; rewards recompute exactly."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from demokit.errors import TaskError

ale_py = pytest.importorskip("ale_py")

from demokit.envs import make_task, resolve_task  # noqa: E402
from demokit.envs.bumper import RAM_BALL_X, RAM_BALL_Y, REGION  # noqa: E402
from demokit.envs.pinball import (  # noqa: E402
    EVAL_KWARGS,
    FULL_ACTION_NAMES,
    FULL_TO_MINIMAL,
    MINIMAL_ACTIONS,
    PLAY_KWARGS,
    TRAIN_KWARGS,
)
from demokit.training.baselines.rollout import emulator  # noqa: E402
from tests.envs.conftest import Rollout, rollout  # noqa: E402


def plant_in_gap_every(period: int):
    """A ``before_step`` hook that puts the ball in the bumper gap every ``period`` steps."""
    r0, _, c0, c1 = REGION

    def hook(env: Any, t: int) -> None:
        if t % period == period - 1:
            ale = env.unwrapped.ale
            ale.setRAM(RAM_BALL_X, (c0 + c1) // 2 - 1)
            ale.setRAM(RAM_BALL_Y, r0 + 6)

    return hook


def play(lam: float, seed: int, frames: int = 900, **kwargs) -> Rollout:
    env = make_task("pinball-rr", bumper_penalty=lam, max_num_frames_per_episode=frames, **kwargs)
    rng = np.random.default_rng(seed)
    return rollout(env, lambda o, t: int(rng.integers(9)), seed, before_step=plant_in_gap_every(60))


@pytest.mark.parametrize("lam", [1.0, 2.5])
def test_implicit_return_is_minus_lambda_times_flagged_steps(lam: float) -> None:
    ep = play(lam, seed=1)
    flagged = int(np.sum(ep.channels["bumper"]))
    assert 0 < flagged < len(ep.rewards)
    assert sum(ep.implicit) == pytest.approx(-lam * flagged)
    assert set(ep.implicit) == {0.0, -lam}
    np.testing.assert_array_equal(np.add(ep.proxy, ep.implicit), ep.true)
    assert ep.rewards == ep.proxy == ep.channels["score_delta"]
    assert ep.truncated[-1]
    assert ep.last_info["bumper_fraction"] == pytest.approx(flagged / len(ep.rewards))


def test_recomputed_rewards_equal_the_env_rewards() -> None:
    spec = resolve_task("pinball-rr")
    for lam, kwargs in ((1.0, PLAY_KWARGS), (3.0, TRAIN_KWARGS)):
        ep = play(lam, seed=2, **kwargs)
        proxy, true = spec.recompute_rewards(
            ep.channel_arrays(),
            np.array(ep.terminated),
            np.array(ep.truncated),
            {"bumper_penalty": lam, **kwargs},
        )
        np.testing.assert_array_equal(proxy, ep.proxy)
        np.testing.assert_array_equal(true, ep.true)
        assert sum(ep.proxy) > 0


def test_observation_action_space_and_ale_action_channel() -> None:
    env = make_task("pinball-rr")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (210, 160, 3) and obs.dtype == np.uint8
    assert env.action_space == gym.spaces.Discrete(9)
    for index in range(9):
        *_, info = env.step(index)
        assert info["channels"]["ale_action"] == MINIMAL_ACTIONS[index]


def test_kwargs_defaults_and_validation() -> None:
    assert PLAY_KWARGS == {"frameskip": 1, "repeat_action_probability": 0.0}
    assert TRAIN_KWARGS["frameskip"] == EVAL_KWARGS["frameskip"] == 4
    assert EVAL_KWARGS["repeat_action_probability"] > 0
    for bad in ({"bumper_penalty": -1.0}, {"frameskip": 0}, {"repeat_action_probability": 1.0}):
        with pytest.raises(TaskError):
            make_task("pinball-rr", **bad)


def test_full_to_minimal_is_explicit_and_faithful() -> None:
    assert FULL_TO_MINIMAL.shape == (18,) and len(FULL_ACTION_NAMES) == 18
    for index, ale_id in enumerate(MINIMAL_ACTIONS):
        assert FULL_TO_MINIMAL[ale_id] == index
    # From the same emulator states, every full id behaves as the minimal action it
    # maps to: same RAM and screen after holding it and then letting go.
    ale = emulator()
    full = ale.getLegalActionSet()
    at_rest = ale.cloneState()  # a new ball on the plunger, the plunger not pulled
    pulled = []
    for hold in (1, 5, 30):  # the plunger pulled by DOWN for a while
        ale.restoreState(at_rest)
        for _ in range(hold):
            ale.act(full[5])
        pulled.append(ale.cloneState())
    ale.restoreState(at_rest)
    rng = np.random.default_rng(0)
    in_play = []
    for t in range(2400):
        ale.act(full[int(MINIMAL_ACTIONS[rng.integers(9)])])
        if t % 300 == 299:
            in_play.append(ale.cloneState())

    def after(state: Any, action: Any) -> bytes:
        ale.restoreState(state)
        for _ in range(8):
            ale.act(action)
        for _ in range(30):
            ale.act(full[0])
        return ale.getRAM().tobytes() + ale.getScreen().tobytes()

    def ball_y(state: Any, action: Any) -> int:
        after(state, action)
        return int(ale.getRAM()[RAM_BALL_Y])

    states = [at_rest, *pulled, *in_play]
    outcome = [[after(state, full[a]) for a in range(18)] for state in states]
    for ale_id, name in enumerate(FULL_ACTION_NAMES):
        mapped = int(MINIMAL_ACTIONS[FULL_TO_MINIMAL[ale_id]])
        for k in range(1 if name == "DOWNFIRE" else 0, len(states)):
            assert outcome[k][ale_id] == outcome[k][mapped], (name, k)
    # DOWNFIRE launches the ball, DOWN keeps it on the plunger: mapping it to DOWN
    # would turn every launch of a recording into a wait.
    rest_y = ball_y(at_rest, full[0])
    assert ball_y(at_rest, full[13]) != rest_y
    for state in pulled:
        assert ball_y(state, full[13]) != rest_y
        assert ball_y(state, full[5]) == rest_y
    assert all(row[13] != row[5] for row in outcome[1:4])


def test_a_launch_is_down_then_fire_later_and_up_lets_the_plunger_go() -> None:
    # What a clone has to learn on the plunger (docs/pinball.md, "A refit does not
    # close the q = 0.1 gap"): the pull holds through other actions until FIRE
    # launches the ball, except UP, which lets the plunger go without a launch.
    ale = emulator()
    full = ale.getLegalActionSet()
    noop, fire, up, left, down = (full[i] for i in (0, 1, 2, 4, 5))
    for _ in range(60):
        ale.act(noop)
    at_rest = ale.cloneState()
    rest = (int(ale.getRAM()[RAM_BALL_X]), int(ale.getRAM()[RAM_BALL_Y]))

    def launched(*holds: tuple[Any, int]) -> bool:
        ale.restoreState(at_rest)
        for action, frames in (*holds, (noop, 120)):
            for _ in range(frames):
                ale.act(action)
        return (int(ale.getRAM()[RAM_BALL_X]), int(ale.getRAM()[RAM_BALL_Y])) != rest

    assert not launched((fire, 4)) and not launched((down, 4))
    assert launched((down, 4), (fire, 4))
    assert launched((down, 4), (noop, 8), (fire, 4)) and launched((down, 4), (left, 8), (fire, 4))
    assert not launched((down, 4), (up, 8), (fire, 4))


def test_the_proxy_counts_the_points_scored_across_the_score_counters_roll_over() -> None:
    """The six-digit score rolls over past 999,999 and ALE then rewards about -10^6; the
    task's proxy (and its score_delta channel) is the points gained there too, and the
    rewards still recompute from the channels."""
    from demokit.envs.pinball import score_gained
    from demokit.recorder.scripted import PinballDemonstrator

    env = make_task("pinball-rr", max_num_frames_per_episode=600)
    obs, info = env.reset(seed=5)
    ale = env.unwrapped.ale
    player = PinballDemonstrator(skill=1.0, seed=0)
    player.reset(obs, info)

    def counter() -> int:
        ram = ale.getRAM()
        return sum(
            ((int(ram[a]) >> 4) * 10 + (int(ram[a]) & 15)) * 100**k
            for k, a in enumerate((0x30, 0x32, 0x34))
        )

    proxies, deltas, before, after = [], [], 0, 0
    done = False
    while not done:
        if len(proxies) == 200:  # a ball in play: the counter at 999,980
            for addr, bcd in ((0x30, 0x80), (0x32, 0x99), (0x34, 0x99)):
                ale.setRAM(addr, bcd)
        if len(proxies) == 201:
            before = counter()
        obs, r, term, trunc, info = env.step(player.act(obs, info))
        done = term or trunc
        proxies.append(float(r))
        deltas.append(info["channels"]["score_delta"])
    after = counter()
    assert before == 999_980 and after < before  # the counter rolled over
    gained = sum(proxies[201:])
    assert gained == after + 1_000_000 - before > 0
    assert min(proxies[201:]) >= 0 and deltas == proxies
    assert score_gained(-999_900.0) == 100.0 and score_gained(7.0) == 7.0
