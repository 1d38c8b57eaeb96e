"""What short episodes cost the store: per episode, at close, and beside Minari on Hopper.

Four measurements, in one run:

- ``short``: ``--episodes`` episodes of 20 steps (11-float observations, 3-float
  actions, one channel) streamed through ``begin_episode``/``step``/``finish``
  into each backend; ms per episode while the writer is open, seconds to close
  it (the hdf5 merge included) and ms per episode in all.
- ``merge``: the hdf5 merge of ``--merge-episodes`` such episodes (closing the
  writer that streamed them) into files that already hold 1/4, 1 and 4 times
  ``--episodes`` episodes, ``--rounds`` times each, alternating; the median ms per
  merged episode for each, and the ratios to the smallest (1.0: the merge does not
  grow with the file). The files grow by the episodes merged in earlier rounds.
  ``undo_kb``: what each merge saved in its undo file (the original bytes of the
  pages it changed before the file's old end).
- ``hopper``: ``--hopper-episodes`` random-action episodes of gymnasium's
  Hopper-v5 (about 22 steps each) in alternating rounds: the bare env loop, the
  loop writing to demokit (mcap, hdf5), the loop under Minari's
  ``DataCollector`` with ``create_dataset`` at the end (``minari_collector``,
  Minari's way to collect), and the loop keeping each episode in lists for
  ``create_dataset_from_buffers`` (``minari_buffers``, its fastest way to write).
  ``ratio`` is the bare loop's time over each one's (1.0: writing costs
  nothing); ``vs_minari_*`` is a backend's ratio over that Minari way's (the
  target: at least 2 against the collector), from the medians, and
  ``vs_minari_collector_by_round`` the same for each round on its own.

- ``phases``: timers around ``begin_episode``, each ``step``, ``finish`` and
  ``close``, ms per episode (medians of ``--rounds`` rounds of
  ``--phase-episodes`` episodes), for Hopper episodes inside the env loop and
  for the 20-step episodes alone: where a writer's time goes. It uses only the
  public API, so it also times an older checkout (put it first on ``PYTHONPATH``).

The load average is printed with the results: times vary across machines and
with other load, the ratios less. Needs the ``mujoco`` and ``minari`` extras
for the Hopper part, and jax for ``DataCollector`` (the dev extra has them; the part is
skipped, and says so, without them).

Run: ``python benchmarks/bench_store_episodes.py [--episodes 3000] [--hopper-episodes 300]
[--cases short,merge,hopper,phases]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

TASK = "demokit/bench-v0"
STEPS = 20


def write_short(path: Path, backend: str, first: int, count: int) -> tuple[float, float]:
    """Stream ``count`` 20-step episodes; returns (seconds while open, seconds to close)."""
    from demokit.datasets import EpisodeMetadata, open_writer

    rng = np.random.default_rng(first)
    obs = rng.normal(size=(STEPS + 1, 11))
    act = rng.uniform(-1, 1, (STEPS, 3))
    w = open_writer(path, TASK, backend=backend)
    t0 = time.perf_counter()
    for e in range(first, first + count):
        ep = w.begin_episode(EpisodeMetadata(f"ep-{e:06d}", TASK), obs[0])
        for t in range(STEPS):
            ep.step(act[t], obs[t + 1], 1.0, 0.5, False, t == STEPS - 1, channels={"x": float(t)})
        ep.finish()
    t1 = time.perf_counter()
    w.close()
    return t1 - t0, time.perf_counter() - t1


def short_case(tmp: Path, episodes: int) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for backend in ("mcap", "hdf5"):
        path = tmp / ("short.h5" if backend == "hdf5" else "short")
        open_s, close_s = write_short(path, backend, 0, episodes)
        out[backend] = {
            "episodes": episodes,
            "ms_per_episode_open": round(1e3 * open_s / episodes, 3),
            "close_s": round(close_s, 3),
            "ms_per_episode_in_all": round(1e3 * (open_s + close_s) / episodes, 3),
        }
    return out


def merge_case(tmp: Path, base: int, merged: int, rounds: int) -> dict[str, Any]:
    """Merges of ``merged`` episodes into files of 1, 4 and 16 times ``base``, alternating."""
    from demokit.datasets import _hdf5undo

    paths = {scale: tmp / f"merge-{scale}.h5" for scale in (1, 4, 16)}
    for scale, path in paths.items():
        write_short(path, "hdf5", 0, base * scale)
    times: dict[int, list[float]] = {scale: [] for scale in paths}
    undo_kb: dict[int, list[int]] = {scale: [] for scale in paths}
    commit = _hdf5undo.PagedFile.commit
    first = base * 16
    for _ in range(rounds):
        for scale, path in paths.items():
            saved = undo_kb[scale]

            def measured(self: Any, undo: Any, folder: Path, saved: list[int] = saved) -> None:
                saved.append(sum(len(b) for b in self.original.values()) // 1024)
                commit(self, undo, folder)

            _hdf5undo.PagedFile.commit = measured  # type: ignore[method-assign]
            try:
                _, close_s = write_short(path, "hdf5", first, merged)
            finally:
                _hdf5undo.PagedFile.commit = commit  # type: ignore[method-assign]
            times[scale].append(close_s)
            first += merged
    out: dict[str, Any] = {}
    for scale, path in paths.items():
        out[f"file_of_{base * scale}_episodes"] = {
            "file_mb": round(path.stat().st_size / 1e6, 2),
            "ms_per_merged_episode": round(1e3 * statistics.median(times[scale]) / merged, 3),
            "undo_kb": undo_kb[scale],
        }
    small, big, bigger = (v["ms_per_merged_episode"] for v in out.values())
    out["growth_4x_file"] = round(big / small, 2) if small else None
    out["growth_16x_file"] = round(bigger / small, 2) if small else None
    return out


def hopper_case(tmp: Path, episodes: int, rounds: int) -> dict[str, Any]:
    try:
        import gymnasium as gym
        import jax  # noqa: F401 (Minari's DataCollector needs it)
        import minari  # noqa: F401

        gym.make("Hopper-v5").close()
    except Exception as exc:  # the mujoco or minari extra is missing
        return {"skipped": f"{type(exc).__name__}: {exc}"}
    from demokit.datasets import EpisodeMetadata, open_writer

    def loop(env: Any, seed: int, writer: Any = None) -> int:
        steps = 0
        env.action_space.seed(seed)
        for k in range(episodes):
            obs, _ = env.reset(seed=seed + k)
            ep = None
            if writer is not None:
                meta = EpisodeMetadata(f"ep-{k:06d}", TASK, seed=seed + k)
                ep = writer.begin_episode(meta, obs)
            while True:
                action = env.action_space.sample()
                obs, reward, terminated, truncated, _ = env.step(action)
                steps += 1
                if ep is not None:
                    ep.step(action, obs, float(reward), float(reward), terminated, truncated)
                if terminated or truncated:
                    break
            if ep is not None:
                ep.finish()
        return steps

    def bare(env: Any, k: int) -> int:
        return loop(env, 0)

    def demokit(backend: str, env: Any, k: int) -> int:
        path = tmp / (f"hopper-{k}.h5" if backend == "hdf5" else f"hopper-{k}")
        with open_writer(path, TASK, backend=backend) as w:
            return loop(env, 0, w)

    def minari_collector(env: Any, k: int) -> int:
        """The loop under Minari's ``DataCollector``, then ``create_dataset``."""
        from minari import DataCollector

        os.environ["MINARI_DATASETS_PATH"] = str(tmp / f"minari-collector-{k}")
        collector = DataCollector(env)
        steps = loop(collector, 0)
        collector.create_dataset(
            dataset_id=f"bench/hopper-{k}-v0",
            eval_env=env.spec,
            algorithm_name="random",
            description="random actions",
        )
        return steps

    def minari_buffers(env: Any, k: int) -> int:
        """The loop keeping each episode in lists, then Minari writing them all."""
        from minari import create_dataset_from_buffers
        from minari.data_collector import EpisodeBuffer

        os.environ["MINARI_DATASETS_PATH"] = str(tmp / f"minari-buffers-{k}")
        buffers = []
        steps = 0
        env.action_space.seed(0)
        for e in range(episodes):
            obs, _ = env.reset(seed=e)
            observations, actions, rewards, terms, truncs = [obs], [], [], [], []
            while True:
                action = env.action_space.sample()
                obs, reward, terminated, truncated, _ = env.step(action)
                steps += 1
                observations.append(obs)
                actions.append(action)
                rewards.append(reward)
                terms.append(terminated)
                truncs.append(truncated)
                if terminated or truncated:
                    break
            buffers.append(
                EpisodeBuffer(
                    seed=e,
                    observations=np.asarray(observations),
                    actions=np.asarray(actions),
                    rewards=np.asarray(rewards, np.float64),
                    terminations=np.asarray(terms, bool),
                    truncations=np.asarray(truncs, bool),
                    infos={},
                )
            )
        create_dataset_from_buffers(
            f"bench/hopper-{k}-v0",
            buffers,
            env=env.spec,
            eval_env=env.spec,
            algorithm_name="random",
            description="random actions",
        )
        return steps

    names = ("bare", "mcap", "hdf5", "minari_collector", "minari_buffers")
    times: dict[str, list[float]] = {name: [] for name in names}
    steps = 0
    env = gym.make("Hopper-v5")  # made once: its start-up is no part of writing
    try:
        for k in range(rounds):
            for name in times:
                t = time.perf_counter()
                if name == "bare":
                    steps = bare(env, k)
                elif name == "minari_collector":
                    minari_collector(env, k)
                elif name == "minari_buffers":
                    minari_buffers(env, k)
                else:
                    demokit(name, env, k)
                times[name].append(time.perf_counter() - t)
    finally:
        env.close()
    median = {name: statistics.median(v) for name, v in times.items()}
    out: dict[str, Any] = {
        "episodes": episodes,
        "steps_per_episode": round(steps / episodes, 1),
        "rounds": rounds,
    }
    for name, t in median.items():
        out[name] = {"s": round(t, 3), "ratio": round(median["bare"] / t, 3)}
    for name in ("mcap", "hdf5"):
        for other in ("minari_collector", "minari_buffers"):
            vs = out[name]["ratio"] / out[other]["ratio"]
            out[name][f"vs_{other}"] = round(vs, 2)
        # Round by round (the two ran a few seconds apart): how much the median hides.
        paired = [m / t for m, t in zip(times["minari_collector"], times[name], strict=True)]
        out[name]["vs_minari_collector_by_round"] = [round(v, 2) for v in paired]
    return out


def phases_case(tmp: Path, episodes: int, rounds: int) -> dict[str, Any]:
    """Where a writer's time goes: timers around each phase, in a Hopper loop and alone.

    ``hopper``: ``episodes`` random-action Hopper-v5 episodes per round into each
    backend (a new dataset a round), ms per episode spent in ``begin_episode``,
    in ``step`` (all steps; ``step_us``: per step), in ``finish`` and in ``close``
    (the hdf5 merge), medians of the rounds. ``alone``: the same for 20-step
    episodes written with no env in between (the short case's episodes).
    """
    from demokit.datasets import EpisodeMetadata, open_writer

    clock = time.perf_counter

    def timed(backend: str, path: Path, make: Any) -> dict[str, float]:
        spent = dict.fromkeys(("begin", "step", "finish", "close"), 0.0)
        steps = 0
        w = open_writer(path, TASK, backend=backend)
        for k, (obs0, rollout) in enumerate(make()):
            t = clock()
            ep = w.begin_episode(EpisodeMetadata(f"ep-{k:06d}", TASK, seed=k), obs0)
            spent["begin"] += clock() - t
            for args in rollout:
                t = clock()
                ep.step(*args)
                spent["step"] += clock() - t
                steps += 1
            t = clock()
            ep.finish()
            spent["finish"] += clock() - t
        t = clock()
        w.close()
        spent["close"] += clock() - t
        out = {name: 1e3 * v / episodes for name, v in spent.items()}
        out["step_us"] = 1e6 * spent["step"] / max(1, steps)
        return out

    def short_episodes() -> Any:
        rng = np.random.default_rng(0)
        obs = rng.normal(size=(STEPS + 1, 11))
        act = rng.uniform(-1, 1, (STEPS, 3))
        for _ in range(episodes):
            yield (
                obs[0],
                ((act[t], obs[t + 1], 1.0, 0.5, False, t == STEPS - 1) for t in range(STEPS)),
            )

    def hopper_episodes(env: Any) -> Any:
        env.action_space.seed(0)
        for k in range(episodes):
            obs, _ = env.reset(seed=k)

            def rollout() -> Any:
                while True:
                    action = env.action_space.sample()
                    obs, reward, terminated, truncated, _ = env.step(action)
                    yield action, obs, float(reward), float(reward), terminated, truncated
                    if terminated or truncated:
                        return

            yield obs, rollout()

    runs: dict[str, dict[str, list[dict[str, float]]]] = {"alone": {}, "hopper": {}}
    env = None
    try:
        import gymnasium as gym

        env = gym.make("Hopper-v5")
    except Exception as exc:  # the mujoco extra is missing
        runs.pop("hopper")
        skipped = f"{type(exc).__name__}: {exc}"
    for k in range(rounds):
        for backend in ("mcap", "hdf5"):
            for where in runs:
                path = tmp / f"phases-{where}-{k}{'.h5' if backend == 'hdf5' else ''}"
                make = short_episodes if where == "alone" else lambda: hopper_episodes(env)
                runs[where].setdefault(backend, []).append(timed(backend, path, make))
    if env is not None:
        env.close()
    out: dict[str, Any] = {"episodes": episodes, "rounds": rounds}
    for where, by_backend in runs.items():
        out[where] = {
            backend: {
                name: round(statistics.median(r[name] for r in rs), 3 if name != "step_us" else 1)
                for name in rs[0]
            }
            for backend, rs in by_backend.items()
        }
        for backend in out[where].values():
            phases = ("begin", "step", "finish", "close")
            backend["in_all"] = round(sum(backend[name] for name in phases), 3)
    if "hopper" not in runs:
        out["hopper"] = {"skipped": skipped}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3000, help="episodes of the short case")
    parser.add_argument("--merge-episodes", type=int, default=300, help="episodes merged")
    parser.add_argument("--hopper-episodes", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3, help="alternating Hopper and merge rounds")
    parser.add_argument("--phase-episodes", type=int, default=200, help="episodes a phases round")
    parser.add_argument(
        "--cases",
        default="short,merge,hopper,phases",
        help="which measurements, comma-separated (default: all four)",
    )
    args = parser.parse_args()
    cases = set(args.cases.split(","))
    unknown = cases - {"short", "merge", "hopper", "phases"}
    if unknown:
        parser.error(f"unknown case(s) {sorted(unknown)}; choose from short, merge, hopper, phases")
    load_before = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-episodes-"))
    try:
        results: dict[str, Any] = {"benchmark": "store_episodes", "cpu_count": os.cpu_count()}
        if "short" in cases:
            results["short"] = short_case(tmp, args.episodes)
        if "merge" in cases:
            results["merge"] = merge_case(tmp, args.episodes // 4, args.merge_episodes, args.rounds)
        if "hopper" in cases:
            results["hopper"] = hopper_case(tmp, args.hopper_episodes, args.rounds)
        if "phases" in cases:
            results["phases"] = phases_case(tmp, args.phase_episodes, args.rounds)
        results["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
