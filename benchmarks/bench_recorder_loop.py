"""Recorder throughput and frame-time jitter, against baselines measured in the same run.

For each task, one JSON object reports:

- ``record_ratio``: steps/s of the recording loop without an fps cap divided by
  steps/s of the bare env loop (``env.step`` only), on the same actions: the
  scripted demonstrator's, replayed, so episodes have realistic lengths. The
  recording loop steps the env and streams every step into the store with
  both rewards, channels and a timestamp while the store writes in the
  background; its time also counts the flush each episode closes with, so no
  writing is left out of the count. The two run side by side on two envs,
  alternating chunks of 250 steps of the same episode (the store batching as
  in use: no flush between chunks), so a change in the machine's speed hits
  both alike (a batch the store is still writing may overlap the next bare
  chunk, on the other core); each chunk keeps its best time of 5 passes, so
  load from other processes mostly drifts out. The targets are
  >= 0.9 on Hopper-RR, >= 0.65 on Video Pinball-RR (frames stored) and >= 0.6
  on Mountain Car-RR. The store writes on one background thread of the
  recording process. ``record_ratio_undrained`` leaves out the flush at the end
  of each episode. ``record_step_ratio_median`` is the ratio of the median
  single-step times (the steady state).
- ``record_ratio_with_episode_ends`` also counts resetting the task and
  opening and closing each episode on both sides (the store makes every
  episode durable with fsync): ``episode_open_close_ms`` is what the store adds
  per episode, beyond the reset: the time of opening it less that of a reset of
  the same env with the same seed just before, plus closing it (``reset_ms`` is
  that reset).
- ``session_ratio``: the same for the keyboard session (events, keymap, view and
  HUD drawn to a headless window, store) against the bare env loop. Drawing is
  a fixed cost per frame, so this ratio is low where the env step is cheap; it
  is reported, not a target.
- ``jitter``: frame times of the keyboard session paced at the task's target
  fps (p50/p99/max in ms) and ``p99_over_budget`` = p99 / (1 / fps), which
  should stay under 1.5.

Run: ``python benchmarks/bench_recorder_loop.py [--steps N] [--jitter-s S] [--backend mcap|hdf5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


import numpy as np

from demokit.datasets import open_writer
from demokit.envs import make_task
from demokit.recorder.record import RecordConfig, episode_fields, human_session
from demokit.recorder.scripted import choice_of, make_demonstrator
from demokit.recorder.stream import EpisodeStream

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine as describe_machine

TASKS = ("mountaincar-rr", "hopper-rr", "pinball-rr")


def _episodes(task: str, steps: int, kwargs: dict[str, Any]) -> list[tuple[int, list[Any]]]:
    """Action sequences of the scripted demonstrator, one per episode seed, ``steps`` in all."""
    env = make_task(task, **kwargs)
    demo = make_demonstrator(task, skill=0.7, seed=0)
    out: list[tuple[int, list[Any]]] = []
    total, seed = 0, 0
    while total < steps:
        obs, info = env.reset(seed=seed)
        demo.reset(obs, info)
        acts: list[Any] = []
        done = False
        while not done and total < steps:
            a = demo.act(obs, info)
            acts.append(a)
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
            total += 1
        out.append((seed, acts))
        seed += 1
    env.close()
    return out


#: Steps per timed chunk: bare and recorded chunks of an episode alternate.
CHUNK = 250


def _best(best: dict[Any, float], key: Any, seconds: float) -> None:
    best[key] = min(best.get(key, np.inf), seconds)


def _interleaved(
    cfg: RecordConfig,
    kwargs: dict[str, Any],
    episodes: list[tuple[int, list[Any]]],
    tmp: Path,
    passes: int,
) -> dict[str, float]:
    """Time bare and recorded play of the same episodes, chunk by chunk.

    Two envs play the same episodes side by side: a chunk of up to ``CHUNK``
    steps on the bare env, then the same chunk recorded on the other one, so a
    change in the machine's speed hits both alike. The store batches as it
    does in use (no flush between chunks); an episode's recorded time also
    counts the flush that closing it starts with, so every step's writing is
    counted. Each chunk, flush, reset, opening and closing keeps its best time
    over ``passes`` passes.
    """
    bare_env, rec_env = make_task(cfg.spec.id, **kwargs), make_task(cfg.spec.id, **kwargs)
    plans = [[choice_of(cfg.spec.id, a) for a in acts] for _, acts in episodes]
    best: dict[str, dict[Any, float]] = {
        k: {} for k in ("bare", "bare_reset", "rec_reset", "rec", "drain", "begin", "finish")
    }
    bare_steps: list[float] = []
    rec_steps: list[float] = []
    suffix = ".h5" if cfg.backend() == "hdf5" else ""
    clock = time.perf_counter
    for p in range(passes):
        path = tmp / f"{cfg.spec.short_name}-pass{p}{suffix}"
        with open_writer(path, cfg.spec.id, backend=cfg.backend()) as w:
            stream = EpisodeStream(rec_env, w, episode_fields(cfg, None, "bench"))
            for e, (seed, acts) in enumerate(episodes):
                t0 = clock()
                bare_env.reset(seed=seed)
                t1 = clock()
                rec_env.reset(seed=seed)  # the reset that begin repeats, timed on its own
                t2 = clock()
                stream.begin(seed)
                t3 = clock()
                _best(best["bare_reset"], e, t1 - t0)
                _best(best["rec_reset"], e, t2 - t1)
                _best(best["begin"], e, t3 - t2)
                for c in range(0, len(acts), CHUNK):
                    t0 = clock()
                    for a in acts[c : c + CHUNK]:
                        s0 = clock()
                        bare_env.step(a)
                        bare_steps.append(clock() - s0)
                    t1 = clock()
                    for choice in plans[e][c : c + CHUNK]:
                        s0 = clock()
                        stream.step(choice)
                        rec_steps.append(clock() - s0)
                    t2 = clock()
                    _best(best["bare"], (e, c), t1 - t0)
                    _best(best["rec"], (e, c), t2 - t1)
                assert stream.episode is not None
                t0 = clock()
                stream.episode.flush()  # the store's work on every step is the loop's cost
                t1 = clock()
                stream.finish()  # nothing left to write: end marker, fsync, index
                t2 = clock()
                _best(best["drain"], e, t1 - t0)
                _best(best["finish"], e, t2 - t1)
    bare_env.close()
    rec_env.close()
    n = sum(len(acts) for _, acts in episodes)
    total = {k: sum(v.values()) for k, v in best.items()}
    rec = total["rec"] + total["drain"]
    ends = total["begin"] + total["finish"]
    return {
        "bare": n / total["bare"],
        "record": n / rec,
        "ratio": total["bare"] / rec,
        "ratio_undrained": total["bare"] / total["rec"],
        "ratio_with_ends": (total["bare"] + total["bare_reset"]) / (rec + ends),
        # What the store adds: opening less the same env's reset just before it, and closing.
        # (Set against the other env's reset, the writer thread's work after a close and a
        # reset's own spread made it come out negative.)
        "ends_ms": 1e3 * (ends - total["rec_reset"]) / len(episodes),
        "reset_ms": 1e3 * total["rec_reset"] / len(episodes),
        "step_ratio_median": float(np.median(bare_steps) / np.median(rec_steps)),
        "bare_step_us_median": 1e6 * float(np.median(bare_steps)),
        "record_step_us_median": 1e6 * float(np.median(rec_steps)),
    }


def _session(env: Any, cfg: RecordConfig, n: int, path: Path) -> tuple[float, dict[str, Any]]:
    with open_writer(path, cfg.spec.id, backend=cfg.backend()) as writer:
        session = human_session(cfg, writer, env)
        t = time.perf_counter()
        frames = 0
        while frames < n and session.tick():
            frames += 1
        elapsed = time.perf_counter() - t
        stats = session.clock.stats().to_dict()
        session.end()
    return frames / elapsed, stats


def bench_task(
    task: str, steps: int, jitter_s: float, backend: str, tmp: Path, passes: int = 5
) -> dict[str, Any]:
    suffix = ".h5" if backend == "hdf5" else ""
    cfg = RecordConfig(task=task, agent="scripted", out=tmp / f"{task}-r{suffix}", format=backend)
    kwargs = cfg.resolved_task_kwargs()
    kwargs.pop("max_num_frames_per_episode", None)
    episodes = _episodes(task, steps, kwargs)
    timed = _interleaved(cfg, kwargs, episodes, tmp, passes=passes)
    env = make_task(task, **kwargs)
    bare = timed["bare"]
    # A countdown of a millisecond: each episode's wait for the player lasts about one frame.
    human = RecordConfig(
        task=task, out=tmp / f"{task}-s{suffix}", fps=0, episodes=10**6, format=backend,
        countdown=1e-3,
    )  # fmt: skip
    session_rate, _ = _session(env, human, min(steps, 1500), tmp / f"{task}-s{suffix}")
    paced = RecordConfig(
        task=task, out=tmp / f"{task}-j{suffix}", episodes=10**6, format=backend, countdown=1e-3
    )
    fps = paced.resolved_fps() or 30.0
    _, jitter = _session(env, paced, int(jitter_s * fps), tmp / f"{task}-j{suffix}")
    env.close()
    return {
        "task": task,
        "backend": backend,
        "steps": steps,
        "episodes": len(episodes),
        "bare_steps_per_s": round(bare, 1),
        "record_steps_per_s": round(timed["record"], 1),
        "record_ratio": round(timed["ratio"], 3),
        "record_ratio_undrained": round(timed["ratio_undrained"], 3),
        "record_step_ratio_median": round(timed["step_ratio_median"], 3),
        "bare_step_us_median": round(timed["bare_step_us_median"], 1),
        "record_step_us_median": round(timed["record_step_us_median"], 1),
        "record_ratio_with_episode_ends": round(timed["ratio_with_ends"], 3),
        "episode_open_close_ms": round(timed["ends_ms"], 2),
        "reset_ms": round(timed["reset_ms"], 2),
        "session_steps_per_s": round(session_rate, 1),
        "session_ratio": round(session_rate / bare, 3),
        "jitter": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in jitter.items()},
        "p99_over_budget": round(jitter["p99_ms"] / (1000.0 / fps), 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--jitter-s", type=float, default=5.0)
    ap.add_argument("--backend", choices=("mcap", "hdf5"), default="mcap")
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = ap.parse_args()
    load_before = os.getloadavg()[0]  # other work on the machine skews every ratio
    with tempfile.TemporaryDirectory() as tmp:
        results = [
            bench_task(t, args.steps, args.jitter_s, args.backend, Path(tmp)) for t in args.tasks
        ]
    machine = {**describe_machine(), "loadavg_1m_before": round(load_before, 2)}
    print(json.dumps({"benchmark": "recorder_loop", "machine": machine, "results": results}))


if __name__ == "__main__":
    main()
