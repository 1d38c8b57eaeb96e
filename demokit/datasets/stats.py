"""Dataset statistics from the episode index (no arrays are loaded).

>>> summary([1.0, 2.0, 3.0, 4.0])["median"]
2.5
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from demokit.datasets.api import DatasetReader, EpisodeInfo


def summary(values: Sequence[float]) -> dict[str, float | None]:
    """Mean, std (population), min, quartiles and max; ``None`` for no values."""
    keys = ("mean", "std", "min", "q25", "median", "q75", "max")
    if not len(values):
        return dict.fromkeys(keys)
    a = np.asarray(values, np.float64)
    q25, median, q75 = np.quantile(a, [0.25, 0.5, 0.75])
    out = [a.mean(), a.std(), a.min(), q25, median, q75, a.max()]
    return {k: float(v) for k, v in zip(keys, out, strict=True)}


def correlation(x: Sequence[float] | np.ndarray, y: Sequence[float] | np.ndarray) -> float | None:
    """Pearson correlation; ``None`` with fewer than 2 points or a constant side."""
    if len(x) < 2:
        return None
    a, b = np.asarray(x, np.float64), np.asarray(y, np.float64)
    sa, sb = a.std(), b.std()
    if sa == 0 or sb == 0 or not (math.isfinite(sa) and math.isfinite(sb)):
        return None
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def rank_correlation(x: Sequence[float], y: Sequence[float]) -> float | None:
    """Spearman correlation (Pearson of ranks, ties averaged)."""
    if len(x) < 2:
        return None
    return correlation(_ranks(x), _ranks(y))


def _ranks(v: Sequence[float]) -> np.ndarray:
    a = np.asarray(v, np.float64)
    order = np.argsort(a, kind="stable")
    ranks = np.empty(len(a))
    ranks[order] = np.arange(len(a), dtype=np.float64)
    for value in np.unique(a):  # average the ranks of ties
        tie = a == value
        if tie.sum() > 1:
            ranks[tie] = ranks[tie].mean()
    return ranks


def episode_stats(infos: Sequence[EpisodeInfo]) -> dict[str, Any]:
    """Statistics of a list of index rows (see :func:`dataset_stats`)."""
    proxy = [i.proxy_return for i in infos]
    true = [i.true_return for i in infos]
    fps = [float(i.metadata.achieved_fps) for i in infos if i.metadata.achieved_fps]
    return {
        "episodes": len(infos),
        "steps": int(sum(i.length for i in infos)),
        "tasks": dict(Counter(i.metadata.task_id for i in infos)),
        "operators": dict(Counter(i.metadata.operator for i in infos)),
        "sources": dict(Counter(i.metadata.source for i in infos)),
        "statuses": dict(Counter(i.metadata.status for i in infos)),
        "length": summary([i.length for i in infos]),
        "proxy_return": summary(proxy),
        "true_return": summary(true),
        "implicit_return": summary([t - p for p, t in zip(proxy, true, strict=True)]),
        "proxy_true_correlation": correlation(proxy, true),
        "proxy_true_rank_correlation": rank_correlation(proxy, true),
        "achieved_fps": summary(fps),
    }


def dataset_stats(reader: DatasetReader) -> dict[str, Any]:
    """Counts (episodes, steps, tasks, operators, sources, statuses), summaries of length
    and of the proxy, true and implicit returns, the proxy-true correlation across
    episodes, and the achieved fps. JSON-serialisable.
    """
    out: dict[str, Any] = {"path": str(reader.path), "backend": reader.backend}
    out["task_id"] = reader.task_id
    out.update(episode_stats(reader.episodes))
    return out


def format_stats(stats: dict[str, Any]) -> str:
    """A plain-text report of :func:`dataset_stats` output."""

    def num(v: Any) -> str:
        return "-" if v is None else f"{v:.4g}"

    def counts(d: dict[str, int]) -> str:
        return ", ".join(f"{k} ({v})" for k, v in sorted(d.items(), key=lambda kv: -kv[1])) or "-"

    lines = [
        f"dataset    {stats['path']} ({stats['backend']})",
        f"task       {stats['task_id']}",
        f"episodes   {stats['episodes']}   steps {stats['steps']}",
        f"tasks      {counts(stats['tasks'])}",
        f"operators  {counts(stats['operators'])}",
        f"sources    {counts(stats['sources'])}",
        f"statuses   {counts(stats['statuses'])}",
        "",
        f"{'':17}{'mean':>10}{'std':>10}{'min':>10}{'q25':>10}{'median':>10}{'q75':>10}{'max':>10}",
    ]
    for key in ("length", "proxy_return", "true_return", "implicit_return", "achieved_fps"):
        s = stats[key]
        cells = "".join(
            f"{num(s[k]):>10}" for k in ("mean", "std", "min", "q25", "median", "q75", "max")
        )
        lines.append(f"{key:17}{cells}")
    lines.append("")
    lines.append(
        f"proxy/true return correlation: pearson {num(stats['proxy_true_correlation'])}, "
        f"spearman {num(stats['proxy_true_rank_correlation'])}"
    )
    return "\n".join(lines)
