"""The robust-reward tasks: Mountain Car-RR, Hopper-RR and Video Pinball-RR.

Importing this package registers the tasks with gymnasium:

>>> import gymnasium as gym
>>> import demokit.envs
>>> "demokit/MountainCarRR-v0" in gym.registry
True

Every step's ``info`` carries ``proxy_reward`` (also the env's ``reward``),
``true_reward``, ``implicit_reward`` and ``channels``, the raw per-step values
the rewards are recomputed from (:meth:`TaskSpec.recompute_rewards`).
"""

from __future__ import annotations

from demokit.envs.play import PlayProfile
from demokit.envs.registry import (
    HOPPER,
    MOUNTAINCAR,
    PINBALL,
    TASKS,
    TaskSpec,
    add_task,
    all_tasks,
    make_task,
    register_tasks,
    remove_task,
    resolve_task,
    task_names,
    task_spaces,
)

register_tasks()

__all__ = [
    "HOPPER",
    "MOUNTAINCAR",
    "PINBALL",
    "TASKS",
    "PlayProfile",
    "TaskSpec",
    "add_task",
    "all_tasks",
    "make_task",
    "register_tasks",
    "remove_task",
    "resolve_task",
    "task_names",
    "task_spaces",
]
