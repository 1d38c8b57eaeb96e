"""Replay check throughput on Mountain Car-RR against the bare environment loop.

Writes a dataset of random-action Mountain Car-RR episodes (200 steps each,
truncated), then in one run:

- ``bare``: steps per second of the task env (no checker wrappers) stepped
  with random actions in this process: the most one process could replay;
- ``replay``: steps per second of :func:`demokit.datasets.tools.replay_check.replay_episodes`
  over the whole dataset with ``--workers`` processes, wall time, including
  starting the workers, reading the episodes and comparing every step.

``ratio`` is replay / bare (above 1 means the workers beat one bare loop).
The target is replay >= 5,000 steps/s. Wall times vary with the machine and
its load; the load average is printed.

Usage: python benchmarks/bench_verify_replay.py [--episodes N] [--workers W]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

TASK = "demokit/MountainCarRR-v0"


def make_dataset(path: Path, episodes: int) -> int:
    """Random-action episodes as the recorder stores them; returns the number of steps."""
    from demokit.datasets import Episode, EpisodeMetadata, open_writer
    from demokit.envs import make_task

    env = make_task(TASK).unwrapped
    rng = np.random.default_rng(0)
    steps = 0
    with open_writer(path, TASK) as writer:
        for k in range(episodes):
            obs, _ = env.reset(seed=k)
            rows = [obs]
            acts, proxy, true, term, trunc, pos = [], [], [], [], [], []
            done = False
            while not done:
                a = int(rng.integers(3))
                obs, _, te, tr, info = env.step(a)
                rows.append(obs)
                acts.append(a)
                proxy.append(info["proxy_reward"])
                true.append(info["true_reward"])
                term.append(te)
                trunc.append(tr)
                pos.append(info["channels"]["position"])
                done = te or tr
            t = len(acts)
            writer.add_episode(
                Episode(
                    observations=np.asarray(rows),
                    actions=np.asarray(acts),
                    proxy_rewards=np.asarray(proxy),
                    true_rewards=np.asarray(true),
                    terminated=np.asarray(term),
                    truncated=np.asarray(trunc),
                    timestamps=np.arange(t, dtype=np.float64),
                    metadata=EpisodeMetadata(
                        f"ep-{k:06d}", TASK, reward_version="mountaincar-rr/1", seed=k
                    ),
                    channels={"position": np.asarray(pos)},
                )
            )
            steps += t
    return steps


def bare_steps_per_s(steps: int) -> float:
    """The task env stepped with random actions, in this process."""
    from demokit.envs import make_task

    env = make_task(TASK).unwrapped
    actions = np.random.default_rng(1).integers(0, 3, steps).tolist()
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        _, _, te, tr, _ = env.step(a)
        if te or tr:
            env.reset(seed=0)
    return steps / (time.perf_counter() - start)


def main() -> None:
    from demokit._processes import available_cpus

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=400)
    parser.add_argument("--workers", type=int, default=available_cpus())
    args = parser.parse_args()
    from demokit.datasets import open_dataset
    from demokit.datasets.tools.replay_check import replay_episodes

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "mc.h5"
        steps = make_dataset(path, args.episodes)
        bare = bare_steps_per_s(min(steps, 40_000))
        with open_dataset(path) as reader:
            start = time.perf_counter()
            problems, _ = replay_episodes(reader, workers=args.workers)
            wall = time.perf_counter() - start
    if problems:
        raise SystemExit(f"replay found problems: {problems[:3]}")
    print(
        json.dumps(
            {
                "episodes": args.episodes,
                "steps": steps,
                "workers": args.workers,
                "replay_seconds": round(wall, 3),
                "replay_steps_per_s": round(steps / wall),
                "bare_steps_per_s_one_process": round(bare),
                "ratio": round(steps / wall / bare, 3),
                "target_steps_per_s": 5000,
                "load_average": [round(x, 2) for x in os.getloadavg()],
                "machine": machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
