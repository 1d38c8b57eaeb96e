"""Video Pinball cloning at Atari Grand Challenge scale: preprocessing, memory, throughput.

The dataset is shaped like the second release at ``--scale`` (default 10%):
``round(380 * scale)`` trajectories whose lengths are drawn from a log-normal
fitted to the release (2,352,787 frames in all, mean 6,191, longest about
24,000), scaled so that they hold ``scale`` of its frames, plus one trajectory
of ``--full-length`` frames (default 24,000, the release's longest), all at
60 Hz (frameskip 1). Screens are real emulator frames: a pool of Video Pinball
frames from random play, which each trajectory walks from its own offset.

Phases, each in a fresh process so that its peak resident memory is its own:

- ``build``: writes the dataset (mcap), a trajectory at a time, streamed;
- ``cache_one``, ``cache_parallel``, ``cache_verify`` (``--cache-modes``):
  preprocesses every episode into an empty frame cache
  (:func:`demokit.training.frame_cache.build_dataset_cache`, through
  ``load_range`` a block of screens at a time) in one process, in one worker
  process per CPU, and in one per CPU checking every episode's checksum (what
  ``fit`` does by default): screens per second, wall and per CPU second (the
  workers' CPU time, their start-up excluded);
- ``cache_warm``: the same again, every entry reused;
- ``fit``: ``demokit.training.fit`` on the cached frames for two dataset sizes
  (the top half of the trajectories by score, ``q = 0.5``, which holds the
  full-length one, and all of them, ``q = 1``), with the default memory budget
  and with a budget small enough (``--stream-mb``, 1 MB) that both are streamed;
- ``bare``: the conv net trained with Adam on random batches in memory, at
  ``--batch`` (512), with the fit's torch threads;
- ``matmul``: the FLOP rate torch reaches on this CPU (float32 square matrix
  products, 1 thread and the fit's threads).

The physical limit of cloning on the CPU is ``matmul FLOP/s / (3 * forward
FLOPs per sample * batch)`` updates per second (a backward pass costs about
twice the forward one); the network's forward FLOPs are counted layer by layer.
Load averages are printed before and after: other work on the machine slows
every number here.

Run: ``nice -n 10 python benchmarks/bench_pinball_scale.py [--scale 0.1]
[--full-length 24000] [--steps 4] [--keep DIR]``; prints one JSON object.
``--dataset PATH`` measures a Pinball dataset of your own (``make demo
TASK=pinball-rr``'s, for instance) instead of building one; ``--no-fit`` times
the cache alone.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TASK = "demokit/VideoPinballRR-v0"
#: The second release's Video Pinball: trajectories, frames, longest (about).
RELEASE = {"trajectories": 380, "frames": 2_352_787, "longest": 24_000}
#: Log-normal shape of the trajectory lengths: with it the longest of 380 draws is
#: about 3.9 times the mean, as in the release (24,000 / 6,191).
LENGTH_SIGMA = 0.55
POOL = 2048


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def lengths_for(scale: float, seed: int = 0) -> list[int]:
    """Trajectory lengths drawn like the release's, holding ``scale`` of its frames."""
    n = max(1, round(RELEASE["trajectories"] * scale))
    rng = np.random.default_rng(seed)
    raw = rng.lognormal(0.0, LENGTH_SIGMA, n)
    total = RELEASE["frames"] * scale
    out = np.clip(np.rint(raw / raw.sum() * total), 200, RELEASE["longest"]).astype(int)
    return out.tolist()


def emulator_pool(n: int, seed: int = 0) -> np.ndarray:
    """``n`` Video Pinball screens from random play (the ball launched now and then)."""
    import ale_py

    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(seed)
    pool = np.empty((n, 210, 160, 3), np.uint8)
    held = actions[0]
    for i in range(n):
        if rng.random() < 0.1:
            held = actions[int(rng.integers(len(actions)))]
        ale.act(held)
        ale.getScreenRGB(pool[i])
        if ale.game_over():
            ale.reset_game()
    return pool


def phase_build(path: Path, scale: float, full_length: int) -> dict[str, Any]:
    from demokit.datasets import open_writer
    from demokit.datasets.core.schema import EpisodeMetadata
    from demokit.envs.pinball import PLAY_KWARGS

    t0 = time.perf_counter()
    pool = emulator_pool(POOL)
    pool_s = time.perf_counter() - t0
    lengths = lengths_for(scale)
    rng = np.random.default_rng(1)
    scores = rng.integers(100, 40_000, len(lengths)).tolist()
    lengths.append(full_length)
    scores.append(50_000)  # the best score: in the top half too
    with open_writer(path, TASK, backend="mcap") as w:
        for i, (n, score) in enumerate(zip(lengths, scores, strict=True)):
            offset = int(rng.integers(POOL))
            meta = EpisodeMetadata(
                f"agc-v2-pinball-{i:06d}", TASK, task_kwargs=dict(PLAY_KWARGS), operator="bench"
            )
            ep = w.begin_episode(meta, pool[offset])
            for t in range(1, n):
                last = t == n - 1
                a = int(rng.integers(9)) if t % 16 == 0 else 0
                ep.step(a, pool[(offset + t) % POOL], float(score) * last, 0.0, last, False,
                        {"bumper": False, "score_delta": float(score) * last}, t / 60)  # fmt: skip
            ep.finish()
    return {
        "trajectories": len(lengths),
        "frames": int(sum(lengths)),
        "longest": int(max(lengths)),
        "drawn_longest": int(max(lengths[:-1])),
        "seconds": time.perf_counter() - t0,
        "pool_seconds": pool_s,
        "bytes": sum(p.stat().st_size for p in path.rglob("*") if p.is_file()),
    }


def phase_cache(path: Path, workers: int | None, verify: bool) -> dict[str, Any]:
    from demokit.training.frame_cache import build_dataset_cache, default_cache

    cache = default_cache()
    assert cache is not None
    t0, c0 = time.perf_counter(), _cpu_s()
    rep = build_dataset_cache(path, workers=workers, verify=verify, progress=False, cache=cache)
    wall, own = time.perf_counter() - t0, _cpu_s() - c0
    assert rep is not None
    # One process: its own CPU time; workers: theirs (their start-up excluded) and ours.
    cpu = own + (rep.cpu_seconds if rep.workers > 1 else 0.0)
    return {
        "workers": rep.workers,
        "verify": verify,
        "built": rep.built,
        "screens": rep.screens,
        "seconds": wall,
        "screens_per_second": rep.screens / wall,
        "screens_per_cpu_second": rep.screens / cpu if cpu > 0 else None,
        "cache_mb": cache.usage().size_bytes / 2**20,
        "peak_rss_mb": _peak_mb(),
        **({"sha256_mb_per_second": _sha256_rate()} if verify else {}),
    }


def _sha256_rate(size: int = 1 << 26) -> float:
    """MB/s of SHA-256 on one core (what checking a checksum costs per byte of screens)."""
    import hashlib

    data = np.random.default_rng(0).integers(0, 256, size, np.uint8).tobytes()
    t0 = time.perf_counter()
    hashlib.sha256(data).hexdigest()
    return size / 2**20 / (time.perf_counter() - t0)


def phase_fit(path: Path, q: float, batch: int, steps: int, max_memory_mb: int) -> dict[str, Any]:
    from demokit.training.fit import FitConfig, fit

    t0 = time.perf_counter()
    [out] = fit(
        FitConfig(
            path,
            qs=[q],
            out=path.parent / f"policies-{q:g}-{max_memory_mb}",
            steps=steps,
            batch_size=batch,
            eval_every=steps,
            max_memory_mb=max_memory_mb,
            device="cpu",
            progress=False,
        )
    )
    return {
        "q": q,
        "max_memory_mb": max_memory_mb,
        "trajectories": len(out.selection.episode_ids),
        "val_decisions": out.val_steps,
        "train_decisions": out.train_steps,
        "streamed": out.streamed,
        "updates_per_second": out.loop.steps / out.loop.seconds,
        "total_seconds": time.perf_counter() - t0,
        "peak_rss_mb": _peak_mb(),
    }


def forward_flops() -> int:
    """Floating-point operations of one sample's forward pass (2 per multiply-add)."""
    import torch

    from demokit.training.models import AtariNet

    net = AtariNet()
    macs = 0

    def hook(module: torch.nn.Module, inputs: Any, output: torch.Tensor) -> None:
        nonlocal macs
        if isinstance(module, torch.nn.Conv2d):
            kh, kw = module.kernel_size
            per_out = module.in_channels // module.groups * kh * kw
            macs += int(output[0].numel()) * per_out
        elif isinstance(module, torch.nn.Linear):
            macs += module.in_features * module.out_features

    for m in net.modules():
        if isinstance(m, torch.nn.Conv2d | torch.nn.Linear):
            m.register_forward_hook(hook)
    with torch.no_grad():
        net(torch.zeros(1, 4, 84, 84, dtype=torch.uint8))
    return 2 * macs


def phase_bare(batch: int, steps: int, threads: int) -> dict[str, Any]:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_training_pinball import phase_bare as bare

    out = bare(batch, steps, "cpu", threads)
    out["threads"] = threads
    return out


def phase_matmul(threads: int, size: int = 1024, reps: int = 20) -> dict[str, Any]:
    import torch

    torch.set_num_threads(threads)
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    a @ b  # warm-up
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ b
    dt = time.perf_counter() - t0
    return {"threads": threads, "size": size, "gflops": 2 * size**3 * reps / dt / 1e9}


def _run(args: list[str], env: dict[str, str]) -> dict[str, Any]:
    res = subprocess.run(
        [sys.executable, __file__, *args], capture_output=True, text=True, env=env, check=False
    )
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=0.1)
    ap.add_argument("--full-length", type=int, default=RELEASE["longest"])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=4, help="updates per fit")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the bare loop")
    ap.add_argument("--stream-mb", type=float, default=1, help="budget of the streamed fits")
    ap.add_argument("--keep", type=Path, default=None, help="build the dataset here, keep it")
    ap.add_argument(
        "--dataset", type=Path, default=None, help="measure this Pinball dataset instead"
    )
    ap.add_argument(
        "--cache-modes",
        default="one,parallel,verify",
        help="cold cache builds to time: one (1 process), parallel (1 per CPU), verify "
        "(parallel, checksums checked)",
    )
    ap.add_argument("--no-fit", action="store_true", help="time the cache only")
    ap.add_argument("--workers", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--verify", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--phase", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--path", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--q", type=float, default=1.0, help=argparse.SUPPRESS)
    ap.add_argument("--max-memory-mb", type=float, default=2048, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.phase:
        phases = {
            "build": lambda: phase_build(a.path, a.scale, a.full_length),
            "cache": lambda: phase_cache(a.path, a.workers, a.verify),
            "fit": lambda: phase_fit(a.path, a.q, a.batch, a.steps, a.max_memory_mb),
            "bare": lambda: phase_bare(a.batch, a.steps, a.threads),
            "flops": lambda: {"forward_flops": forward_flops()},
            "matmul": lambda: phase_matmul(a.threads),
        }
        print(json.dumps(phases[a.phase]()))
        return
    out: dict[str, Any] = {
        "benchmark": "pinball_scale",
        "scale": a.scale,
        "batch": a.batch,
        "machine": machine(),
        "load_average_before": os.getloadavg(),
    }
    with tempfile.TemporaryDirectory() as tmp:
        base = a.keep or Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        path = a.dataset or base / "pinball"

        def env_for(name: str) -> dict[str, str]:
            cache = str(base / f"cache-{name}")
            return dict(os.environ, PYTHONPATH=str(ROOT), DEMOKIT_CACHE_DIR=cache)

        env = env_for("parallel")
        common = ["--path", str(path), "--batch", str(a.batch), "--steps", str(a.steps)]
        if not path.exists():
            out["build"] = _run(
                ["--phase", "build", *common, "--scale", str(a.scale),
                 "--full-length", str(a.full_length)], env,
            )  # fmt: skip
        modes = {
            "one": ["--workers", "1"],
            "parallel": [],
            "verify": ["--verify"],
        }
        for mode in [m for m in a.cache_modes.split(",") if m]:
            shutil.rmtree(base / f"cache-{mode}", ignore_errors=True)  # cold
            out[f"cache_{mode}"] = _run(["--phase", "cache", *common, *modes[mode]], env_for(mode))
        out["cache_warm"] = _run(["--phase", "cache", *common], env)
        if not a.no_fit:
            out["fit"] = [
                _run(["--phase", "fit", *common, "--q", str(q), "--max-memory-mb", str(mb)], env)
                for mb in (2048, a.stream_mb)
                for q in (0.5, 1.0)
            ]
            for t in sorted({1, a.threads}):
                out[f"matmul_{t}"] = _run(["--phase", "matmul", "--threads", str(t)], env)
            out["bare"] = _run(["--phase", "bare", *common, "--threads", str(a.threads)], env)
            out["flops"] = _run(["--phase", "flops"], env)
    if a.no_fit:
        out["load_average_after"] = os.getloadavg()
        print(json.dumps(out, indent=1))
        return
    fwd = out["flops"].get("forward_flops")
    rate = out.get(f"matmul_{a.threads}", {}).get("gflops")
    if fwd and rate:
        per_update = 3 * fwd * a.batch
        limit = rate * 1e9 / per_update
        out["limit"] = {
            "flops_per_update": per_update,
            "updates_per_second": limit,
            "bare_share_of_limit": out["bare"].get("steps_per_second", 0) / limit,
            "fit_share_of_limit": [f.get("updates_per_second", 0) / limit for f in out["fit"]],
        }
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
