"""Video Pinball cloning network: training steps per second and peak memory.

Three measurements, each in a fresh process so that its peak resident memory
is its own:

- ``bare``: the baseline, the conv net (32@8x8/4, 64@4x4/2, 64@3x3/1, 512, 9)
  trained with Adam on random uint8 batches already in memory;
- ``fit``: ``demokit.training.fit`` on a small dataset of real emulator
  episodes (random play, frameskip 1), preprocessed by the one preprocessing
  function, in memory;
- ``stream``: the same fit with a memory budget so small that the steps are
  streamed from the store chunk by chunk.

``ratio_to_bare`` compares each fit's updates per second with the bare loop's.
Also reported: how fast :func:`~demokit.training.preprocess.preprocess_episode`
turns emulator screens into decision frames, against a plain numpy + Pillow
implementation of the same steps (max-pool over frame pairs, grayscale, 84x84
box resize) on the same screens, in interleaved rounds after a warm-up (so no
import is timed); ``ratio_to_plain`` > 1 means demokit is faster.

Run: ``python benchmarks/bench_training_pinball.py [--batch 512] [--steps 6]
[--device cpu|cuda]``; prints one JSON object. ``--device cuda`` runs the bare
loop on a GPU (fitting itself runs on the CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
from _cnn import cnn_update  # noqa: E402
from _machine import machine, spread  # noqa: E402

TASK = "demokit/VideoPinballRR-v0"


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def phase_bare(batch: int, steps: int, device: str, threads: int) -> dict[str, Any]:
    import torch

    torch.set_num_threads(threads)
    one = cnn_update(batch, device)
    if device == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        one()
    if device == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    out = {"steps_per_second": steps / dt, "peak_rss_mb": _peak_mb()}
    if device == "cuda":
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
        out["gpu"] = torch.cuda.get_device_name()
    return out


def build(path: Path, episodes: int, length: int) -> dict[str, Any]:
    import gymnasium as gym

    from demokit.datasets import open_writer
    from demokit.datasets.core.schema import Episode, EpisodeMetadata
    from demokit.envs import make_task
    from demokit.envs.pinball import PLAY_KWARGS

    env = gym.wrappers.TimeLimit(make_task(TASK, **PLAY_KWARGS), length)
    frames = 0
    first: np.ndarray | None = None
    with open_writer(path, TASK, backend="hdf5") as w:
        for i in range(episodes):
            rng = np.random.default_rng(i)
            obs, _ = env.reset(seed=i)
            o, a, p, t, te, tr = [obs], [], [], [], [], []
            while True:
                act = int(rng.integers(9)) if rng.random() < 0.1 or not a else a[-1]
                obs, _r, term, trunc, info = env.step(act)
                o += [obs]
                a += [act]
                p += [info["proxy_reward"]]
                t += [info["true_reward"]]
                te += [term]
                tr += [trunc]
                if term or trunc:
                    break
            screens = np.asarray(o)
            first = screens if first is None else first
            frames += len(screens)
            w.add_episode(
                Episode(
                    observations=screens,
                    actions=np.asarray(a, np.int64),
                    proxy_rewards=np.asarray(p),
                    true_rewards=np.asarray(t),
                    terminated=np.asarray(te),
                    truncated=np.asarray(tr),
                    timestamps=np.arange(len(a)) / 60.0,
                    metadata=EpisodeMetadata(
                        f"ep-{i:06d}", TASK, task_kwargs=dict(PLAY_KWARGS), operator="bench"
                    ),
                )
            )
    env.close()
    assert first is not None
    return {"screens": frames, "preprocess": preprocess_figure(first)}


def _plain_preprocess(screens: np.ndarray) -> np.ndarray:
    """The same steps written plainly: pool pairs with numpy, grayscale and resize with Pillow."""
    from PIL import Image

    steps = np.arange(0, len(screens) - 1, 4)
    pooled = np.maximum(screens[np.maximum(steps - 1, 0)], screens[steps])
    return np.stack(
        [
            np.asarray(Image.fromarray(f).convert("L").resize((84, 84), Image.Resampling.BOX))
            for f in pooled
        ]
    )


def preprocess_figure(screens: np.ndarray, rounds: int = 5) -> dict[str, Any]:
    """Screens/s of preprocess_episode and of the plain implementation, interleaved rounds."""
    from demokit.training.preprocess import preprocess_episode

    preprocess_episode(screens[:9], 1)  # warm-up: imports and caches are not timed
    _plain_preprocess(screens[:9])
    ours: list[float] = []
    plain: list[float] = []
    for _ in range(rounds):
        for fn, into in ((lambda s: preprocess_episode(s, 1), ours), (_plain_preprocess, plain)):
            t0 = time.perf_counter()
            fn(screens)
            into.append(len(screens) / (time.perf_counter() - t0))
    ratios = [a / b for a, b in zip(ours, plain, strict=True)]
    return {
        "screens": len(screens),
        "screens_per_second": spread(ours, 0),
        "baseline_plain_screens_per_second": spread(plain, 0),
        "ratio_to_plain": spread(ratios),
    }


def phase_fit(path: Path, batch: int, steps: int, max_memory_mb: int) -> dict[str, Any]:
    from demokit.training.fit import FitConfig, fit

    t0 = time.perf_counter()
    [out] = fit(
        FitConfig(
            path,
            qs=[1.0],
            out=path.parent / f"policies-{max_memory_mb}",
            steps=steps,
            batch_size=batch,
            eval_every=steps,
            max_memory_mb=max_memory_mb,
            progress=False,
        )
    )
    total = time.perf_counter() - t0
    return {
        "steps_per_second": out.loop.steps / out.loop.seconds,
        "train_seconds": out.loop.seconds,
        "total_seconds": total,
        "streamed": out.streamed,
        "peak_rss_mb": _peak_mb(),
    }


def _run(args: list[str]) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    res = subprocess.run(
        [sys.executable, __file__, *args], capture_output=True, text=True, env=env, check=False
    )
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=1, help="the fit's default too")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--length", type=int, default=2000)
    ap.add_argument("--phase", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--path", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--max-memory-mb", type=int, default=2048, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.phase == "bare":
        print(json.dumps(phase_bare(a.batch, a.steps, a.device, a.threads)))
        return
    if a.phase == "fit":
        print(json.dumps(phase_fit(Path(a.path), a.batch, a.steps, a.max_memory_mb)))
        return
    common = ["--batch", str(a.batch), "--steps", str(a.steps)]
    out: dict[str, Any] = {
        "benchmark": "training_pinball",
        "batch": a.batch,
        "machine": machine(),
    }
    out["bare"] = _run(
        ["--phase", "bare", *common, "--device", a.device, "--threads", str(a.threads)]
    )
    if a.device != "cpu":
        out["bare_cpu"] = _run(["--phase", "bare", *common, "--device", "cpu"])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pinball.h5"
        out["dataset"] = build(path, a.episodes, a.length)
        out["fit"] = _run(["--phase", "fit", "--path", str(path), *common])
        out["stream"] = _run(
            ["--phase", "fit", "--path", str(path), *common, "--max-memory-mb", "4"]
        )
    base = out["bare_cpu" if a.device != "cpu" else "bare"].get("steps_per_second")
    for k in ("fit", "stream"):
        if base and "steps_per_second" in out[k]:
            out[k]["ratio_to_bare"] = out[k]["steps_per_second"] / base
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
