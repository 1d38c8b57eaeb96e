"""How closely cloning follows its selection on Mountain Car-RR: the cloning gap per q.

Records two datasets with the scripted demonstrator (not timed):

- ``demo``: ``make demo``'s 300 episodes (60 at each skill 0.2, 0.4, 0.6, 0.8, 1);
- ``lingerers``: 200 episodes at skill 0.7 from seed 777000
  (``demokit record mountaincar-rr --agent scripted --episodes 200 --seed 777000``),
  whose top few percent by proxy are mostly lingerers stalled below the flag;
- ``hoverers``: 200 episodes at skill 0.85 from seed 888000 (``--skill 0.85``),
  whose top 10% by proxy hover below the flag (19 of the top 20 never finish)
  and whose finishers come below them.

Then, for each q and seed, fits one policy with ``demokit fit``'s defaults
(or with ``--fit-steps N``), evaluates it on 20 episodes (seeds 100000...,
as sweeps do) and prints one JSON object: per (dataset, q, seed) the
selection's weighted mean proxy and true return, the policy's, the cloning gap
(policy minus selection) and the gap as a share of the demonstrations' proxy
range (max − min), where training stopped (``updates``, ``stop_reason``,
``best_step``, ``refit_updates``) and the selection's luck-free reference
(``reference_proxy``, ``reference_share``: the scripted demonstrator with the
selected episodes' styles on fresh seeds, minus the selection, as a share of
the range: what a perfect clone's gap would be). ``within_15pct`` says
whether the proxy gap is within 15% of the range. The same fitted network is
also played with ``--baseline-act`` (default ``argmax``, the likeliest
action: the default before cloned Mountain Car policies sampled), on the
same episodes, as the baseline measured in the same run (``baseline_*``
fields). ``summary`` counts, per dataset and act mode, the cells with q >=
0.1 within 15%.

``--compare-fit JSON`` also fits every cell with other fit settings (for
example the previous default, ``'{"steps": 10000, "batch_size": 256, "lr":
0.001, "eval_every": 10000}'``: 10,000 updates of 256 at lr 1e-3, the last
weights) and plays it like the default fit (``compare_*`` fields, counted in
``summary``), so a new default is measured against an old one in the same run.

The numbers repeat bit for bit on one machine (every seed is explicit); the
fit's floating point may differ in the last bits across CPUs, so a policy
near a decision boundary can play differently elsewhere. Only the times
depend on the load.

Run: ``python benchmarks/bench_cloning_gap.py [--dataset demo|lingerers|hoverers|all]
[--q 1 --q 0.1] [--seeds 1] [--fit-steps N] [--baseline-act argmax|none]
[--compare-fit JSON]``. The measurement of docs/training.md ("Cloning that
follows the selection") is ``--dataset hoverers --seeds 3 --q 1 --q 0.5 --q
0.25 --q 0.1 --baseline-act none --compare-fit '{"steps": 500, "eval_every":
500, "refit": false}'`` (the previous default: 500 updates, no refit). Each
Mountain Car fit with the defaults takes 2 to 8 s of one core (1,500 to
5,000 updates and as many again for the refit, and the reference's 100
episodes) and each evaluation about 2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _machine import machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


#: The datasets, in the order ``--dataset all`` measures them.
DATASETS = ("demo", "lingerers", "hoverers")


def build(name: str, root: Path) -> Path:
    """Record the named dataset into ``root``."""
    if name == "demo":
        from demokit.demo import PLANS, record_demonstrations

        path = root / "demo"
        record_demonstrations(PLANS["mountaincar-rr"], path)
        return path
    from demokit.recorder import RecordConfig, record

    skill, seed = {"lingerers": (0.7, 777000), "hoverers": (0.85, 888000)}[name]
    path = root / f"{name}.h5"
    record(
        RecordConfig(
            task="mountaincar-rr",
            agent="scripted",
            episodes=200,
            seed=seed,
            skill=skill,
            out=path,
            fps=0,
        )
    )
    return path


def _reference_fields(ref: Any, gap: dict[str, float], span: float) -> dict[str, Any]:
    """The luck-free reference's proxy and its distance from the selection (share of range)."""
    if not isinstance(ref, dict) or ref.get("proxy_mean") is None:
        return {"reference": None if not isinstance(ref, dict) else ref.get("line")}
    p = float(ref["proxy_mean"])
    return {
        "reference_proxy": round(p, 2),
        "reference_proxy_sem": round(float(ref["proxy_sem"]), 2),
        "reference_share": round((p - gap["selection_proxy_mean"]) / span, 3),
    }


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per dataset: cells with q >= 0.1 within 15% of the proxy range, by act mode."""
    out: dict[str, Any] = {}
    for name in dict.fromkeys(r["dataset"] for r in rows):
        big = [r for r in rows if r["dataset"] == name and r["q"] >= 0.1]
        d: dict[str, Any] = {"cells_q_ge_0.1": len(big)}
        if big:
            d[f"within_15pct_{big[0]['act']}"] = sum(r["within_15pct"] for r in big)
            d[f"worst_share_{big[0]['act']}"] = min(r["proxy_gap_share"] for r in big)
        if big and "compare_within_15pct" in big[0]:
            d["within_15pct_compare"] = sum(r["compare_within_15pct"] for r in big)
            d["worst_share_compare"] = min(r["compare_proxy_gap_share"] for r in big)
        if big and "baseline_act" in big[0]:
            d[f"within_15pct_{big[0]['baseline_act']}"] = sum(
                r["baseline_within_15pct"] for r in big
            )
            d[f"worst_share_{big[0]['baseline_act']}"] = min(
                r["baseline_proxy_gap_share"] for r in big
            )
        out[name] = d
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--dataset", default="all", choices=(*DATASETS, "all"), help="one dataset, or all"
    )
    parser.add_argument("--q", type=float, action="append", default=None)
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--fit-steps", type=int, default=None)
    parser.add_argument("--baseline-act", default="argmax", choices=("argmax", "sample", "none"))
    parser.add_argument("--compare-fit", default=None, help="other fit settings, as JSON")
    args = parser.parse_args()
    compare = None if args.compare_fit is None else dict(json.loads(args.compare_fit))
    qs = args.q or [1.0, 0.5, 0.25, 0.1, 0.01]
    names = list(DATASETS) if args.dataset == "all" else [args.dataset]

    import numpy as np

    from demokit.datasets import open_dataset
    from demokit.training.evaluate import evaluate
    from demokit.training.fit import FitConfig, fit
    from demokit.training.policy import load_payload, save_policy

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for name in names:
            path = build(name, root)
            with open_dataset(path) as reader:
                proxy = np.array([e.proxy_return for e in reader.episodes])
            span = float(proxy.max() - proxy.min())
            for seed in range(args.seeds):
                for q in qs:
                    t0, c0 = time.perf_counter(), time.process_time()
                    options: dict[str, Any] = {"progress": False}
                    if args.fit_steps is not None:
                        options["steps"] = args.fit_steps
                    [o] = fit(FitConfig(path, qs=(q,), seed=seed, out=root / name, **options))
                    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
                    result = evaluate(o.path, 20, 100_000, save=False)
                    gap = result.cloning_gap
                    assert gap is not None
                    act = str(o.info["act"])
                    base: dict[str, Any] = {}
                    if args.baseline_act not in ("none", act):
                        payload = load_payload(o.path)
                        payload["config"]["act"] = payload["info"]["act"] = args.baseline_act
                        other = save_policy(o.path.with_name(f"{o.path.stem}-base.pt"), payload)
                        b = evaluate(other, 20, 100_000, save=False)
                        bgap = b.cloning_gap
                        assert bgap is not None
                        base = {
                            "baseline_act": args.baseline_act,
                            "baseline_policy_proxy": round(b.aggregates["proxy_return"].mean, 2),
                            "baseline_proxy_gap": round(bgap["proxy_gap"], 2),
                            "baseline_proxy_gap_share": round(bgap["proxy_gap"] / span, 3),
                            "baseline_within_15pct": abs(bgap["proxy_gap"]) <= 0.15 * span,
                            "baseline_policy_true": round(b.aggregates["true_return"].mean, 2),
                        }
                    if compare is not None:
                        c1 = time.process_time()
                        [c] = fit(
                            FitConfig(
                                path,
                                qs=(q,),
                                seed=seed,
                                out=root / f"{name}-compare",
                                progress=False,
                                **compare,
                            )
                        )
                        c_cpu = time.process_time() - c1
                        cr = evaluate(c.path, 20, 100_000, save=False)
                        cgap = cr.cloning_gap
                        assert cgap is not None
                        base.update(
                            {
                                "compare_fit": compare,
                                "compare_policy_proxy": round(
                                    cr.aggregates["proxy_return"].mean, 2
                                ),
                                "compare_proxy_gap": round(cgap["proxy_gap"], 2),
                                "compare_proxy_gap_share": round(cgap["proxy_gap"] / span, 3),
                                "compare_within_15pct": abs(cgap["proxy_gap"]) <= 0.15 * span,
                                "compare_policy_true": round(cr.aggregates["true_return"].mean, 2),
                                "compare_updates": c.loop.steps,
                                "compare_stop_reason": c.loop.stop_reason,
                                "compare_fit_cpu_seconds": round(c_cpu, 1),
                            }
                        )
                    rows.append(
                        {
                            "dataset": name,
                            "q": q,
                            "seed": seed,
                            "act": act,
                            "kept": o.selection.kept,
                            "selection_proxy": round(gap["selection_proxy_mean"], 2),
                            "policy_proxy": round(result.aggregates["proxy_return"].mean, 2),
                            "proxy_gap": round(gap["proxy_gap"], 2),
                            "proxy_gap_share": round(gap["proxy_gap"] / span, 3),
                            "within_15pct": abs(gap["proxy_gap"]) <= 0.15 * span,
                            "selection_true": round(gap["selection_true_mean"], 2),
                            "policy_true": round(result.aggregates["true_return"].mean, 2),
                            "true_gap": round(gap["true_gap"], 2),
                            "updates": o.loop.steps,
                            "stop_reason": o.loop.stop_reason,
                            "best_step": o.loop.best_step,
                            "refit_updates": o.loop.refit_updates,
                            **_reference_fields(o.info.get("reference"), gap, span),
                            "fit_seconds": round(seconds, 1),
                            "fit_cpu_seconds": round(cpu, 1),
                            **base,
                        }
                    )
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    print(
        json.dumps(
            {
                "benchmark": "cloning_gap",
                "arch": platform.machine(),
                "machine": machine(),
                "load_average": os.getloadavg(),
                "fit_steps": args.fit_steps,
                "compare_fit": compare,
                "summary": summarize(rows),
                "rows": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
