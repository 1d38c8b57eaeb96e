"""Replay check: re-simulate episodes from their seed and actions, find where they diverge.

An episode is replayed by making its task with the episode's own keyword
arguments (frameskip and sticky-action probability for Video Pinball-RR),
resetting it with the episode's seed and sending the stored actions one by
one. The first step whose observation, proxy or true reward, or end flags
differ from the stored ones is reported. Observations that are floats agree
within :data:`OBS_RTOL`/:data:`OBS_ATOL` (the same simulator on another
machine may round differently); integer observations (frames) and end flags
must be equal; rewards agree as in the reward check.

What can be replayed: episodes with a seed, of a demokit task, recorded by
demokit (the recorder resets each episode with its own seed, so even sticky
actions, drawn by the emulator's seeded generator, repeat). What cannot:
episodes without a seed (the Atari Grand Challenge import, most foreign
data); they are counted in a note, not reported as problems.

Episodes are spread over worker processes (:mod:`demokit._processes`); each
worker opens the dataset itself, so only episode ids and findings cross
process boundaries.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._processes import available_cpus, die_with_parent, worker_context
from demokit._text import counted
from demokit.datasets import open_dataset
from demokit.datasets.core._specs import build_episode
from demokit.datasets.core.api import DatasetReader, EpisodeInfo, Problem
from demokit.datasets.core.schema import REWARD_ATOL, REWARD_RTOL, Episode
from demokit.envs import TASKS, make_task
from demokit.errors import DemokitError

#: Float observations agree within ``atol + rtol * |stored|``.
OBS_RTOL = 1e-5
OBS_ATOL = 1e-6
#: Episodes a worker is handed at a time, at most.
CHUNK_EPISODES = 64

_ENVS: dict[str, Any] = {}


def replayable(info: EpisodeInfo, task_ids: Sequence[str]) -> str | None:
    """Why an episode cannot be replayed, or ``None`` when it can."""
    m = info.metadata
    if m.task_id not in task_ids:
        return f"task {m.task_id!r} is not a demokit task"
    if m.seed is None:
        return "no seed (imported data)"
    return None


def replay_episodes(
    reader: DatasetReader,
    infos: Sequence[EpisodeInfo] | None = None,
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Problem], list[str]]:
    """Replay episodes of an open dataset; return ``(problems, notes)``.

    Args:
        reader: The open dataset (workers open its path again).
        infos: The episodes to replay (default: all); those that cannot be replayed
            are counted in a note.
        workers: Processes (default: the CPUs available; 1 replays in this process).
        progress: Called with (episodes done, episodes to replay).
    """

    infos = list(reader.episodes if infos is None else infos)
    ids = [s.id for s in TASKS]
    todo: list[EpisodeInfo] = []
    skipped: dict[str, int] = {}
    for info in infos:
        why = replayable(info, ids)
        if why is None:
            todo.append(info)
        else:
            skipped[why] = skipped.get(why, 0) + 1
    notes = [f"not replayed: {counted(n, 'episode')}, {why}" for why, n in sorted(skipped.items())]
    n_workers = max(1, min(int(workers or available_cpus()), len(todo)))
    size = max(1, min(CHUNK_EPISODES, -(-len(todo) // (4 * n_workers))))
    chunks = [[i.episode_id for i in todo[k : k + size]] for k in range(0, len(todo), size)]
    problems: list[Problem] = []
    done = 0
    if progress:
        progress(0, len(todo))
    if n_workers == 1:
        try:
            for chunk in chunks:
                problems += _replay_ids(reader, chunk)
                done += len(chunk)
                if progress:
                    progress(done, len(todo))
        finally:
            close_envs()
        return problems, notes
    ctx = worker_context(("demokit.datasets.tools.replay_check",))
    pool = ctx.Pool(n_workers, initializer=die_with_parent)
    try:
        jobs = [(str(reader.path), chunk) for chunk in chunks]
        for n, found in pool.imap_unordered(_replay_job, jobs):
            problems += [Problem(**p) for p in found]
            done += n
            if progress:
                progress(done, len(todo))
        pool.close()
    finally:
        pool.terminate()
        pool.join()
    order = {i.episode_id: k for k, i in enumerate(todo)}
    problems.sort(key=lambda p: order.get(p.episode_id or "", -1))
    return problems, notes


def _replay_job(job: tuple[str, list[str]]) -> tuple[int, list[dict[str, Any]]]:
    """Worker side: replay some episodes of the dataset at ``path``."""

    path, ids = job
    with open_dataset(Path(path)) as reader:
        found = _replay_ids(reader, ids)
    return len(ids), [
        {"kind": p.kind, "message": p.message, "episode_id": p.episode_id, "location": p.location}
        for p in found
    ]


def _episodes(reader: DatasetReader, ids: Sequence[str]) -> Iterator[Episode | DemokitError]:
    """The episodes, read with one read per array where the backend has one layout (hdf5)."""

    layout = getattr(reader, "layout", None)
    if layout is not None:
        try:
            flat = reader.load_arrays(list(layout.specs), ids, verify=False)
        except DemokitError:
            pass  # find the episode that fails, one by one
        else:
            by_id = {i.episode_id: i for i in reader.episodes}
            for k, eid in enumerate(ids):
                sl, osl = flat.step_slice(k), flat.obs_slice(k)
                arrays = {n: flat[n][osl if n == "observations" else sl] for n in layout.specs}
                yield build_episode(by_id[eid].metadata, arrays, layout)
            return
    for eid in ids:
        try:
            yield reader.load_episode(eid, verify=False)
        except DemokitError as exc:
            yield exc


def _replay_ids(reader: DatasetReader, ids: Sequence[str]) -> list[Problem]:
    out = []
    by_id = {i.episode_id: i for i in reader.episodes}
    for eid, episode in zip(ids, _episodes(reader, ids), strict=True):
        try:
            if isinstance(episode, DemokitError):
                raise episode
            message = replay_episode(episode)
        except DemokitError as exc:
            message = f"cannot replay: {exc}"
        if message is not None:
            out.append(Problem("replay", message, eid, by_id[eid].location))
    return out


def close_envs() -> None:
    """Close the environments this process kept for replays."""
    while _ENVS:
        _, env = _ENVS.popitem()
        env.close()


def _env(task_id: str, task_kwargs: dict[str, Any]) -> Any:
    """One environment per task and keyword arguments, kept for the worker's life."""

    key = json.dumps([task_id, task_kwargs], sort_keys=True, default=str)
    env = _ENVS.get(key)
    if env is None:
        env = make_task(task_id, **task_kwargs).unwrapped  # no checker wrappers: speed
        _ENVS[key] = env
    return env


def replay_episode(episode: Episode) -> str | None:
    """Replay one episode; ``None`` when it repeats, else where and how it diverges."""
    t_max = episode.length
    stored_obs = episode.observations
    sim_obs = np.empty_like(stored_obs)
    proxy = np.zeros(t_max)
    true = np.zeros(t_max)
    term = np.zeros(t_max, bool)
    trunc = np.zeros(t_max, bool)
    m = episode.metadata
    env = _env(m.task_id, dict(m.task_kwargs))
    obs, _ = env.reset(seed=m.seed)
    if np.shape(obs) != stored_obs.shape[1:]:
        return (
            f"replay gives observations of shape {np.shape(obs)}, stored "
            f"{stored_obs.shape[1:]}; the episode was not recorded with this task"
        )
    sim_obs[0] = obs
    step = env.step
    n = 0
    for action in episode.actions.tolist() if episode.actions.ndim == 1 else episode.actions:
        obs, _, te, tr, info = step(action)
        sim_obs[n + 1] = obs
        proxy[n] = info["proxy_reward"]
        true[n] = info["true_reward"]
        term[n] = te
        trunc[n] = tr
        n += 1
        if te or tr:
            break
    # Observation k is after step k - 1: compare step by step, reset observation first.
    if np.issubdtype(stored_obs.dtype, np.floating):
        same_obs = np.isclose(sim_obs[: n + 1], stored_obs[: n + 1], OBS_RTOL, OBS_ATOL)
    else:
        same_obs = sim_obs[: n + 1] == stored_obs[: n + 1]
    obs_ok = same_obs.reshape(n + 1, -1).all(axis=1)
    if not obs_ok[0]:
        return "replay diverges at the reset observation: the seed does not give it"
    steps = np.arange(n)
    checks = {
        "observation": ~obs_ok[1:],
        "proxy reward": ~np.isclose(proxy[:n], episode.proxy_rewards[:n], REWARD_RTOL, REWARD_ATOL),
        "true reward": ~np.isclose(true[:n], episode.true_rewards[:n], REWARD_RTOL, REWARD_ATOL),
        "terminated": term[:n] != episode.terminated[:n],
        "truncated": trunc[:n] != episode.truncated[:n],
    }
    first = {name: int(steps[bad][0]) for name, bad in checks.items() if bad.any()}
    if first:
        t = min(first.values())
        what = [name for name, s in first.items() if s == t]
        detail = []
        if "observation" in what:
            diff = np.abs(sim_obs[t + 1].astype(np.float64) - stored_obs[t + 1].astype(np.float64))
            detail.append(f"observation differs by up to {diff.max():.6g}")
        if "proxy reward" in what:
            detail.append(f"proxy stored {episode.proxy_rewards[t]:.10g}, replayed {proxy[t]:.10g}")
        if "true reward" in what:
            detail.append(f"true stored {episode.true_rewards[t]:.10g}, replayed {true[t]:.10g}")
        for flag in ("terminated", "truncated"):
            if flag in what:
                stored = bool(getattr(episode, flag)[t])
                detail.append(f"{flag} stored {stored}, replayed {not stored}")
        return f"replay diverges at step {t}: " + "; ".join(detail)
    if n < t_max:
        return f"replay ends after {n} steps, the episode stores {t_max}"
    return None


__all__ = ["close_envs", "replay_episode", "replay_episodes", "replayable"]
