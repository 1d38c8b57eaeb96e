"""Loading the same demonstrations through demokit and through Minari, in one run.

Writes a Mountain Car-RR dataset of random-action episodes in each backend,
exports one with ``demokit export minari`` to a temporary Minari root, and
times, in interleaved rounds (every case once per round, in a new order each
round, so the machine's drift falls on all of them alike):

- ``minari``: the baseline: ``minari.load_dataset`` + ``iterate_episodes``
  over every episode + ``np.concatenate`` of its observations, actions and
  rewards (what flat training arrays cost through Minari);
- ``<backend>_load_arrays``: ``open_dataset`` + ``load_arrays`` of
  observations, actions, proxy and true rewards; for mcap, from the columns
  cache, which the first read wrote;
- ``<backend>_load_arrays_verified``: the same with ``verify=True`` (every
  episode's checksum recomputed; mcap reads every episode file);
- ``mcap_load_arrays_first``: the mcap read with its columns cache removed
  first (the cold read that writes it);
- with ``--all``: ``hdf5_episodes`` (``load_episode`` of every episode) and
  ``import_read`` (demokit reading the Minari files with
  :func:`demokit.datasets.minari.format.read_minari`).

Each row is the median wall time over the rounds, the spread (min and max),
and ``over_minari``: the baseline's median over the case's (above 1: faster
than Minari), with the same ratio's min and max over the rounds (each round's
own pair). The load average before and after is printed.

Usage: python benchmarks/bench_minari_load.py [--episodes N] [--rounds R] [--all]
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_verify_replay import make_dataset

NAMES = ["observations", "actions", "proxy_rewards", "true_rewards"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--all", action="store_true", help="also the per-episode cases")
    args = parser.parse_args()
    load_before = [round(x, 2) for x in os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(tmp) / "minari")
        import minari

        from demokit.datasets import open_dataset
        from demokit.datasets.mcap._columns import NAME as COLUMNS
        from demokit.datasets.minari.format import MinariExportConfig, export_minari, read_minari

        h5 = Path(tmp) / "mc.h5"
        mc = Path(tmp) / "mc"
        steps = make_dataset(h5, args.episodes)
        make_dataset(mc, args.episodes)
        res = export_minari(MinariExportConfig(h5, "bench/mc-v0"))

        def arrays(path: Path, verify: bool) -> Callable[[], None]:
            def run() -> None:
                with open_dataset(path) as ds:
                    flat = ds.load_arrays(NAMES, verify=verify)
                    assert len(flat["actions"]) == steps

            return run

        def first() -> None:
            (mc / COLUMNS).unlink(missing_ok=True)
            arrays(mc, False)()

        def minari_concat() -> None:
            ds = minari.load_dataset("bench/mc-v0")
            obs, act, rew = [], [], []
            for ep in ds.iterate_episodes():
                obs.append(ep.observations)
                act.append(ep.actions)
                rew.append(ep.rewards)
            flat = [np.concatenate(x) for x in (obs, act, rew)]
            assert len(flat[1]) == steps

        def episodes() -> None:
            with open_dataset(h5) as ds:
                for eid in ds.episode_ids:
                    ds.load_episode(eid)

        def import_read() -> None:
            _, eps, _ = read_minari(res.path)
            for _ in eps:
                pass

        cases: dict[str, Callable[[], None]] = {
            "minari": minari_concat,
            "mcap_load_arrays": arrays(mc, False),
            "mcap_load_arrays_verified": arrays(mc, True),
            "mcap_load_arrays_first": first,
            "hdf5_load_arrays": arrays(h5, False),
            "hdf5_load_arrays_verified": arrays(h5, True),
        }
        if args.all:
            cases.update({"hdf5_episodes": episodes, "import_read": import_read})
        arrays(mc, False)()  # writes the columns cache, as a first read does
        order = list(cases)
        rng = random.Random(0)
        times: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(args.rounds):
            rng.shuffle(order)
            for name in order:
                start = time.perf_counter()
                cases[name]()
                times[name].append(time.perf_counter() - start)
    base = times["minari"]
    base_median = statistics.median(base)
    rows = {}
    for name, ts in times.items():
        per_round = [b / t for b, t in zip(base, ts, strict=True)]
        median = statistics.median(ts)
        rows[name] = {
            "seconds": round(median, 4),
            "seconds_min_max": [round(min(ts), 4), round(max(ts), 4)],
            "over_minari": round(base_median / median, 2),
            "over_minari_min_max": [round(min(per_round), 2), round(max(per_round), 2)],
        }
    print(
        json.dumps(
            {
                "episodes": args.episodes,
                "steps": steps,
                "rounds": args.rounds,
                "cpu_count": os.cpu_count(),
                "results": rows,
                "load_average_before": load_before,
                "load_average_after": [round(x, 2) for x in os.getloadavg()],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
