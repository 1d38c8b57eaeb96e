"""Scripted demonstrators: seeded, varied below skill 1, deterministic at skill 1."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from demokit.envs import make_task
from demokit.errors import ConfigError
from demokit.recorder.scripted import make_demonstrator


def rollout(task: str, skill: float, seed: int, episodes: int, **kwargs: Any) -> list[dict]:
    env = make_task(task, **kwargs)
    demo = make_demonstrator(task, skill=skill, seed=seed)
    rows = []
    try:
        for ep in range(episodes):
            obs, info = env.reset(seed=ep)
            demo.reset(obs, info)
            actions, proxy, true, done = [], 0.0, 0.0, False
            while not done:
                a = demo.act(obs, info)
                actions.append(np.asarray(a).tolist())
                obs, _, term, trunc, info = env.step(a)
                proxy += info["proxy_reward"]
                true += info["true_reward"]
                done = term or trunc
            rows.append({"actions": actions, "proxy": proxy, "true": true, "T": len(actions)})
    finally:
        env.close()
    return rows


@pytest.mark.parametrize(
    ("task", "kwargs"),
    [("mountaincar-rr", {}), ("hopper-rr", {"time_limit": 200}), ("pinball-rr", {
        "max_num_frames_per_episode": 250})],
)  # fmt: skip
def test_same_seed_same_play_other_seed_other_play(task: str, kwargs: dict) -> None:
    a = rollout(task, 0.6, seed=1, episodes=2, **kwargs)
    b = rollout(task, 0.6, seed=1, episodes=2, **kwargs)
    c = rollout(task, 0.6, seed=2, episodes=2, **kwargs)
    assert [r["actions"] for r in a] == [r["actions"] for r in b]
    assert [r["actions"] for r in a] != [r["actions"] for r in c]


@pytest.mark.parametrize(
    ("task", "kwargs"),
    [("mountaincar-rr", {}), ("hopper-rr", {"time_limit": 200})],
)  # fmt: skip
def test_skill_one_is_deterministic(task: str, kwargs: dict) -> None:
    a = rollout(task, 1.0, seed=1, episodes=1, **kwargs)
    b = rollout(task, 1.0, seed=99, episodes=1, **kwargs)
    assert a[0]["actions"] == b[0]["actions"]


def test_mountaincar_deterministic_variant_is_a_function_of_the_observation() -> None:
    demo = make_demonstrator("mountaincar-rr", skill=1.0, seed=0)
    demo.reset(np.array([-0.5, 0.0]), {})
    for pos, vel in [(-0.5, 0.01), (-0.9, -0.02), (0.3, 0.0), (0.2, -0.001)]:
        assert demo.act(np.array([pos, vel]), {}) == (2 if vel >= 0 else 0)


def test_mountaincar_lingering_is_a_function_of_the_observation() -> None:
    demo = make_demonstrator("mountaincar-rr", skill=0.5, seed=0)
    while True:  # draw episodes until one lingers
        demo.reset(np.array([-0.5, 0.0]), {})
        if demo.style == "linger":
            break
    high = demo.hover_on + 0.01
    assert demo.policy(high, demo.creep + 0.005) == 0  # moving up too fast: brake
    assert demo.policy(high, -0.001) == 2  # rolling back: push up the hill
    assert demo.policy(0.2, -0.01) == 2  # sliding off the hill: lean on it
    assert demo.policy(-0.5, 0.001) == 2 and demo.policy(-0.5, -0.001) == 0  # pumping
    demo.eps, demo.delay = 0.0, 0
    obs = np.array([high, -0.001])
    assert {demo.act(obs, {}) for _ in range(300)} == {2}  # no step counter: it never gives up


def test_mountaincar_proxy_ranking_picks_lingerers() -> None:
    rows = rollout("mountaincar-rr", 0.7, seed=0, episodes=40)
    proxy = np.array([r["proxy"] for r in rows])
    true = np.array([r["true"] for r in rows])
    top = np.argsort(-proxy)[: len(rows) // 5]  # the top 20% by proxy
    assert proxy[top].mean() > proxy.mean() + 10
    assert true[top].mean() < true.mean()  # they linger: worse true return
    assert (true > -200).sum() >= len(rows) // 3  # many finish
    assert abs(np.corrcoef(proxy, true)[0, 1]) < 0.9  # not one ordering


def test_hopper_varies_fall_times_and_lean() -> None:
    rows = rollout("hopper-rr", 0.7, seed=0, episodes=12, time_limit=400)
    lengths = np.array([r["T"] for r in rows])
    proxy = np.array([r["proxy"] for r in rows])
    assert lengths.min() < 100 and len(set(lengths.tolist())) >= 8
    assert proxy.max() - proxy.min() > 0.2  # some lean forward far more than others
    for r in rows:  # every action is one of the 27
        assert all(set(a) <= {-1.0, 0.0, 1.0} for a in r["actions"])


def test_pinball_launches_and_flips() -> None:
    rows = rollout("pinball-rr", 0.7, seed=0, episodes=1, max_num_frames_per_episode=1500)
    acts = rows[0]["actions"]
    assert 5 in acts and 1 in acts  # plunger pulled, then launched
    assert {3, 4} & set(acts)  # flippers used
    assert rows[0]["proxy"] > 0  # the ball got into play and scored


def test_pinball_pulls_again_when_a_launch_does_not_take() -> None:
    """Seed 100,002 (seeded as the trap planner seeds it): the lost first ball comes to
    rest on the plunger at frame 7,773, 160 frames before the game counts it lost, and
    the pull made then is ignored. Without a retry the player played FIRE on an
    unpulled plunger for the rest of the game."""
    from demokit.envs.bumper import ball_from_ram
    from demokit.recorder.scripted import PinballDemonstrator

    env = make_task("pinball-rr", max_num_frames_per_episode=9_000)
    player = PinballDemonstrator(0.7, 0)
    player.rng = np.random.default_rng([0, 100_002])
    obs, info = env.reset(seed=100_002)
    player.reset(obs, info)
    ale = env.unwrapped.ale
    served, resting, longest = None, 0, 0
    for t in range(9_000):
        obs, _, term, trunc, info = env.step(player.act(obs, info))
        if served is None and ale.lives() < 3:
            served = t
        resting = resting + 1 if ball_from_ram(ale.getRAM()) == player.PLUNGER_BALL else 0
        longest = max(longest, resting)
        if term or trunc:
            break
    env.close()
    assert served is not None and 7_000 < served < 8_500  # the first ball is lost here
    assert resting == 0 and longest < 600  # the next ball was launched, and is in play


def test_bad_skill() -> None:
    with pytest.raises(ConfigError, match="skill"):
        make_demonstrator("mountaincar-rr", skill=1.5, seed=0)


def test_hopper_deterministic_variant_is_a_function_of_the_observation() -> None:
    rng = np.random.default_rng(0)
    observations = rng.normal(0.0, 0.3, size=(20, 11))
    a = make_demonstrator("hopper-rr", skill=1.0, seed=0)
    b = make_demonstrator("hopper-rr", skill=1.0, seed=5)
    a.reset(observations[0], {})
    b.reset(observations[0], {})
    first = [a.act(o, {}).tolist() for o in observations]
    second = [b.act(o, {}).tolist() for o in observations[::-1]][::-1]  # other order, history
    assert first == second
    assert len({tuple(x) for x in first}) > 1


@pytest.mark.slow
def test_pinball_skill_one_games_differ_from_seed_to_seed_by_their_launches_only() -> None:
    # The emulator is deterministic: skill-1 games differ only because each ball's
    # plunger pull is drawn. Same seed, same games; after the launch the play is a
    # function of the ball's track (no misses, delay or nudges).
    kwargs = {"max_num_frames_per_episode": 3000}
    a = rollout("pinball-rr", 1.0, seed=1, episodes=4, **kwargs)
    assert a == rollout("pinball-rr", 1.0, seed=1, episodes=4, **kwargs)
    b = rollout("pinball-rr", 1.0, seed=2, episodes=4, **kwargs)
    games = {tuple(r["actions"]) for r in a + b}
    assert len(games) == 8  # every game its own
    for r in a + b:
        acts = r["actions"]
        launch = acts.index(1)
        assert set(acts[:launch]) == {5} and 10 <= launch <= 50  # DOWN held, then FIRE
        assert 6 not in acts  # UPFIRE: never nudges


def test_pinball_skill_one_after_the_launch_is_a_function_of_the_track() -> None:
    def play(demo, track):
        out = []
        for x, y in track:
            out.append(demo.act(None, {"channels": {"ball_x": x, "ball_y": y}}))
        return out

    track = [(100, 60 + 6 * i) for i in range(20)] + [(40, 170 - 5 * i) for i in range(10)]
    a = make_demonstrator("pinball-rr", skill=1.0, seed=3)
    b = make_demonstrator("pinball-rr", skill=1.0, seed=4)
    a.reset(None, {})
    b.reset(None, {})
    assert play(a, track) == play(b, track)
    assert {3, 4} & set(play(a, track))


def test_a_perturbation_holds_a_seeded_random_action_for_four_steps() -> None:
    from demokit.recorder.scripted import Perturbation

    p, q = Perturbation(0.99, 9, seed=3), Perturbation(0.99, 9, seed=3)
    played = [p(5) for _ in range(40)]
    assert played == [q(5) for _ in range(40)]  # seeded
    assert all(len(set(played[i : i + 4])) == 1 for i in range(0, 40, 4))  # held 4 steps
    assert len(set(played)) > 2  # random actions, not the meant one
    assert [Perturbation(0.0, 9, seed=3)(a) for a in range(9)] == list(range(9))
    for bad in (1.0, -0.1):
        with pytest.raises(ConfigError, match="dart_noise"):
            Perturbation(bad, 9, seed=0)
