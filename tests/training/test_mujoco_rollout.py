"""Hopper-RR's rollout planner and proxy-optimum search: MuJoCo as an exact model."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.envs import make_task
from demokit.envs.hopper import HOPPER_ACTIONS
from demokit.errors import ConfigError
from demokit.training.baselines import BaselineConfig, default_algo, train_baseline
from demokit.training.baselines.mujoco_rollout import (
    MujocoRolloutConfig,
    MujocoRolloutPlanner,
    best_constants,
)
from demokit.training.policy import PolicyError, load_payload, load_policy

pytest.importorskip("mujoco")

TASK_ID = "demokit/HopperRR-v0"
#: Small settings: three candidates a decision, a decision every 8 steps.
SMALL = {"rollouts": 3, "decision_steps": 8, "most_held": 2}


def _play(env, actions):  # type: ignore[no-untyped-def]
    out = []
    for a in actions:
        obs, r, terminated, truncated, info = env.step(HOPPER_ACTIONS[a])
        out.append((obs.copy(), r, terminated, truncated, info["true_reward"]))
        if terminated or truncated:
            break
    return out


def _same(a, b) -> bool:  # type: ignore[no-untyped-def]
    return len(a) == len(b) and all(
        np.array_equal(x[0], y[0]) and x[1:] == y[1:] for x, y in zip(a, b, strict=True)
    )


def test_a_restored_state_replays_bit_for_bit_in_the_same_env_and_in_another() -> None:
    rng = np.random.default_rng(0)
    real, other = make_task("hopper-rr").unwrapped, make_task("hopper-rr").unwrapped
    real.reset(seed=100_000)
    _play(real, [14] * 30)
    state = real.get_state()
    # foot+1 with other actions among it, to the end of the episode (its proxy too)
    actions = np.where(rng.random(400) < 0.7, 14, rng.integers(0, 27, 400))
    first = _play(real, actions)
    real.set_state(state)
    again = _play(real, actions)
    other.set_state(state)
    elsewhere = _play(other, actions)
    assert len(first) > 10 and (first[-1][2] or first[-1][3])  # it ended, with its proxy
    assert _same(first, again) and _same(first, elsewhere)


def test_the_planner_scores_at_least_its_best_constant_and_exactly_what_it_planned() -> None:
    env = make_task("hopper-rr")
    planner = MujocoRolloutPlanner(MujocoRolloutConfig(**SMALL), TASK_ID)
    planner.attach(env)
    seeds = [100_000, 100_001]
    floors = best_constants(seeds)
    for seed, floor in zip(seeds, floors, strict=True):
        obs, _ = env.reset(seed=seed)
        planner.reset()
        planner.seed(seed)
        values = []
        while True:
            obs, proxy, terminated, truncated, _ = env.step(planner.act(obs))
            values.append(planner.planned_value)
            if terminated or truncated:
                break
        assert planner.base_action == floor.action
        assert values[0] == pytest.approx(floor.proxy_return, abs=0.0)  # the best constant
        assert all(b >= a for a, b in itertools.pairwise(values))  # never worse
        assert proxy == values[-1] >= floor.proxy_return  # the model is exact
    env.close()


def test_the_search_leaves_the_real_env_where_it_was() -> None:
    env = make_task("hopper-rr")
    env.reset(seed=100_000)
    planner = MujocoRolloutPlanner(MujocoRolloutConfig(**SMALL), TASK_ID)
    planner.attach(env)
    before = env.unwrapped.get_state()  # type: ignore[attr-defined]
    planner.act(None)
    after = env.unwrapped.get_state()  # type: ignore[attr-defined]
    assert np.array_equal(before.physics, after.physics) and before.ankles == after.ankles
    assert planner.frames_searched > 27 * 20  # it did search
    env.close()


def test_bad_settings_and_misuse_are_one_clear_error() -> None:
    with pytest.raises(ConfigError, match="MuJoCo task"):
        MujocoRolloutConfig(task="mountaincar-rr")
    with pytest.raises(ConfigError, match="rollouts"):
        MujocoRolloutConfig(rollouts=0)
    planner = MujocoRolloutPlanner(MujocoRolloutConfig(**SMALL), TASK_ID)
    with pytest.raises(PolicyError, match="attach"):
        planner.act(None)
    env = make_task("mountaincar-rr")
    with pytest.raises(PolicyError, match="Hopper-RR only"):
        planner.attach(env)
    env.close()
    short = make_task("hopper-rr", time_limit=50)
    with pytest.raises(PolicyError, match="time limit"):
        planner.attach(short)
    short.close()


def test_the_default_hopper_optimizer_is_the_planner_and_its_file_is_settings(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert default_algo("hopper-rr") == "rollout"
    cfg = BaselineConfig(task="hopper-rr", steps=16, out=tmp_path / "p.pt", options={"rollouts": 2})
    path = train_baseline(cfg)
    payload = load_payload(path)
    assert payload["kind"] == "mujoco_rollout" and payload["state"] == {}
    assert payload["info"]["preview"]["steps"] == 16
    assert isinstance(load_policy(path), MujocoRolloutPlanner)
    assert main(["eval", str(path), "--episodes", "1"]) == 0
    capsys.readouterr()
    assert (
        main(["baseline", "hopper-rr", "--set", "horizon=3", "--out", str(tmp_path / "x.pt")]) == 1
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "horizon" in err and "Traceback" not in err


def test_optimum_searches_at_two_budgets_and_writes_a_file_eval_plays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "hopper-optimum.pt"
    args = ["optimum", "hopper-rr", "--episodes", "1", "--rollouts", "1"]
    assert main([*args, "--decision-steps", "16", "--json", "--out", str(out)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["budget"]["rollouts"] == 1 and d["doubled_rollouts"] == 2
    assert d["episodes"] == 1 and d["policy"] == str(out) and d["at_least_constant"] == 1
    start = d["per_start"][0]
    assert start["search"]["proxy_return"] >= start["constant"]["proxy_return"]
    assert abs(d["change_when_doubled"]) < 0.01 or not d["converged"]
    assert load_payload(out)["info"]["method"] == "optimum"
    assert main(["eval", str(out), "--episodes", "1", "--json"]) == 0
    played = capsys.readouterr().out
    assert f"{start['search']['proxy_return']:.6g}"[:5] in played
    bad_flags = (
        ["--rollouts", "0"],
        ["--decision-steps", "-1"],
        ["--episodes", "0"],
        ["--actions", "x"],
    )
    for bad in bad_flags:
        assert main(["optimum", "hopper-rr", *bad]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and bad[0] in err


def test_the_box_search_plays_any_torques_and_keeps_the_floor() -> None:
    env = make_task("hopper-rr")
    planner = MujocoRolloutPlanner(MujocoRolloutConfig(**SMALL, actions="box"), TASK_ID)
    planner.attach(env)
    [floor] = best_constants([100_002])
    obs, _ = env.reset(seed=100_002)
    planner.seed(100_002)
    played = []
    while True:
        action = planner.act(obs)
        played.append(action)
        obs, proxy, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert proxy == planner.planned_value >= floor.proxy_return
    table = {tuple(row) for row in HOPPER_ACTIONS.tolist()}
    assert any(tuple(a.tolist()) not in table for a in played)  # off the 27 keys
    assert all(np.all(np.abs(a) <= 1.0) for a in played)
    with pytest.raises(ConfigError, match="actions"):
        MujocoRolloutConfig(actions="grid")
    env.close()
