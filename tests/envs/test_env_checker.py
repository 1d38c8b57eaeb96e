"""Each task passes gymnasium's own environment checker, with no warning its base lacks."""

from __future__ import annotations

import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

from demokit.envs import TASKS, TaskSpec, make_task

_MODULES = {None: None, "mujoco": "mujoco", "atari": "ale_py"}


def _checker_warnings(env: gym.Env) -> set[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    return {str(w.message) for w in caught}


@pytest.mark.parametrize("spec", TASKS, ids=lambda s: s.short_name)
def test_gymnasium_env_checker_passes(spec: TaskSpec) -> None:
    module = _MODULES[spec.extra]
    if module is not None:
        gym.register_envs(pytest.importorskip(module))
    env = make_task(spec.id)
    base = gym.make(spec.base_id)
    ours = _checker_warnings(env.unwrapped)
    theirs = _checker_warnings(base.unwrapped)
    assert ours <= theirs, f"warnings only the task raises: {ours - theirs}"
    env.close()
    base.close()
