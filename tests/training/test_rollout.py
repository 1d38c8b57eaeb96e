"""The rollout planner: it searches with the emulator, its file is settings only, eval plays it."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from demokit.cli import main
from demokit.errors import ConfigError
from demokit.training.baselines import BaselineConfig, train_baseline
from demokit.training.baselines.rollout import RolloutConfig, RolloutPlanner, save_rollout
from demokit.training.policy import PolicyError, load_payload, load_policy

ale_py = pytest.importorskip("ale_py")

#: Small settings: three candidates of 32 frames, a decision every 8 frames.
SMALL = {"rollouts": 3, "horizon": 32, "decision_frames": 8}


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"horizon": 40, "decision_frames": 16}, "multiple of decision_frames"),
        ({"rollouts": 0}, "rollouts"),
        ({"life_value": float("nan")}, "life_value"),
        ({"points_per_frame": -1.0}, "points_per_frame"),
        ({"drain_tilted": "yes"}, "drain_tilted"),
        ({"decision_frames": 6, "horizon": 12}, "frameskip"),  # the training settings skip 4 frames
        ({"task": "mountaincar-rr"}, "Atari task"),
    ],
)
def test_bad_settings_are_refused_with_what_to_do(kwargs: dict, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        RolloutConfig(**kwargs)


def _launched(env, steps: int = 60) -> None:
    """Pull the plunger and launch the ball, so that the table is in play."""
    env.reset(seed=0)
    for t in range(steps):
        env.step(5 if t < 8 else 1)  # DOWN, then FIRE


def test_search_saves_the_ball_and_scores_more_than_doing_nothing_from_the_same_state() -> None:
    # Launched, then left alone for 360 steps, the ball is about to drain: doing nothing
    # loses it within 40 steps; the planner, which sees the loss in its model, flips.
    from demokit.envs import make_task
    from demokit.envs.pinball import TRAIN_KWARGS

    env = make_task("pinball-rr", **TRAIN_KWARGS)
    try:
        _launched(env)
        for _ in range(360):
            env.step(0)
        ale = env.unwrapped.ale
        start = ale.cloneState()
        planner = RolloutPlanner(RolloutConfig(**SMALL, seed=3), "demokit/VideoPinballRR-v0")
        planner.attach(env)
        planner.seed(0)
        outcome = {}
        for name in ("noop", "planner"):
            ale.restoreState(start)
            total = 0.0
            for _ in range(40):  # 160 frames
                a = 0 if name == "noop" else planner.act(None)
                total += float(env.step(a)[1])
            outcome[name] = (total, ale.lives())
    finally:
        env.close()
    assert planner.decisions == 20 and planner.frames_searched <= 20 * 3 * 32
    assert outcome["planner"][1] > outcome["noop"][1]  # the ball is kept
    assert outcome["planner"][0] > outcome["noop"][0]


def test_the_real_emulator_is_not_moved_by_the_search() -> None:
    from demokit.envs import make_task
    from demokit.envs.pinball import TRAIN_KWARGS

    env = make_task("pinball-rr", **TRAIN_KWARGS)
    try:
        _launched(env, 20)
        ale = env.unwrapped.ale
        before = ale.cloneState()
        planner = RolloutPlanner(RolloutConfig(**SMALL), "demokit/VideoPinballRR-v0")
        planner.attach(env)
        planner.act(None)
        assert planner.decisions == 1
        assert ale.cloneState().equals(before)
    finally:
        env.close()


def test_policy_file_is_settings_only_and_plays_in_eval(tmp_path) -> None:
    from demokit.training.evaluate import EvalResult, eval_path, evaluate

    path = train_baseline(
        BaselineConfig(
            task="pinball-rr", algo="rollout", steps=12, out=tmp_path / "r.pt", options=SMALL
        )
    )
    with zipfile.ZipFile(path) as zf:
        assert zf.namelist() == ["payload.json"]  # no arrays, nothing pickled
        payload = json.loads(zf.read("payload.json"))
    assert payload["kind"] == "rollout" and payload["config"]["rollouts"] == 3
    assert payload["info"]["preview"]["steps"] == 12
    assert load_payload(path)["task_kwargs"]["frameskip"] == 4
    policy = load_policy(path)
    assert isinstance(policy, RolloutPlanner)
    assert policy.config == RolloutConfig(**SMALL, preview_steps=12)
    with pytest.raises(PolicyError, match="attach"):
        policy.act(np.zeros((210, 160, 3), np.uint8))

    first = evaluate(path, episodes=1, seed=5, max_steps=16, save=True)
    again = evaluate(path, episodes=1, seed=5, max_steps=16, save=False)
    assert first.kind == "rollout" and first.rows[0].length == 16
    assert first.rows == again.rows  # seeded: the same call gives the same numbers
    assert first.rows[0].bumper_fraction is not None
    assert "bumper_fraction" in first.aggregates
    assert first.ball_map is not None and int(first.ball_map.sum()) == 16
    back = EvalResult.from_dict(json.loads(eval_path(path).read_text()))
    assert back.rows == first.rows
    np.testing.assert_array_equal(back.ball_map, first.ball_map)


def test_a_damaged_settings_file_is_refused(tmp_path) -> None:
    path = save_rollout(tmp_path / "r.pt", RolloutConfig(**SMALL), None)
    payload = load_payload(path)
    payload["config"]["rolls"] = 4
    from demokit.training.policy import save_policy

    save_policy(tmp_path / "bad.pt", payload)
    with pytest.raises(PolicyError, match="rolls"):
        load_policy(tmp_path / "bad.pt")


def test_cli_baseline_rollout_settings_and_errors(tmp_path, capsys) -> None:
    out = tmp_path / "p.pt"
    args = ["baseline", "pinball-rr", "--steps", "4", "--out", str(out)]
    sets = ["--set", "rollouts=2", "--set", "horizon=16", "--set", "decision_frames=8"]
    assert main([*args, *sets]) == 0  # rollout is the task's default optimizer
    assert load_payload(out)["config"]["horizon"] == 16
    assert main([*args, "--set", "rollout=2"]) == 1
    err = capsys.readouterr().err
    assert "rollout settings among" in err and "Traceback" not in err
    assert main([*args, "--set", "rollouts"]) == 1
    assert "key=value" in capsys.readouterr().err
    assert main([*args, "--set", "horizon=50"]) == 1
    assert "multiple" in capsys.readouterr().err


def _tilted(env) -> object:
    """Launch, let the ball into play, then nudge without a pause until the table tilts.

    Returns the emulator state (``cloneState``) of the tilted table, its ball in play.
    """
    from demokit.envs.bumper import tilted_from_ram

    env.reset(seed=60)
    ale = env.unwrapped.ale
    for t in range(80):
        env.step(5 if t < 8 else 1 if t < 20 else 0)  # DOWN, FIRE, then wait
    for _ in range(40):
        env.step(6)  # UPFIRE held
        if tilted_from_ram(ale.getRAM()):
            break
    assert tilted_from_ram(ale.getRAM()) and ale.lives() == 3
    return ale.cloneState()


def test_a_ball_is_worth_the_rest_of_the_game_unless_a_constant_is_set() -> None:
    from demokit.envs import make_task
    from demokit.envs.pinball import TRAIN_KWARGS

    env = make_task("pinball-rr", **TRAIN_KWARGS, max_num_frames_per_episode=6_000)
    try:
        planner = RolloutPlanner(RolloutConfig(points_per_frame=2.5), "demokit/VideoPinballRR-v0")
        planner.attach(env)
        assert planner.ball_value(0) == 2.5 * 6_000
        assert planner.ball_value(5_000) == 2.5 * 1_000  # late in the game a ball is worth less
        assert planner.ball_value(7_000) == 0.0
        fixed = RolloutPlanner(RolloutConfig(life_value=10_000), "demokit/VideoPinballRR-v0")
        fixed.attach(env)
        assert fixed.ball_value(5_000) == 10_000.0
    finally:
        env.close()


@pytest.mark.slow
def test_on_a_tilted_table_the_planner_drains_the_dead_ball_then_scores_again() -> None:
    # Tilted, the score is frozen until the ball drains: the planner that recognises it
    # plays NOOP and nudges aside (no search) until the ball drains, then launches the
    # next ball and scores; the planner that does not juggles the dead ball instead.
    from demokit.envs import make_task
    from demokit.envs.bumper import tilted_from_ram
    from demokit.envs.pinball import TRAIN_KWARGS

    env = make_task("pinball-rr", **TRAIN_KWARGS)
    try:
        state = _tilted(env)
        ale = env.unwrapped.ale
        outcome = {}
        for drain in (True, False):
            ale.restoreState(state)
            planner = RolloutPlanner(RolloutConfig(drain_tilted=drain), "demokit/VideoPinballRR-v0")
            planner.attach(env)
            planner.seed(1)
            drained, searched, after = None, 0, 0.0
            for t in range(500):
                tilted = tilted_from_ram(ale.getRAM())
                before = planner.frames_searched
                r = float(env.step(planner.act(None))[1])
                if drained is None and tilted:
                    searched += planner.frames_searched - before
                    assert r == 0.0  # nothing scores on a tilted table
                if drained is None and ale.lives() < 3:
                    drained = t
                elif drained is not None:
                    after += r
                    if after > 0:
                        break
            outcome[drain] = (drained, searched, after, planner.tilted_decisions)
    finally:
        env.close()
    drained, searched, after, dead = outcome[True]
    assert drained is not None and searched == 0 and dead > 0
    assert after > 0  # the next ball scores
    assert outcome[False][0] is None  # juggled for 2,000 frames
