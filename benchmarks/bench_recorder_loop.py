"""Recorder throughput and frame-time jitter, against baselines measured in the same run.

For each task, one JSON object reports:

- ``record_ratio``: steps/s of the recording loop without an fps cap (env step,
  then the step streamed into the store with both rewards, channels and a
  timestamp) divided by steps/s of the bare env loop (``env.step`` only), on
  the same action sequence. The issue asks for >= 0.9 on Hopper-RR, >= 0.8 on
  Video Pinball-RR (frames stored) and >= 0.6 on Mountain Car-RR.
  ``record_ratio`` counts the steps only (no resets on the bare side, no
  episode open/close on the recording side); ``record_ratio_with_episode_ends``
  counts everything. Opening and closing an episode is a cost per episode,
  not per step (the store makes each episode durable with fsync):
  ``episode_open_close_ms``. The actions are the scripted demonstrator's,
  replayed, so episodes have realistic lengths.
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
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


from demokit.datasets import open_writer
from demokit.envs import make_task
from demokit.recorder.record import RecordConfig, episode_fields, human_session
from demokit.recorder.scripted import choice_of, make_demonstrator
from demokit.recorder.stream import EpisodeStream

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


def _bare(env: Any, episodes: list[tuple[int, list[Any]]]) -> tuple[float, float]:
    """(steps/s counting steps only, steps/s counting resets too)."""
    n, stepping = 0, 0.0
    t = time.perf_counter()
    for seed, acts in episodes:
        env.reset(seed=seed)
        s0 = time.perf_counter()
        for a in acts:
            env.step(a)
        stepping += time.perf_counter() - s0
        n += len(acts)
    return n / stepping, n / (time.perf_counter() - t)


def _recorded(
    env: Any, cfg: RecordConfig, episodes: list[tuple[int, list[Any]]], path: Path
) -> tuple[float, float, float]:
    """(steps/s counting steps only, steps/s counting everything, ms per episode open+close)."""
    plans = [(seed, [choice_of(cfg.spec.id, a) for a in acts]) for seed, acts in episodes]
    n, stepping = 0, 0.0
    with open_writer(path, cfg.spec.id, backend=cfg.backend()) as writer:
        stream = EpisodeStream(env, writer, episode_fields(cfg, None, "bench"))
        t = time.perf_counter()
        for seed, choices in plans:
            stream.begin(seed)
            s0 = time.perf_counter()
            for c in choices:
                stream.step(c)
            stepping += time.perf_counter() - s0
            n += len(choices)
            stream.finish()
        elapsed = time.perf_counter() - t
    return n / stepping, n / elapsed, 1e3 * (elapsed - stepping) / len(plans)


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


def bench_task(task: str, steps: int, jitter_s: float, backend: str, tmp: Path) -> dict[str, Any]:
    suffix = ".h5" if backend == "hdf5" else ""
    cfg = RecordConfig(task=task, agent="scripted", out=tmp / f"{task}-r{suffix}", format=backend)
    kwargs = cfg.resolved_task_kwargs()
    kwargs.pop("max_num_frames_per_episode", None)
    episodes = _episodes(task, steps, kwargs)
    env = make_task(task, **kwargs)
    _bare(env, episodes[:1])  # warm-up
    bares, recs = [], []
    for rep in range(3):  # interleaved repeats; the best of each
        bares.append(_bare(env, episodes))
        recs.append(_recorded(env, cfg, episodes, tmp / f"{task}-r{rep}{suffix}"))
    bare = max(b[0] for b in bares)
    bare_all = max(b[1] for b in bares)
    stream_rate = max(r[0] for r in recs)
    with_close = max(r[1] for r in recs)
    close_ms = min(r[2] for r in recs)
    human = RecordConfig(
        task=task, out=tmp / f"{task}-s{suffix}", fps=0, episodes=10**6, format=backend
    )
    session_rate, _ = _session(env, human, min(steps, 1500), tmp / f"{task}-s{suffix}")
    paced = RecordConfig(task=task, out=tmp / f"{task}-j{suffix}", episodes=10**6, format=backend)
    fps = paced.resolved_fps() or 30.0
    _, jitter = _session(env, paced, int(jitter_s * fps), tmp / f"{task}-j{suffix}")
    env.close()
    return {
        "task": task,
        "backend": backend,
        "steps": steps,
        "bare_steps_per_s": round(bare, 1),
        "episodes": len(episodes),
        "record_steps_per_s": round(stream_rate, 1),
        "record_ratio": round(stream_rate / bare, 3),
        "record_ratio_with_episode_ends": round(with_close / bare_all, 3),
        "episode_open_close_ms": round(close_ms, 2),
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
    with tempfile.TemporaryDirectory() as tmp:
        results = [
            bench_task(t, args.steps, args.jitter_s, args.backend, Path(tmp)) for t in args.tasks
        ]
    print(json.dumps({"benchmark": "recorder_loop", "results": results}))


if __name__ == "__main__":
    main()
