"""Stepping overhead of the task wrappers against their base environments.

Each task is stepped with the same pre-drawn actions as its base env, in
alternating blocks of 100 steps after a reset, within one run, and the
overhead is the median of the per-block time ratios. Times are CPU time of
this process (``time.process_time``), which other work on a busy machine
disturbs far less than wall time. Two comparisons per task:

- ``raw``: the task class against the base env class, both without
  gymnasium's ``make`` wrappers;
- ``made``: ``gymnasium.make`` of the task against ``gymnasium.make`` of the
  base id (the base then has its ``TimeLimit``; the task keeps its own).

For the ``raw`` rows it also reports ``wrapper_only_us_per_step``: the task's
own work per step, timed with the base's step replaced by a stub, and that
as a share of the base's step (``wrapper_only_overhead``).

Targets: under 10% on Hopper and Pinball, under 25% on Mountain Car.

Usage: python benchmarks/bench_envs_overhead.py [--steps N]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

#: Steps per timed block, between resets (below every task's time limit).
BLOCK = 100


def time_block(env: gym.Env, actions: list[Any], seed: int) -> float:
    """CPU seconds per step over ``actions`` after a reset (the reset is not timed).

    Both envs of a pair get the same actions and seeds, so they follow the
    same trajectory and terminate at the same steps; both reset there (timed).
    Blocks are shorter than every time limit, so truncation never differs.
    """
    env.reset(seed=seed)
    step, reset = env.step, env.reset
    start = time.process_time()
    for action in actions:
        if step(action)[2]:
            reset()
    return (time.process_time() - start) / len(actions)


def compare(
    make_base: Callable[[], gym.Env],
    make_task: Callable[[], gym.Env],
    actions: list[Any],
    block: int,
) -> dict[str, float]:
    """Median per-step times over alternating blocks of ``block`` steps, and the overhead.

    ``overhead`` is the median over blocks of (task time / base time of the
    same block) - 1: each block pairs both envs on the same actions, back to
    back, so slow drifts of a busy machine cancel.
    """
    base, task = make_base(), make_task()
    blocks = [actions[i : i + block] for i in range(0, len(actions) - block + 1, block)]
    base_times, task_times = [], []
    for k, chunk in enumerate(blocks):
        # alternate the order so drift in machine load hits both alike
        if k % 2 == 0:
            base_times.append(time_block(base, chunk, k))
            task_times.append(time_block(task, chunk, k))
        else:
            task_times.append(time_block(task, chunk, k))
            base_times.append(time_block(base, chunk, k))
    base.close()
    task.close()
    b, t = float(np.median(base_times)), float(np.median(task_times))
    paired = np.asarray(task_times) / np.asarray(base_times)
    return {
        "base_us_per_step": round(b * 1e6, 3),
        "task_us_per_step": round(t * 1e6, 3),
        "overhead": round(float(np.median(paired)) - 1.0, 4),
        "overhead_of_medians": round(t / b - 1.0, 4),
        "blocks": len(blocks),
    }


def wrapper_only(task: Any, action: Any, steps: int = 20_000) -> float:
    """CPU microseconds per step that the task adds to its base's step.

    The base's ``step`` is replaced by a stub returning one stored result, so
    what is timed is the task's own work alone, free of the simulator's noise.
    """
    task.reset(seed=0)
    task.time_limit = 10**9  # never truncate (Hopper would average its whole history)
    obs, reward, _, _, info = task.base.step(action)

    def stub(_: Any) -> tuple[Any, ...]:
        return obs, reward, False, False, dict(info)

    task.base.step = stub
    start = time.process_time()
    for _ in range(steps):
        task.step(action)
    with_task = time.process_time() - start
    start = time.process_time()
    for _ in range(steps):
        stub(action)
    alone = time.process_time() - start
    task.close()
    return round((with_task - alone) / steps * 1e6, 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=40_000, help="Mountain Car steps per env (Hopper, Pinball: /8)"
    )
    args = parser.parse_args()

    import ale_py
    from gymnasium.envs.classic_control.mountain_car import MountainCarEnv
    from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

    import demokit.envs  # noqa: F401  (registers the tasks)
    from demokit.envs.hopper import HOPPER_ACTIONS, HopperRR
    from demokit.envs.mountaincar import MountainCarRR
    from demokit.envs.pinball import PLAY_KWARGS, TRAIN_KWARGS, VideoPinballRR

    gym.register_envs(ale_py)
    rng = np.random.default_rng(0)
    n = args.steps
    mc_actions = [int(a) for a in rng.integers(3, size=n)]
    hop_actions = [HOPPER_ACTIONS[i] for i in rng.integers(27, size=n // 8)]
    pin_actions = [int(a) for a in rng.integers(9, size=n // 8)]

    def atari(**kw: Any) -> Callable[[], gym.Env]:
        return lambda: ale_py.env.AtariEnv(
            game="video_pinball", obs_type="rgb", full_action_space=False, **kw
        )

    results: dict[str, Any] = {
        "mountaincar_raw": compare(MountainCarEnv, MountainCarRR, mc_actions, BLOCK),
        "mountaincar_made": compare(
            lambda: gym.make("MountainCar-v0"),
            lambda: gym.make("demokit/MountainCarRR-v0"),
            mc_actions,
            BLOCK,
        ),
        "hopper_raw": compare(HopperEnv, HopperRR, hop_actions, BLOCK),
        "hopper_made": compare(
            lambda: gym.make("Hopper-v5"),
            lambda: gym.make("demokit/HopperRR-v0"),
            hop_actions,
            BLOCK,
        ),
        "pinball_play_raw": compare(
            atari(**PLAY_KWARGS), lambda: VideoPinballRR(**PLAY_KWARGS), pin_actions, BLOCK
        ),
        "pinball_train_raw": compare(
            atari(**TRAIN_KWARGS), lambda: VideoPinballRR(**TRAIN_KWARGS), pin_actions, BLOCK
        ),
    }
    for key, make, action in (
        ("mountaincar_raw", MountainCarRR, 2),
        ("hopper_raw", HopperRR, HOPPER_ACTIONS[5]),
        ("pinball_play_raw", lambda: VideoPinballRR(**PLAY_KWARGS), 3),
    ):
        us = wrapper_only(make(), action)
        results[key]["wrapper_only_us_per_step"] = us
        results[key]["wrapper_only_overhead"] = round(us / results[key]["base_us_per_step"], 4)
    targets = {"mountaincar": 0.25, "hopper": 0.10, "pinball": 0.10}
    results["targets"] = targets
    results["all_within_targets"] = all(
        v["overhead"] < targets[k.split("_")[0]]
        for k, v in results.items()
        if isinstance(v, dict) and "overhead" in v
    )
    results["settings"] = {"steps": n, "block": BLOCK}
    results["machine"] = machine()
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
