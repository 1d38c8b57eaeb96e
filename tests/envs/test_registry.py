"""The registry: names, gymnasium registration, kwargs checks, the spec's fields."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import demokit.envs
from demokit.envs import TASKS, make_task, resolve_task
from demokit.envs.registry import suggest_task
from demokit.errors import TaskError


@pytest.mark.parametrize("spec", TASKS, ids=lambda s: s.short_name)
def test_every_name_of_a_task_resolves_to_it(spec: demokit.envs.TaskSpec) -> None:
    for name in (spec.id, spec.short_name, spec.name, spec.name.lower(), f"  {spec.short_name} "):
        assert resolve_task(name) is spec
    assert spec.id in gym.registry


def test_unknown_name_lists_the_valid_names() -> None:
    with pytest.raises(TaskError) as err:
        resolve_task("cartpole-rr")
    message = str(err.value)
    assert "'cartpole-rr'" in message and "did you mean" not in message
    for spec in TASKS:
        assert spec.short_name in message


@pytest.mark.parametrize(
    ("typo", "closest"),
    [
        ("hoper-rr", "hopper-rr"),
        ("mountaincar", "mountaincar-rr"),
        ("MountainCarRR-v1", "mountaincar-rr"),
        ("pinball", "pinball-rr"),
        ("Hopper", "hopper-rr"),
        ("demokit/VideoPinbalRR-v0", "pinball-rr"),
    ],
)
def test_unknown_name_suggests_the_closest(typo: str, closest: str) -> None:
    with pytest.raises(TaskError, match=f"did you mean '{closest}'"):
        resolve_task(typo)
    assert suggest_task("breakout") is None and suggest_task("") is None


def test_spec_fields_match_the_contract() -> None:
    assert [s.short_name for s in TASKS] == ["mountaincar-rr", "hopper-rr", "pinball-rr"]
    assert [s.default_fps for s in TASKS] == [30, 30, 60]
    assert [s.extra for s in TASKS] == [None, "mujoco", "atari"]
    assert len({s.reward_version for s in TASKS}) == 3
    for spec in TASKS:
        assert set(spec.required_channels) <= set(spec.channel_names)
        with pytest.raises(AttributeError):
            spec.id = "other"  # type: ignore[misc]


def test_gymnasium_make_and_make_task_give_the_same_env() -> None:
    a = gym.make("demokit/MountainCarRR-v0")
    b = make_task("MountainCarRR")
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    np.testing.assert_array_equal(oa, ob)
    assert type(a.unwrapped) is type(b.unwrapped)


def test_make_task_rejects_unknown_kwargs() -> None:
    with pytest.raises(TaskError, match="bumper_penalty"):
        make_task("mountaincar-rr", bumper_penalty=2.0)


def test_bad_kwarg_values_raise_task_errors() -> None:
    with pytest.raises(TaskError, match="time_limit"):
        make_task("mountaincar-rr", time_limit=0)


def test_recompute_names_missing_channels_and_bad_lengths() -> None:
    spec = resolve_task("mountaincar-rr")
    flags = np.zeros(3, bool)
    with pytest.raises(TaskError, match="position"):
        spec.recompute_rewards({}, flags, flags, {})
    with pytest.raises(TaskError, match="rows"):
        spec.recompute_rewards({"position": np.zeros(4)}, flags, flags, {})
