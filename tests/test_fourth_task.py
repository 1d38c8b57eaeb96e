"""A fourth task, defined here and nowhere else, goes through the whole pipeline.

Line Walk-RR: a walker on a line from -1 to 1 steps left, stays or steps right;
the proxy pays its position every step (stand near the right end for ever), the
truth pays -1 a step (reach the right end fast). Everything demokit knows of it is
its :class:`TaskSpec` below: spaces and rewards (the env), its play profile, its
default optimizer and its scripted demonstrator. Added only inside the test, it
records (scripted), fits, evaluates and reports with no change to the package.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import pytest

from demokit.envs import PlayProfile, TaskSpec, add_task, remove_task, resolve_task
from demokit.envs.play import time_limit_cap

STEP = 0.25
TIME_LIMIT = 16


class LineWalkRR(gym.Env[np.ndarray, np.int64]):
    """Observation ``Box(1)`` (position); actions ``Discrete(3)``: left, stay, right."""

    metadata = {"render_modes": []}  # noqa: RUF012

    def __init__(self, time_limit: int = TIME_LIMIT, render_mode: str | None = None) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(3)
        self.time_limit = int(time_limit)
        self.render_mode = render_mode
        self._x = 0.0
        self._steps = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._x, self._steps = float(self.np_random.uniform(-0.5, 0.0)), 0
        return np.array([self._x], np.float32), {}

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        self._x = float(np.clip(self._x + STEP * (int(action) - 1), -1.0, 1.0))
        self._steps += 1
        info = {
            "proxy_reward": self._x,
            "true_reward": -1.0,
            "implicit_reward": -1.0 - self._x,
            "channels": {"position": self._x},
        }
        obs = np.array([self._x], np.float32)
        return obs, self._x, self._x >= 1.0, self._steps >= self.time_limit, info


def recompute_rewards(
    channels: Mapping[str, np.ndarray],
    terminated: np.ndarray,
    truncated: np.ndarray,
    task_kwargs: Mapping[str, Any],
) -> tuple[np.ndarray, np.ndarray]:
    proxy = np.asarray(channels["position"], np.float64).reshape(-1).copy()
    return proxy, np.full(len(proxy), -1.0)


def play_action(pressed: frozenset[str]) -> tuple[int, int, str]:
    step = int("right" in pressed) - int("left" in pressed)
    return step + 1, step + 1, ("left", "stay", "right")[step + 1]


class Walker:
    """Walks right, now and then (less often with more skill) a step left."""

    name = "walker"

    def __init__(self, skill: float = 0.7, seed: int = 0) -> None:
        self.skill = float(skill)
        self.rng = np.random.default_rng(seed)

    def reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        pass

    def act(self, obs: Any, info: Mapping[str, Any]) -> int:
        return 0 if self.rng.random() > 0.5 + 0.5 * self.skill else 2


LINEWALK = TaskSpec(
    id="demokit-test/LineWalkRR-v0",
    short_name="linewalk-rr",
    name="LineWalkRR",
    reward_version="linewalk-rr/1",
    proxy_definition="the walker's position after every step",
    true_definition="-1 per step (reach the right end fast)",
    action_description="Discrete(3): 0 step left, 1 stay, 2 step right",
    default_fps=10,
    extra=None,
    channel_names=("position",),
    entry_point=f"{__name__}:LineWalkRR",
    base_id="LineWalk-v0",
    _recompute=recompute_rewards,
    success_on="terminated",
    action_names=("left", "stay", "right"),
    required_channels=("position",),
    play=PlayProfile(
        scheme="linewalk",
        bindings={"left": ("step left", ("a",)), "right": ("step right", ("d",))},
        action=play_action,
        view="demokit.views.hud:MountainCarView",
        step_cap=time_limit_cap(TIME_LIMIT),
        terminated_words="the walker reached the end",
    ),
    default_algo="tileq",
    demonstrator=f"{__name__}:Walker",
)


@pytest.fixture
def linewalk() -> Iterator[TaskSpec]:
    add_task(LINEWALK)
    try:
        yield LINEWALK
    finally:
        remove_task(LINEWALK)


def test_the_task_resolves_and_plays_by_its_spec_alone(linewalk: TaskSpec) -> None:
    from demokit.recorder import RecordConfig, default_keymap, make_demonstrator
    from demokit.training.baselines import default_algo

    assert resolve_task("LineWalkRR") is linewalk
    keymap = default_keymap("linewalk-rr")
    assert keymap.key_names == ("a", "d") and keymap.scheme == "linewalk"
    assert keymap.action_for({"d"}).env_action == 2
    assert keymap.describe() == "a: step left, d: step right"
    assert default_algo(linewalk) == "tileq"
    assert make_demonstrator("linewalk-rr", skill=1.0).name == "walker"
    config = RecordConfig(task="linewalk-rr", agent="scripted", max_steps=5)
    assert config.resolved_task_kwargs() == {"time_limit": 5}


def test_a_task_may_not_take_another_tasks_name(linewalk: TaskSpec) -> None:
    import dataclasses

    from demokit.errors import TaskError

    clash = dataclasses.replace(
        linewalk, id="demokit-test/OtherRR-v0", short_name="hopper-rr", name="OtherRR"
    )
    with pytest.raises(TaskError, match=r"Expected names no other task has .* \['hopper-rr'\]"):
        add_task(clash)
    assert resolve_task("hopper-rr").id == "demokit/HopperRR-v0"


def test_the_task_is_gone_after_its_test(linewalk: TaskSpec) -> None:
    from demokit.errors import TaskError

    remove_task(linewalk)
    with pytest.raises(TaskError, match="Expected a task name, got 'linewalk-rr'"):
        resolve_task("linewalk-rr")


def test_a_fourth_task_records_fits_evaluates_and_reports(
    linewalk: TaskSpec, tmp_path: Path
) -> None:
    pytest.importorskip("torch")
    pytest.importorskip("matplotlib")
    from demokit.datasets import open_dataset
    from demokit.recorder import RecordConfig, record
    from demokit.report import ReportConfig, report
    from demokit.training.sweep import SweepConfig, sweep

    dataset = tmp_path / "walks.h5"
    for skill, seed in ((0.4, 0), (1.0, 100)):
        config = RecordConfig(
            task="linewalk-rr", out=dataset, episodes=6, agent="scripted", skill=skill,
            seed=seed, progress=False,
        )  # fmt: skip
        record(config)
    with open_dataset(dataset) as reader:
        assert reader.task_id == linewalk.id and len(reader) == 12
        assert reader.load_episode(reader.episode_ids[0]).metadata.operator == "scripted:walker"

    settings = SweepConfig(
        dataset=dataset, qs=(1.0, 0.5), seeds=1, baseline="auto", baseline_steps=200,
        episodes=3, fit_options={"steps": 30}, workers=1, device="cpu",
        out=tmp_path / "sweep", progress=False,
    )  # fmt: skip
    result = sweep(settings)
    assert {r["method"] for r in result.rows} == {"quantilizer", "tileq"}
    assert all(r["episodes"] == 3 for r in result.rows)

    written = report(ReportConfig(results=result.json_path, out=tmp_path / "report"))
    summary = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert {m["method"] for m in summary["methods"]} == {"quantilizer", "tileq"}
    assert written is not None and (tmp_path / "report" / "summary.json").exists()
