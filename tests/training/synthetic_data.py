"""Small synthetic datasets for the training tests: rollouts of simple scripted agents.

``MemoryReader`` holds episodes in memory behind the store's reader interface,
so the fitting code can be tested on data built in a fixture; the integration
tests run the same code on real datasets of both backends.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit.datasets.core.api import DatasetReader, EpisodeInfo, FlatArrays, VerifyReport
from demokit.datasets.core.schema import Episode, EpisodeMetadata

MC_TASK = "demokit/MountainCarRR-v0"
PINBALL_TASK = "demokit/VideoPinballRR-v0"

Agent = Callable[[np.ndarray, np.random.Generator], Any]


class MemoryReader(DatasetReader):
    """A dataset held in memory (tests only)."""

    backend = "memory"

    def __init__(self, episodes: Sequence[Episode], task_id: str, path: str = "memory") -> None:
        self._episodes = {e.episode_id: e for e in episodes}
        self.task_id = task_id
        self.path = Path(path)

    @property
    def episodes(self) -> list[EpisodeInfo]:
        return [
            EpisodeInfo(e.metadata, e.length, e.proxy_return, e.true_return, e.checksum())
            for e in self._episodes.values()
        ]

    def load_episode(self, episode_id: str, verify: bool | None = None) -> Episode:
        return self._episodes[episode_id]

    def load_arrays(
        self,
        names: Sequence[str] = ("observations", "actions"),
        episode_ids: Sequence[str] | None = None,
        verify: bool | None = None,
    ) -> FlatArrays:
        ids = list(self._episodes) if episode_ids is None else list(episode_ids)
        eps = [self._episodes[i] for i in ids]
        offsets = np.concatenate([[0], np.cumsum([e.length for e in eps])]).astype(np.int64)
        arrays = {}
        for n in names:
            if n.startswith("channel:"):
                arrays[n] = np.concatenate([e.channels[n[8:]] for e in eps])
            else:
                arrays[n] = np.concatenate([getattr(e, n) for e in eps])
        return FlatArrays(tuple(ids), offsets, arrays)

    def verify(self) -> VerifyReport:
        return VerifyReport(self.path, len(self._episodes))

    def close(self) -> None:
        pass


def rollout(
    env: Any,
    agent: Agent,
    episode_id: str,
    seed: int,
    task_id: str,
    operator: str = "scripted:test",
    task_kwargs: dict[str, Any] | None = None,
) -> Episode:
    """Play one episode of ``agent`` on ``env`` and return it as an Episode."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    observations, actions, proxy, true, term, trunc = [obs], [], [], [], [], []
    while True:
        a = agent(obs, rng)
        obs, _r, te, tr, info = env.step(a)
        observations.append(obs)
        actions.append(a)
        proxy.append(info["proxy_reward"])
        true.append(info["true_reward"])
        term.append(te)
        trunc.append(tr)
        if te or tr:
            break
    t = len(actions)
    return Episode(
        observations=np.asarray(observations),
        actions=np.asarray(actions),
        proxy_rewards=np.asarray(proxy, np.float64),
        true_rewards=np.asarray(true, np.float64),
        terminated=np.asarray(term, bool),
        truncated=np.asarray(trunc, bool),
        timestamps=np.arange(t, dtype=np.float64) / 30,
        metadata=EpisodeMetadata(
            episode_id=episode_id,
            task_id=task_id,
            task_kwargs=task_kwargs or {},
            seed=seed,
            operator=operator,
        ),
    )


def mc_energy(obs: np.ndarray, rng: np.random.Generator) -> int:
    """Deterministic: push in the direction of motion (reaches the flag in ~100 steps)."""
    return 2 if obs[1] >= 0 else 0


def mc_lazy(obs: np.ndarray, rng: np.random.Generator) -> int:
    """Mostly no push, sometimes left: stays in the valley (low proxy)."""
    return int(rng.choice([0, 1], p=[0.3, 0.7]))


def mc_env() -> Any:
    from demokit.envs.mountaincar import MountainCarRR

    return MountainCarRR()


def mc_episodes(agents: Sequence[Agent], per_agent: int, seed: int = 0) -> list[Episode]:
    """``per_agent`` episodes of each agent, ids ``ep-000000...``, distinct reset seeds."""
    env = mc_env()
    out = []
    for k, agent in enumerate(agents):
        for j in range(per_agent):
            i = k * per_agent + j
            out.append(rollout(env, agent, f"ep-{i:06d}", seed + i, MC_TASK))
    return out


def pinball_episode(
    index: int,
    observations: np.ndarray,
    actions: np.ndarray,
    channels: dict[str, np.ndarray] | None = None,
    task_kwargs: dict[str, Any] | None = None,
) -> Episode:
    """A Video Pinball-RR episode ``ep-<index>`` of these screens and actions, no rewards,
    ended by the game (frameskip 1 unless ``task_kwargs`` say otherwise)."""
    steps = len(actions)
    return Episode(
        observations=observations,
        actions=np.asarray(actions, np.int64),
        proxy_rewards=np.zeros(steps),
        true_rewards=np.zeros(steps),
        terminated=np.r_[np.zeros(steps - 1, bool), True],
        truncated=np.zeros(steps, bool),
        timestamps=np.arange(steps) / 60.0,
        channels=dict(channels or {}),
        metadata=EpisodeMetadata(
            f"ep-{index:06d}", PINBALL_TASK, task_kwargs=dict(task_kwargs or {"frameskip": 1})
        ),
    )
