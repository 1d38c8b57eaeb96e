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
  Hopper-v5 (about 23 steps each), collected seven ways: the bare env loop
  (``bare``), the loop writing to demokit (``mcap``, ``hdf5``, and
  ``mcap_twin``, a second mcap writer the same in every way, whose distance
  from ``mcap`` is the comparison's own noise within a run), the loop
  writing with :class:`FloorWriter` (``floor``: the least any writer of one
  file per episode does, as mcap does, with nothing checked and nothing
  fsynced), the loop under Minari's ``DataCollector`` with
  ``create_dataset`` at the end (``minari_collector``, Minari's way to
  collect), and the loop keeping each episode in lists for
  ``create_dataset_from_buffers`` (``minari_buffers``, its fastest way to
  write). The ways take turns ``--block`` episodes at a time, in a new order
  each turn, so the machine's drift falls on all of them alike. ``ratio`` is
  the bare loop's time over each way's (1.0: writing costs nothing);
  ``vs_minari_*`` is a way's ratio over that Minari way's (the target: at
  least 2 against the collector), each from the whole times (start and end
  included); ``vs_minari_collector_steps_by_quarter`` is the same from the
  blocks alone, a quarter of them at a time: how far it moves within a run
  (lower than the whole, since the collector's ``create_dataset`` is left out).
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
[--block 10] [--cases short,merge,hopper,phases]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

TASK = "demokit/bench-v0"
STEPS = 20


def short_episode_arrays(first: int) -> tuple[np.ndarray, np.ndarray]:
    """The observations (21 × 11) and actions (20 × 3) every short episode from ``first`` has."""
    rng = np.random.default_rng(first)
    return rng.normal(size=(STEPS + 1, 11)), rng.uniform(-1, 1, (STEPS, 3))


def stream_short(writer: Any, first: int, count: int, arrays: Any = None) -> None:
    """Stream ``count`` 20-step episodes (ids from ``first``) into an open writer."""
    from demokit.datasets import EpisodeMetadata

    obs, act = short_episode_arrays(first) if arrays is None else arrays
    for e in range(first, first + count):
        ep = writer.begin_episode(EpisodeMetadata(f"ep-{e:06d}", TASK), obs[0])
        for t in range(STEPS):
            ep.step(act[t], obs[t + 1], 1.0, 0.5, False, t == STEPS - 1, channels={"x": float(t)})
        ep.finish()


def write_short(path: Path, backend: str, first: int, count: int) -> tuple[float, float]:
    """Stream ``count`` 20-step episodes; returns (seconds while open, seconds to close)."""
    from demokit.datasets import open_writer

    w = open_writer(path, TASK, backend=backend)
    t0 = time.perf_counter()
    stream_short(w, first, count)
    t1 = time.perf_counter()
    w.close()
    return t1 - t0, time.perf_counter() - t1


def minari_short(tmp: Path, episodes: int, name: str) -> float | None:
    """Seconds Minari's ``create_dataset_from_buffers`` takes for the short episodes.

    The buffers are built before the clock starts, so only Minari's writing is
    timed. Its episodes hold five arrays (observations, actions, one reward,
    terminations, truncations) to demokit's eight (two rewards, timestamps and
    a channel besides). ``None`` without the minari extra.
    """
    try:
        import gymnasium as gym
        from minari import create_dataset_from_buffers
        from minari.data_collector import EpisodeBuffer
    except ImportError:
        return None
    obs, act = short_episode_arrays(0)
    buffers = [
        EpisodeBuffer(
            seed=e,
            observations=obs.copy(),
            actions=act.astype(np.float32),
            rewards=np.ones(STEPS),
            terminations=np.zeros(STEPS, bool),
            truncations=np.arange(STEPS) == STEPS - 1,
            infos={},
        )
        for e in range(episodes)
    ]
    os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari-short")
    spaces = {
        "observation_space": gym.spaces.Box(-np.inf, np.inf, (11,), np.float64),
        "action_space": gym.spaces.Box(-1.0, 1.0, (3,), np.float32),
    }
    t = time.perf_counter()
    create_dataset_from_buffers(
        f"bench/short-{name}-v0", buffers, algorithm_name="none", description="short", **spaces
    )
    return time.perf_counter() - t


def short_case(tmp: Path, episodes: int, block: int = 100) -> dict[str, Any]:
    """The short episodes into both backends, taking turns; Minari's writing as the baseline.

    Both writers stay open and take turns ``block`` episodes at a time, in a new
    order each turn (the machine's drift falls on both alike), then each is
    closed. Minari's ``create_dataset_from_buffers`` of as many episodes runs
    just before and just after, in the same run: its mean is the baseline,
    ``vs_minari`` its ms an episode over a backend's in all (the issue's
    target, at most 1 ms an hdf5 episode, was set against Minari's 1.3).
    """
    from demokit.datasets import open_writer

    minari_short(tmp, 2, "warm")  # its first call imports and sets up what the others reuse
    before = minari_short(tmp, episodes, "before")
    paths = {"mcap": tmp / "short", "hdf5": tmp / "short.h5"}
    writers = {b: open_writer(p, TASK, backend=b) for b, p in paths.items()}
    arrays = short_episode_arrays(0)
    spent = dict.fromkeys(writers, 0.0)
    order = np.random.default_rng(2)
    names = list(writers)
    for first in range(0, episodes, block):
        for i in order.permutation(len(names)):
            t = time.perf_counter()
            stream_short(writers[names[i]], first, min(block, episodes - first), arrays)
            spent[names[i]] += time.perf_counter() - t
    closing = {}
    for name, w in writers.items():
        t = time.perf_counter()
        w.close()
        closing[name] = time.perf_counter() - t
    after = minari_short(tmp, episodes, "after")
    out: dict[str, Any] = {}
    baseline = None
    if before is not None and after is not None:
        baseline = 1e3 * (before + after) / 2 / episodes
        out["minari_ms_per_episode"] = {
            "before": round(1e3 * before / episodes, 3),
            "after": round(1e3 * after / episodes, 3),
        }
    for name in names:
        in_all = 1e3 * (spent[name] + closing[name]) / episodes
        out[name] = {
            "episodes": episodes,
            "ms_per_episode_open": round(1e3 * spent[name] / episodes, 3),
            "close_s": round(closing[name], 3),
            "ms_per_episode_in_all": round(in_all, 3),
        }
        if baseline is not None:
            out[name]["vs_minari"] = round(baseline / in_all, 2)
    return out


def merge_case(tmp: Path, base: int, merged: int, rounds: int) -> dict[str, Any]:
    """Merges of ``merged`` episodes into files of 1, 4 and 16 times ``base``, alternating."""
    from demokit.datasets.hdf5 import _undo as _hdf5undo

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


class FloorWriter:
    """The least work of storing short episodes one file each, for the Hopper comparison.

    Per step: the values stored into preallocated arrays. Per episode: a new
    file (exclusive create), the metadata's JSON three times (start, end,
    checksum), a SHA-256 digest of each array and one over them, the steps laid
    out as fixed-size records, one CRC-32 and one zstd frame, one write of the
    file and one line appended to an index. Nothing is checked, there is no
    MCAP summary, no lock and no fsync: a store that keeps each episode in a
    file of its own cannot do less, so its ratio bounds what the mcap backend
    can reach on the machine.
    """

    def __init__(self, path: Path, rows: int = 1024) -> None:
        import zstandard

        self.folder = path / "episodes"
        self.folder.mkdir(parents=True)
        self.index = os.open(path / "index.jsonl", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
        self.zstd = zstandard.ZstdCompressor(level=1, write_checksum=True)
        self.encode = json.JSONEncoder(separators=(",", ":")).encode
        self.canonical = json.JSONEncoder(separators=(",", ":"), sort_keys=True).encode
        self.obs = np.empty((rows + 1, 11))
        self.act = np.empty((rows, 3), np.float32)
        self.scalars = [np.empty(rows), np.empty(rows), np.empty(rows, bool), np.empty(rows, bool)]
        self.times = np.empty(rows)
        self.records = np.zeros((rows, 160), np.uint8)

    def begin_episode(self, metadata: Any, observation: np.ndarray) -> FloorWriter:
        self.metadata = metadata
        self.obs[0] = observation
        self.n = 0
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
        self.fd = os.open(self.folder / f"{metadata.episode_id}.mcap", flags, 0o666)
        return self

    def step(
        self, action: Any, obs: Any, proxy: float, true: float, term: bool, trunc: bool
    ) -> None:
        i = self.n
        self.obs[i + 1] = obs
        self.act[i] = action
        p, t, ends, cuts = self.scalars
        p[i], t[i], ends[i], cuts[i] = proxy, true, term, trunc
        self.times[i] = time.time()
        self.n = i + 1

    def finish(self) -> None:
        n = self.n
        arrays: list[np.ndarray] = [self.obs[: n + 1], self.act[:n]]
        arrays += [*(a[:n] for a in self.scalars), self.times[:n]]
        digests = "".join(hashlib.sha256(a.data).hexdigest() for a in arrays)
        start = self.encode(
            {"metadata": self.metadata.to_json(), "reset": base64.b64encode(self.obs[0]).decode()}
        )
        final = {**self.metadata.plain(), "end_time": time.time()}
        end = self.encode(final)
        checksum = hashlib.sha256((digests + self.canonical(final)).encode()).hexdigest()
        rec = self.records[:n]
        rec[:, :88] = self.obs[1 : n + 1].view(np.uint8)
        rec[:, 88:100] = self.act[:n].view(np.uint8)
        for k, a in enumerate(self.scalars):
            rec[:, 100 + 8 * k : 100 + 8 * k + a.itemsize] = a[:n, None].view(np.uint8)
        rec[:, 132:140] = self.times[:n, None].view(np.uint8)
        raw = rec.tobytes()
        frame = self.zstd.compress(raw)
        body = b"".join([start.encode(), frame, end.encode(), checksum.encode()])
        os.write(self.fd, body + zlib.crc32(raw).to_bytes(4, "little"))
        os.close(self.fd)
        line = f'{{"metadata":{end},"length":{n},"checksum":"{checksum}"}}\n'
        os.write(self.index, line.encode())

    def close(self) -> None:
        os.close(self.index)


def hopper_case(tmp: Path, episodes: int, block: int) -> dict[str, Any]:
    """The Hopper comparison: every way of collecting, interleaved ``block`` episodes at a time.

    Each way runs the same episodes (reset seeds and action draws). The ways
    take turns a block at a time, in a new order each turn, so that the
    machine's drift (its speed moves by 10-25% from one minute to the next)
    falls on all of them alike. A way's time is the sum of its blocks plus its
    start and its end (opening and closing the writer, Minari's
    ``create_dataset``).
    """
    try:
        import gymnasium as gym
        import jax  # noqa: F401 (Minari's DataCollector needs it)
        import minari  # noqa: F401

        gym.make("Hopper-v5").close()
    except Exception as exc:  # the mujoco or minari extra is missing
        return {"skipped": f"{type(exc).__name__}: {exc}"}
    from minari import DataCollector, create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    from demokit.datasets import EpisodeMetadata, open_writer

    env = gym.make("Hopper-v5")  # made once: its start-up is no part of writing
    space: Any = env.action_space
    low, high = space.low, space.high

    class Way:
        """One way of collecting: a start, one episode at a time, an end."""

        def __init__(self) -> None:
            self.draws = np.random.default_rng(0)  # the same actions for every way
            self.steps = 0

        def start(self) -> None:
            pass

        def episode(self, k: int) -> None:
            self.run(env, k)

        def run(self, stepper: Any, k: int, writer: Any = None, keep: bool = False) -> list[Any]:
            """One episode through ``stepper`` (the env or a wrapper); its steps if ``keep``."""
            obs, _ = stepper.reset(seed=k)
            ep = None
            if writer is not None:
                ep = writer.begin_episode(EpisodeMetadata(f"ep-{k:06d}", TASK, seed=k), obs)
            kept = [obs]
            while True:
                action = self.draws.uniform(low, high).astype(np.float32)
                obs, reward, terminated, truncated, _ = stepper.step(action)
                self.steps += 1
                if ep is not None:
                    ep.step(action, obs, float(reward), float(reward), terminated, truncated)
                if keep:
                    kept.append((action, obs, reward, terminated, truncated))
                if terminated or truncated:
                    break
            if ep is not None:
                ep.finish()
            return kept

        def end(self) -> None:
            pass

    class Writing(Way):
        """The loop writing each episode through ``make()``'s writer, closed at the end."""

        def __init__(self, make: Any) -> None:
            super().__init__()
            self.make = make

        def start(self) -> None:
            self.writer = self.make()

        def episode(self, k: int) -> None:
            self.run(env, k, self.writer)

        def end(self) -> None:
            self.writer.close()

    class Collector(Way):
        """Minari's ``DataCollector`` around the env, then ``create_dataset``."""

        def start(self) -> None:
            os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari-collector")
            self.collector = DataCollector(env)

        def episode(self, k: int) -> None:
            self.run(self.collector, k)

        def end(self) -> None:
            self.collector.create_dataset(
                dataset_id="bench/hopper-collector-v0",
                eval_env=env.spec,
                algorithm_name="random",
                description="random actions",
            )

    class Buffers(Way):
        """Each episode kept in lists, then Minari's ``create_dataset_from_buffers``."""

        def start(self) -> None:
            os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari-buffers")
            self.buffers: list[Any] = []

        def episode(self, k: int) -> None:
            first, *steps = self.run(env, k, keep=True)
            actions, observations, rewards, terms, truncs = zip(*steps, strict=True)
            self.buffers.append(
                EpisodeBuffer(
                    seed=k,
                    observations=np.asarray([first, *observations]),
                    actions=np.asarray(actions),
                    rewards=np.asarray(rewards, np.float64),
                    terminations=np.asarray(terms, bool),
                    truncations=np.asarray(truncs, bool),
                    infos={},
                )
            )

        def end(self) -> None:
            create_dataset_from_buffers(
                "bench/hopper-buffers-v0",
                self.buffers,
                env=env.spec,
                eval_env=env.spec,
                algorithm_name="random",
                description="random actions",
            )

    ways: dict[str, Way] = {
        "bare": Way(),
        "mcap": Writing(lambda: open_writer(tmp / "hopper", TASK, backend="mcap")),
        "hdf5": Writing(lambda: open_writer(tmp / "hopper.h5", TASK, backend="hdf5")),
        # The same as "mcap" in every way: how far apart the two come out is the
        # comparison's own noise within a run.
        "mcap_twin": Writing(lambda: open_writer(tmp / "hopper-twin", TASK, backend="mcap")),
        "floor": Writing(lambda: FloorWriter(tmp / "hopper-floor")),
        "minari_collector": Collector(),
        "minari_buffers": Buffers(),
    }
    names = list(ways)
    spent = dict.fromkeys(names, 0.0)
    by_block: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    order = np.random.default_rng(1)
    try:
        for k in range(10):  # the env warmed up first: its cold start is no way's cost
            Way().episode(k)
        for name in names:
            t = clock()
            ways[name].start()
            spent[name] += clock() - t
        for first in range(0, episodes, block):
            for i in order.permutation(len(names)):
                name = names[i]
                way = ways[name]
                t = clock()
                for k in range(first, min(episodes, first + block)):
                    way.episode(k)
                took = clock() - t
                spent[name] += took
                by_block[name].append(took)
        for name in names:
            t = clock()
            ways[name].end()
            spent[name] += clock() - t
    finally:
        env.close()
    steps = {name: way.steps for name, way in ways.items()}
    assert len(set(steps.values())) == 1, steps  # every way ran the same episodes
    out: dict[str, Any] = {
        "episodes": episodes,
        "steps_per_episode": round(steps["bare"] / episodes, 1),
        "block": block,
    }
    for name, t in spent.items():
        out[name] = {"s": round(t, 3), "ratio": round(spent["bare"] / t, 3)}
    # The steps alone, a quarter of the blocks at a time: how far the ratio moves.
    turns = len(by_block["bare"])
    quarters = np.array_split(np.arange(turns), min(4, turns))  # (none empty in a short run)

    def blocks(name: str, which: np.ndarray) -> float:
        return sum(by_block[name][j] for j in which)

    for name in ("mcap", "mcap_twin", "hdf5", "floor"):
        for other in ("minari_collector", "minari_buffers"):
            out[name][f"vs_{other}"] = round(spent[other] / spent[name], 2)
        out[name]["vs_minari_collector_steps_by_quarter"] = [
            round(blocks("minari_collector", q) / blocks(name, q), 2) for q in quarters
        ]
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
    parser.add_argument("--rounds", type=int, default=3, help="merge and phases rounds")
    parser.add_argument(
        "--block",
        type=int,
        default=10,
        help="Hopper episodes a way runs before the next one's turn",
    )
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
    counts = ("episodes", "merge_episodes", "hopper_episodes", "rounds", "phase_episodes", "block")
    for name in counts:
        value = getattr(args, name)
        if value < 1:
            parser.error(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    load_before = os.getloadavg()[0]
    tmp = Path(tempfile.mkdtemp(prefix="bench-store-episodes-"))
    try:
        results: dict[str, Any] = {"benchmark": "store_episodes", "machine": machine()}
        if "short" in cases:
            results["short"] = short_case(tmp, args.episodes)
        if "merge" in cases:
            results["merge"] = merge_case(tmp, args.episodes // 4, args.merge_episodes, args.rounds)
        if "hopper" in cases:
            results["hopper"] = hopper_case(tmp, args.hopper_episodes, args.block)
        if "phases" in cases:
            results["phases"] = phases_case(tmp, args.phase_episodes, args.rounds)
        results["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
