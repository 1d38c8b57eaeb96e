"""End-to-end speed and peak memory of ``demokit import-agc``, against decoding alone.

Builds a synthetic Video Pinball release from real emulator frames (screens
repainted with a shifted palette, as the javatari captures are, and encoded as
the release's PNGs are: about 7 KB each, see :func:`release_png`), then, in
interleaved rounds on the same files:

- the baseline: decoding every PNG with Pillow (``Image.open`` + ``np.asarray``)
  in this process, its CPU time per frame;
- the import with 1 worker (decoding in the importing process) in a fresh
  process: CPU time per frame of the import call (itself and its workers) and
  frames/s;
- the import with 2 workers: frames/s;
- ``parallel_ceiling``: how much faster two CPU-bound processes run than one
  doing both shares, just before; on a machine whose second core is busy with
  other work this drops toward 1, and so does any 2-worker speedup.

``import_1_worker_split_ms_per_frame`` splits one worker's CPU per frame into
its main thread (checks, decoding, the steps handed to the writer) and the
other threads (the writer's hashing, compression and writes);
``import_2_workers_split_ms_per_frame`` splits two workers' into the
importing process and the workers (their start-up included;
``workers_startup_cpu_s_for_2`` is what two workers take to start and decode
one screen each).
``speedup_2_workers_cpu_bound`` is what the cores allow: 2 workers need their
CPU per frame on the ``parallel_ceiling`` cores, so they cannot beat
``ceiling * (1 worker's seconds per frame) / (2 workers' CPU per frame)``.

``cpu_ratio_to_decode`` is the import's CPU per frame over the bare decode's
(the whole import: checks, decode, palette mapping, bumper flag, rewards,
writing the dataset); ``speedup_2_workers`` is 2 workers' frames/s over 1
worker's, and ``speedup_2_workers_of_ceiling`` that over the ceiling. Each
is given as the median, lowest and highest of the rounds, with the machine
and its load average.

Run: ``python benchmarks/bench_agc_import.py [--frames 12000] [--rounds 3]
[--long 24000]``; prints one JSON object. ``--long`` imports one trajectory of
that many frames to show that memory does not grow with trajectory length
(0 skips it).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _machine import machine, spread  # noqa: E402


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def release_png(frame: np.ndarray) -> bytes:
    """A screen encoded as the release's PNGs are: 8-bit RGB, every row Sub-filtered,
    deflated with run-length matching at level 1. Emulator frames come out at about
    7 KB, in the release's 5-9 KB (the encoder's defaults, level 6 with adaptive
    filters, give about 1.2 KB: too little work for the decoder)."""
    h, w, _ = frame.shape
    rows = frame.reshape(h, w * 3).astype(np.int16)
    sub = rows.copy()
    sub[:, 3:] = (rows[:, 3:] - rows[:, :-3]) % 256
    raw = np.concatenate([np.ones((h, 1), np.uint8), sub.astype(np.uint8)], axis=1).tobytes()
    z = zlib.compressobj(1, zlib.DEFLATED, 15, 8, zlib.Z_RLE)
    idat = z.compress(raw) + z.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    chunks = _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + chunks


def make_release(root: Path, lengths: list[int], seed: int = 0) -> int:
    """Write trajectories of the given lengths; returns the number of frames."""
    from demokit.datasets.agc.palette import NTSC_PALETTE
    from demokit.envs.bumper import emulator_samples

    pool, _ = emulator_samples(600, seed=seed)
    rng = np.random.default_rng(seed)
    shifted = np.clip(
        NTSC_PALETTE.astype(int) + rng.integers(-5, 6, NTSC_PALETTE.shape), 0, 255
    ).astype(np.uint8)
    keys = (
        (pool[..., 0].astype(np.int64) << 16) | (pool[..., 1].astype(np.int64) << 8) | pool[..., 2]
    )
    pk = (NTSC_PALETTE[:, 0].astype(np.int64) << 16) | (NTSC_PALETTE[:, 1].astype(np.int64) << 8)
    pk |= NTSC_PALETTE[:, 2]
    order = np.argsort(pk)
    pool = shifted[order][np.searchsorted(pk[order], keys)]
    pngs = [release_png(f) for f in pool]
    total = 0
    for tid, n in enumerate(lengths):
        tdir = root / "trajectories/pinball"
        sdir = root / "screens/pinball" / str(tid)
        tdir.mkdir(parents=True, exist_ok=True)
        sdir.mkdir(parents=True, exist_ok=True)
        rewards = np.where(rng.random(n) < 0.05, 100, 0)
        rewards[:4] = 0
        scores = np.cumsum(rewards)
        actions = rng.integers(0, 18, n)
        lines = [f"db traj id : {5000 + tid}", "frame,reward,score,terminal,action"]
        lines += [f"{i},{rewards[i]},{scores[i]},{int(i == n - 1)},{actions[i]}" for i in range(n)]
        (tdir / f"{tid}.txt").write_text("\n".join(lines) + "\n")
        start = int(rng.integers(len(pngs)))
        for i in range(n):
            (sdir / f"{i}.png").write_bytes(pngs[(start + i) % len(pngs)])
        total += n
    return total


def decode_baseline(root: Path) -> float:
    """CPU seconds per frame of decoding every PNG alone, in this process."""
    from PIL import Image

    paths = sorted((root / "screens/pinball").glob("*/*.png"))
    t = time.process_time()
    for p in paths:
        with Image.open(p) as im:
            np.asarray(im)
    return (time.process_time() - t) / len(paths)


_SPIN = "import time\nt = time.process_time()\nwhile time.process_time() - t < {s}: pass\n"


def parallel_ceiling(seconds: float = 0.5) -> float:
    """How much faster 2 CPU-bound processes finish than 1 doing both shares, right now.

    On 2 idle cores this is 2; when other work holds a core it drops toward 1,
    and no 2-worker import can beat it.
    """

    def wall(n: int, each: float) -> float:
        t = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", _SPIN.format(s=each)]) for _ in range(n)]
        for proc in procs:
            proc.wait()
        return time.perf_counter() - t

    return wall(1, 2 * seconds) / wall(2, seconds)


def run_import(root: Path, out: Path, workers: int | None) -> dict[str, float]:
    """Import in a fresh process; its frames/s and peak memory (itself and its workers)."""
    code = (
        "import json, sys, threading, time\n"
        "from pathlib import Path\n"
        "import psutil\n"
        "from demokit.datasets.agc import ImportConfig, import_agc\n"
        "me = psutil.Process(); peak = {'main': 0, 'total': 0}; stop = False\n"
        "def watch():\n"
        "    while not stop:\n"
        "        try:\n"
        "            m = me.memory_info().rss\n"
        "            t = m + sum(c.memory_info().rss for c in me.children(recursive=True))\n"
        "        except psutil.Error:\n"
        "            continue\n"
        "        peak['main'] = max(peak['main'], m); peak['total'] = max(peak['total'], t)\n"
        "        time.sleep(0.02)\n"
        "th = threading.Thread(target=watch, daemon=True); th.start()\n"
        "import resource\n"
        "def cpu():\n"
        "    return sum(getattr(resource.getrusage(w), f) for w in"
        " (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN) for f in ('ru_utime', 'ru_stime'))\n"
        "def own(who):\n"
        "    u = resource.getrusage(who); return u.ru_utime + u.ru_stime\n"
        "w = None if sys.argv[3] == 'auto' else int(sys.argv[3])\n"
        "cpu0, own0, kids0, main0 = cpu(), own(resource.RUSAGE_SELF),"
        " own(resource.RUSAGE_CHILDREN), time.thread_time()\n"
        "r = import_agc(ImportConfig(root=Path(sys.argv[1]), out=Path(sys.argv[2]), workers=w))\n"
        "main = time.thread_time() - main0\n"
        "cpu, own, kids = cpu() - cpu0, own(resource.RUSAGE_SELF) - own0,"
        " own(resource.RUSAGE_CHILDREN) - kids0\n"
        "stop = True; th.join()\n"
        "assert not r.skipped, r.skipped\n"
        "print(json.dumps({'frames': r.frames_imported, 'seconds': r.seconds,"
        " 'cpu_s': cpu, 'main_thread_s': main, 'process_s': own, 'workers_s': kids,"
        " 'peak_main_mb': peak['main'] / 2**20, 'peak_total_mb': peak['total'] / 2**20}))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(HERE.parent))
    w = "auto" if workers is None else str(workers)
    res = subprocess.run(
        [sys.executable, "-c", code, str(root), str(out), w],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    data = json.loads(res.stdout.strip().splitlines()[-1])
    data["frames_per_s"] = data["frames"] / data["seconds"]
    return data


def worker_startup(root: Path) -> float:
    """CPU seconds two decoding workers take to start and decode one screen each."""
    code = (
        "import resource, sys\n"
        "from pathlib import Path\n"
        "from demokit.datasets.agc.screens import DecodeSpec, Job, ScreenPipeline\n"
        "if __name__ == '__main__':\n"
        "    p = sorted(Path(sys.argv[1]).glob('screens/pinball/*/0.png'))[:2]\n"
        "    spec = DecodeSpec(palette_game='pinball', bumper=True)\n"
        "    with ScreenPipeline(2, batch_size=1) as pipe:\n"
        "        for _ in pipe.run([Job(0, p, spec)]):\n"
        "            pass\n"
        "    u = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
        "    print(u.ru_utime + u.ru_stime)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(HERE.parent))
    res = subprocess.run(
        [sys.executable, "-c", code, str(root)], capture_output=True, text=True, env=env, check=True
    )
    return float(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12_000, help="frames in 6 trajectories")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--long", type=int, default=24_000, help="frames of one long trajectory")
    args = ap.parse_args()
    load_before = [round(x, 2) for x in os.getloadavg()]
    decode, cpu1, fps1, fps2, one, two, ceiling = [], [], [], [], [], [], []
    startup: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        many = base / "many"
        n = make_release(many, [args.frames // 6] * 6)
        png_kb = np.mean([p.stat().st_size for p in (many / "screens/pinball/0").iterdir()])
        for r in range(args.rounds):
            decode.append(decode_baseline(many))
            one.append(run_import(many, base / f"out-1-{r}", 1))
            ceiling.append(parallel_ceiling())
            two.append(run_import(many, base / f"out-2-{r}", 2))
            startup.append(worker_startup(many))
            cpu1.append(one[-1]["cpu_s"] / one[-1]["frames"])
            fps1.append(one[-1]["frames_per_s"])
            fps2.append(two[-1]["frames_per_s"])
        long = None
        if args.long:
            long_root = base / "long"
            make_release(long_root, [args.long], seed=1)
            long = run_import(long_root, base / "out-long", None)
    out = {
        "benchmark": "agc_import",
        "machine": machine(),
        "load_average_before": load_before,
        "frames": n,
        "png_kb": round(float(png_kb) / 1024, 2),
        "baseline_decode_cpu_ms_per_frame": spread([1e3 * x for x in decode]),
        "import_1_worker_cpu_ms_per_frame": spread([1e3 * x for x in cpu1]),
        "cpu_ratio_to_decode": spread([a / b for a, b in zip(cpu1, decode, strict=True)]),
        "import_1_worker_frames_per_s": spread(fps1, 1),
        "import_2_workers_frames_per_s": spread(fps2, 1),
        "import_2_workers_cpu_ms_per_frame": spread([1e3 * t["cpu_s"] / t["frames"] for t in two]),
        "speedup_2_workers": spread([a / b for a, b in zip(fps2, fps1, strict=True)]),
        # Where the CPU goes: one worker decodes on the main thread while the writer
        # hashes and compresses on its own; two workers decode in their processes.
        "import_1_worker_split_ms_per_frame": {
            "main_thread": spread([1e3 * t["main_thread_s"] / t["frames"] for t in one])["median"],
            "other_threads": spread(
                [1e3 * (t["process_s"] - t["main_thread_s"]) / t["frames"] for t in one]
            )["median"],
        },
        "import_2_workers_split_ms_per_frame": {
            part: spread([1e3 * t[key] / t["frames"] for t in two])["median"]
            for part, key in (("importing_process", "process_s"), ("workers", "workers_s"))
        },
        "workers_startup_cpu_s_for_2": spread(startup),
        "import_1_worker_cores_busy": spread([t["cpu_s"] / t["seconds"] for t in one], 2),
        # What the cores allow: 2 workers need their CPU per frame on the cores the
        # ceiling shows, so their speed-up over 1 worker is at most this.
        "speedup_2_workers_cpu_bound": spread(
            [
                c * (a["seconds"] / a["frames"]) / (b["cpu_s"] / b["frames"])
                for a, b, c in zip(one, two, ceiling, strict=True)
            ]
        ),
        "parallel_ceiling": spread(ceiling),
        "speedup_2_workers_of_ceiling": spread(
            [a / b / c for a, b, c in zip(fps2, fps1, ceiling, strict=True)]
        ),
        "peak_main_mb": round(max(t["peak_main_mb"] for t in one + two), 1),
        "peak_total_mb": round(max(t["peak_total_mb"] for t in one + two), 1),
    }
    if long is not None:
        out.update({
            "long_trajectory_frames": args.long,
            "long_frames_per_s": round(long["frames_per_s"], 1),
            "long_peak_main_mb": round(long["peak_main_mb"], 1),
            "long_peak_total_mb": round(long["peak_total_mb"], 1),
        })  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
