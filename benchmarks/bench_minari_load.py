"""Loading the same demonstrations through demokit and through Minari, in one run.

Writes a Mountain Car-RR dataset of random-action episodes (hdf5), exports it
with ``demokit export minari`` to a temporary Minari root, and times, in
alternating rounds:

- ``demokit_load_arrays``: ``open_dataset`` + ``load_arrays`` of observations,
  actions, proxy and true rewards (one read per array);
- ``demokit_load_arrays_verified``: the same with ``verify=True``;
- ``demokit_episodes``: ``open_dataset`` + ``load_episode`` of every episode;
- ``minari_episodes``: ``minari.load_dataset`` + ``iterate_episodes`` over
  every episode (observations, actions, rewards and infos);
- ``demokit_import_read``: demokit reading the Minari files itself
  (:func:`demokit.datasets.minari_format.read_minari`), every episode.

Each row is the median wall time over the rounds, and its ratio to
``demokit_load_arrays``. The load average is printed; times vary across
machines, the ratios less.

Usage: python benchmarks/bench_minari_load.py [--episodes N] [--rounds R]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_verify_replay import make_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(tmp) / "minari")
        import minari

        from demokit.datasets import open_dataset
        from demokit.datasets.minari_format import MinariExportConfig, export_minari, read_minari

        path = Path(tmp) / "mc.h5"
        steps = make_dataset(path, args.episodes)
        res = export_minari(MinariExportConfig(path, "bench/mc-v0"))
        names = ["observations", "actions", "proxy_rewards", "true_rewards"]

        def arrays(verify: bool) -> Callable[[], None]:
            def run() -> None:
                with open_dataset(path) as ds:
                    ds.load_arrays(names, verify=verify)

            return run

        def episodes() -> None:
            with open_dataset(path) as ds:
                for eid in ds.episode_ids:
                    ds.load_episode(eid)

        def minari_episodes() -> None:
            ds = minari.load_dataset("bench/mc-v0")
            for ep in ds.iterate_episodes():
                assert len(ep.observations) == len(ep.rewards) + 1

        def import_read() -> None:
            _, eps, _ = read_minari(res.path)
            for _ in eps:
                pass

        cases: dict[str, Callable[[], None]] = {
            "demokit_load_arrays": arrays(False),
            "demokit_load_arrays_verified": arrays(True),
            "demokit_episodes": episodes,
            "minari_episodes": minari_episodes,
            "demokit_import_read": import_read,
        }
        times: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(args.rounds):
            for name, fn in cases.items():
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
    base = statistics.median(times["demokit_load_arrays"])
    medians = {k: statistics.median(v) for k, v in times.items()}
    rows = {k: {"seconds": round(m, 4), "ratio": round(m / base, 2)} for k, m in medians.items()}
    print(
        json.dumps(
            {
                "episodes": args.episodes,
                "steps": steps,
                "rounds": args.rounds,
                "results": rows,
                "load_average": [round(x, 2) for x in os.getloadavg()],
            }
        )
    )


if __name__ == "__main__":
    main()
