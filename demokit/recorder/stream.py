"""Stream one episode from a task into the store, step by step.

:class:`EpisodeStream` is the piece both the keyboard session and the scripted
recorder share: it resets the task with the episode's seed, opens an episode
in the dataset writer, and for every step calls ``env.step``, then writes the
action, the observation, both rewards from ``info`` and the task's channels
(plus the recorder's own ``keys_held``) with a wall-clock timestamp. It knows
nothing of pygame.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from demokit.datasets.core.api import DatasetWriter, EpisodeInfo, EpisodeWriter
from demokit.datasets.core.schema import EpisodeMetadata
from demokit.views.keymaps import ActionChoice


class EpisodeStream:
    """Runs and stores episodes of one task, one at a time.

    Attributes:
        kept: Index rows of the episodes stored so far, in order.
        begun: Ids of every episode begun, in order (stored, discarded or open).
        discarded: How many episodes with steps were dropped.
        terminated: Whether the last step ended the episode by the task's own
            end condition (as opposed to a time-out).

    Args:
        env: The task's environment (from :func:`demokit.envs.make_task`).
        writer: The dataset writer episodes are streamed into.
        metadata: Episode metadata fields shared by every episode (task id and
            kwargs, reward version, operator, source, target fps, keymap,
            versions, extra). ``episode_id``, ``seed`` and ``start_time`` are
            filled per episode.
    """

    def __init__(self, env: Any, writer: DatasetWriter, metadata: Mapping[str, Any]) -> None:
        self.env = env
        self.writer = writer
        self.base_metadata = dict(metadata)
        self.episode: EpisodeWriter | None = None
        self.episode_id: str | None = None
        self.seed: int | None = None
        self.observation: Any = None
        self.info: dict[str, Any] = {}
        self.steps = 0
        self.proxy_return = 0.0
        self.true_return = 0.0
        self.done = False
        self.terminated = False
        self.kept: list[EpisodeInfo] = []
        self.begun: list[str] = []
        self.discarded = 0
        self._last_ts: float | None = None
        self._active_s = 0.0
        self._intervals = 0
        self._extra: dict[str, Any] = {}

    @property
    def active(self) -> bool:
        """True while an episode is open."""
        return self.episode is not None

    def begin(self, seed: int | None, extra: Mapping[str, Any] | None = None) -> Any:
        """Reset the task with ``seed`` and open a new episode; return the observation."""
        obs, info = self.env.reset(seed=seed)
        self.episode_id = self.writer.next_episode_id("ep")
        fields = dict(self.base_metadata)
        if extra:
            fields["extra"] = {**dict(fields.get("extra", {})), **dict(extra)}
        meta = EpisodeMetadata(
            episode_id=self.episode_id, seed=seed, start_time=time.time(), **fields
        )
        self._extra = dict(meta.extra)
        self.episode = self.writer.begin_episode(meta, obs)
        self.begun.append(self.episode_id)
        self.seed = seed
        self.observation, self.info = obs, info
        self.steps = 0
        self.proxy_return = self.true_return = 0.0
        self.done = False
        self.terminated = False
        self._last_ts = None
        self._active_s = 0.0
        self._intervals = 0
        return obs

    def step(self, choice: ActionChoice, channels: Mapping[str, Any] | None = None) -> bool:
        """Play one step and store it; return True when the episode has ended."""
        if self.episode is None or self.done:
            raise RuntimeError("EpisodeStream.step called without an open, running episode")
        obs, _, terminated, truncated, info = self.env.step(choice.env_action)
        ts = time.time()
        proxy = float(info["proxy_reward"])
        true = float(info["true_reward"])
        chans = info.get("channels", {})
        if channels:
            chans = {**chans, **channels}
        action = choice.env_action
        if isinstance(action, np.ndarray):
            action = action.astype(np.float32, copy=False)
        self.episode.step(
            action, obs, proxy, true, bool(terminated), bool(truncated), chans, timestamp=ts
        )
        if self._last_ts is not None:
            self._active_s += ts - self._last_ts
            self._intervals += 1
        self._last_ts = ts
        self.observation, self.info = obs, info
        self.steps += 1
        self.proxy_return += proxy
        self.true_return += true
        self.terminated = bool(terminated)
        self.done = bool(terminated or truncated)
        return self.done

    def mark_pause(self) -> None:
        """Exclude the time until the next step from the achieved frame rate."""
        self._last_ts = None

    @property
    def achieved_fps(self) -> float | None:
        """Steps per second of play, pauses excluded."""
        if self._intervals == 0 or self._active_s <= 0:
            return None
        return self._intervals / self._active_s

    def finish(
        self, status: str = "complete", extra: Mapping[str, Any] | None = None
    ) -> EpisodeInfo:
        """Close the open episode durably with ``status``; ``extra`` adds metadata details."""
        if self.episode is None:
            raise RuntimeError("EpisodeStream.finish called without an open episode")
        ep, self.episode = self.episode, None
        more: dict[str, Any] = {}
        if extra:
            more["extra"] = {**self._extra, **dict(extra)}
        info = ep.finish(
            status=status, end_time=time.time(), achieved_fps=self.achieved_fps, **more
        )
        self.kept.append(info)
        return info

    def discard(self) -> None:
        """Drop the open episode from the dataset (no-op when none is open).

        An episode with steps counts in :attr:`discarded`; one never played does not.
        """
        if self.episode is not None:
            ep, self.episode = self.episode, None
            ep.discard()
            if self.steps > 0:
                self.discarded += 1
