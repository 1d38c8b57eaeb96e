"""How much held-out content is also trained on: the validation split by episode id and by content.

For a dataset (e.g. ``make demo TASK=pinball-rr``'s ``pinball-rr-demos``)
and each ``--q``, takes the quantilizer's selection (ranked by the proxy),
loads its steps as ``fit`` does (Pinball: decisions, through the frame
cache) and splits them two ways:

- ``by_id``: the split before content keys, each episode's blocks chosen by
  a generator seeded by ``--seed`` and its id (so copies of one game hold out
  different blocks);
- ``by_content``: :func:`demokit.training.data.holdout_mask` as it is.

For each: held-out steps, the share of them whose content (input and
target, :func:`~demokit.training.data.step_digests`) is also among the
training steps, and the share of held-out blocks (10 steps at the same place
of an episode) alike to a training block.

Usage: ``nice -n 5 python benchmarks/bench_split_overlap.py DATASET [--q 1 0.25 0.1]
[--seed 0] [--val-fraction 0.1]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine


def by_id(examples: Any, seed: int, fraction: float, block: int) -> np.ndarray:
    """The split before content keys: blocks chosen from the episode id."""
    from demokit.training.data import step_positions

    mask = np.zeros(len(examples), bool)
    blocks = step_positions(examples) // block
    ep = np.asarray(examples.episode, np.int64)
    for i in np.unique(ep):
        rows = np.flatnonzero(ep == i)
        n_blocks = -(-len(rows) // block)
        if n_blocks < 2:
            continue
        n_val = min(n_blocks - 1, max(1, round(fraction * n_blocks)))
        key = zlib.crc32(examples.episode_ids[int(i)].encode())
        chosen = np.random.default_rng([seed, 2, key]).choice(n_blocks, n_val, replace=False)
        mask[rows[np.isin(blocks[rows], chosen)]] = True
    return mask


def overlap(examples: Any, digests: np.ndarray, held: np.ndarray, block: int) -> dict[str, Any]:
    """Held-out steps, and the share of them (and of held-out blocks) alike to trained ones."""
    train = set(digests[~held].tolist())
    shared = sum(d in train for d in digests[held].tolist())
    ep = np.asarray(examples.episode, np.int64)
    held_blocks, train_blocks = [], set()
    for i in np.unique(ep):
        rows = np.flatnonzero(ep == i)
        for b in range(0, len(rows), block):
            part = rows[b : b + block]
            key = digests[part].tobytes()
            if held[part].all():
                held_blocks.append(key)
            elif not held[part].any():
                train_blocks.add(key)
    return {
        "held_steps": int(held.sum()),
        "train_steps": int((~held).sum()),
        "held_steps_alike_to_trained": round(shared / max(1, int(held.sum())), 4),
        "held_blocks_alike_to_trained": round(
            sum(k in train_blocks for k in held_blocks) / max(1, len(held_blocks)), 4
        ),
    }


def main() -> None:
    from demokit.datasets import open_dataset
    from demokit.training.data import VAL_BLOCK, holdout_mask, load_examples, step_digests
    from demokit.training.models import family_of
    from demokit.training.select import quantilize

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--q", type=float, nargs="+", default=[1.0, 0.25, 0.1])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val-fraction", type=float, default=0.1)
    args = parser.parse_args()
    before = machine()
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    with open_dataset(args.dataset) as reader:
        family = family_of(reader.task_id)
        for q in args.q:
            sel = quantilize(list(reader.episodes), q)
            ids = [e for e, w in zip(sel.episode_ids, sel.weights, strict=True) if w > 0]
            ex = load_examples(reader, family, ids)
            digests = step_digests(ex)
            t1 = time.perf_counter()
            held = holdout_mask(ex, args.seed, args.val_fraction)
            split_s = time.perf_counter() - t1
            out[str(q)] = {
                "episodes": len(ids),
                "distinct_episodes": len(
                    {digests[ex.episode == i].tobytes() for i in range(len(ids))}
                ),
                "by_id": overlap(
                    ex, digests, by_id(ex, args.seed, args.val_fraction, VAL_BLOCK), VAL_BLOCK
                ),
                "by_content": {
                    **overlap(ex, digests, held, VAL_BLOCK),
                    "seconds": round(split_s, 2),
                },
            }
    print(
        json.dumps(
            {
                "benchmark": "split_overlap",
                "dataset": str(args.dataset),
                "seed": args.seed,
                "val_fraction": args.val_fraction,
                "qs": out,
                "seconds": round(time.perf_counter() - t0, 1),
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
