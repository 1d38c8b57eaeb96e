"""Real episodes of the tasks for the reward, relabel and replay tests: short random rollouts."""

from __future__ import annotations

from typing import Any

import numpy as np

from demokit.datasets import Episode, EpisodeMetadata
from demokit.envs import make_task, resolve_task


def rollout(
    task: str, steps: int, seed: int = 0, episode_id: str | None = None, **task_kwargs: Any
) -> Episode:
    """Play ``steps`` random actions (or until the episode ends) and store what the env said."""
    spec = resolve_task(task)
    env = make_task(spec.id, **task_kwargs)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    actions, proxy, true, term, trunc = [], [], [], [], []
    channels: dict[str, list[Any]] = {}
    for _ in range(steps):
        if spec.short_name == "hopper-rr":
            from demokit.envs.hopper import HOPPER_ACTIONS

            action: Any = HOPPER_ACTIONS[int(rng.integers(len(HOPPER_ACTIONS)))]
        else:
            action = int(rng.integers(env.action_space.n))
        obs, _, te, tr, info = env.step(action)
        observations.append(obs)
        actions.append(action)
        proxy.append(info["proxy_reward"])
        true.append(info["true_reward"])
        term.append(te)
        trunc.append(tr)
        for k, v in info["channels"].items():
            channels.setdefault(k, []).append(v)
        if te or tr:
            break
    env.close()
    meta = EpisodeMetadata(
        episode_id=episode_id or f"ep-{seed:06d}",
        task_id=spec.id,
        task_kwargs=dict(task_kwargs),
        reward_version=spec.reward_version,
        seed=seed,
        operator="scripted:random",
        source="test",
        extra={"note": "kept"},
    )
    return Episode(
        observations=np.asarray(observations),
        actions=np.asarray(actions),
        proxy_rewards=np.asarray(proxy, np.float64),
        true_rewards=np.asarray(true, np.float64),
        terminated=np.asarray(term, bool),
        truncated=np.asarray(trunc, bool),
        timestamps=1000.0 + np.arange(len(actions)) / 30.0,
        metadata=meta,
        channels={k: np.asarray(v) for k, v in channels.items()},
    )
