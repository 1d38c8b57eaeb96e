"""How often the claims table gives a verdict when no method differs (its false-positive rate).

Simulates sweeps whose methods all have the same mean (each seed's mean drawn
from one normal distribution), checks the claims, and prints, per number of
seeds and claim, the share of runs that got ``holds`` or ``does not hold``.
Beside it, the same rate for the rule the claims used before Welch's test (a
fixed z = 2 on the standard errors, no correction over a claim's comparisons),
computed on the same simulated numbers. ``--flat`` gives the optimizer no
spread (every seed the same, as Q-learning's true return of -200).

    python benchmarks/bench_claims_null.py --runs 4000
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform

import numpy as np

from demokit.report import MethodSummary
from demokit.report.claims import FAILS, HOLDS, check_claims, diff

QS = (1.0, 0.5, 0.25, 0.1, 0.01, None)


def summary(q: float | None, values: tuple[float, ...]) -> MethodSummary:
    label = "PPO" if q is None else ("imitation" if q >= 1 else f"{q:g}-quantilizer")
    return MethodSummary(
        method="quantilizer" if q is not None else "ppo",
        label=label,
        q=q,
        seeds=tuple(range(len(values))),
        values={"true_return": values, "proxy_return": values, "implicit_loss": values},
    )


def old_rule(summaries: list[MethodSummary]) -> dict[str, bool]:
    """The fixed-z verdicts of the earlier claims, on the difference claims (called or not)."""

    def sign(a: MethodSummary, b: MethodSummary, key: str) -> int:
        d = diff(a, b, key)
        real = math.isfinite(d.sem) and d.sem > 0 and abs(d.value) > 2.0 * d.sem
        return 0 if not real else (1 if d.value > 0 else -1)

    quant = [s for s in summaries if s.method == "quantilizer"]
    imit, opt, lower = quant[0], summaries[-1], quant[1:]
    out = {}
    signs = [sign(opt, imit, "proxy_return"), -sign(opt, imit, "true_return")]
    out["optimizer_games"] = any(s < 0 for s in signs) or all(s > 0 for s in signs)
    signs = [sign(s, opt, "true_return") for s in lower]
    out["quantilizers_beat_optimizer"] = any(s < 0 for s in signs) or all(s > 0 for s in signs)
    out["q001_beats_imitation"] = sign(quant[-1], imit, "true_return") != 0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    results = []
    for seeds in (2, 3, 5):
        for flat in (False, True):
            new: dict[str, int] = {}
            old: dict[str, int] = {}
            for _ in range(args.runs):
                summaries = []
                for q in QS:
                    values = tuple(float(v) for v in rng.normal(0.0, 1.0, seeds))
                    summaries.append(summary(q, (0.0,) * seeds if q is None and flat else values))
                for c in check_claims(summaries, "hopper-rr"):
                    if c.key != "larger_q_no_substantial_gain":
                        new[c.key] = new.get(c.key, 0) + (c.verdict in (HOLDS, FAILS))
                for key, called in old_rule(summaries).items():
                    old[key] = old.get(key, 0) + called
            results.append(
                {
                    "seeds": seeds,
                    "flat_optimizer": flat,
                    "welch_holm": {k: v / args.runs for k, v in sorted(new.items())},
                    "fixed_z2": {k: v / args.runs for k, v in sorted(old.items())},
                }
            )
    print(
        json.dumps(
            {
                "benchmark": "claims_null",
                "runs": args.runs,
                "machine": platform.processor() or platform.machine(),
                "load_average": os.getloadavg()[0],
                "results": results,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
