"""Dataset statistics: summaries from the episode index, and breakdowns that read a few arrays.

:func:`dataset_stats` needs the index only. :func:`load_readable` and
:func:`episode_ends` (how each episode ended), :func:`group_stats` (per
operator, source, status or skill),
:func:`action_usage` and :func:`key_usage` read the small per-step arrays
(the end flags, the actions, the held keys), never the observations.

>>> summary([1.0, 2.0, 3.0, 4.0])["median"]
2.5
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from demokit.datasets.core.api import DatasetReader, EpisodeInfo, FlatArrays
from demokit.datasets.core.schema import EpisodeMetadata
from demokit.errors import ConfigError, DatasetError

#: What :func:`group_stats` can group by.
GROUP_BY: tuple[str, ...] = ("operator", "source", "status", "skill")
#: How an episode ended: by termination, by truncation, or neither (stopped, salvaged).
ENDS: tuple[str, ...] = ("terminated", "truncated", "none")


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
    # A scripted or policy run's frame rate is how fast the machine went, not a player's.
    fps = [
        float(i.metadata.achieved_fps)
        for i in infos
        if i.metadata.achieved_fps and is_human(i.metadata)
    ]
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
        "achieved_fps_episodes": len(fps),
    }


def is_human(metadata: EpisodeMetadata) -> bool:
    """Whether a person played the episode (recorded at the keyboard, or imported play).

    >>> is_human(EpisodeMetadata("e", "t", operator="scripted:mc-pump"))
    False
    >>> is_human(EpisodeMetadata("e", "t", operator="agc"))
    True
    """
    agent = metadata.extra.get("agent") if isinstance(metadata.extra, dict) else None
    if agent is not None:
        return agent == "human"
    return not str(metadata.operator).startswith(("scripted:", "policy:"))


def load_readable(
    reader: DatasetReader, names: Sequence[str]
) -> tuple[FlatArrays | None, dict[str, str]]:
    """The named arrays of every episode that can be read, and the error of each that cannot.

    One pass over the dataset when nothing is damaged; otherwise each episode
    is tried alone and a damaged one (checksum, truncation) is left out instead
    of failing every statistic. ``None`` when no episode can be read.
    """
    ids = reader.episode_ids
    if not ids:
        return None, {}
    try:
        return reader.load_arrays(list(names), ids), {}
    except DatasetError:
        pass
    good, bad = [], {}
    for eid in ids:
        try:
            reader.load_arrays(["terminated"], [eid])
            good.append(eid)
        except DatasetError as exc:
            bad[eid] = str(exc)
    return (reader.load_arrays(list(names), good) if good else None), bad


def episode_ends(flat: FlatArrays | None) -> dict[str, str]:
    """Episode id to how it ended (one of :data:`ENDS`), from its last step's flags.

    ``flat`` holds the ``terminated`` and ``truncated`` arrays (:func:`load_readable`).
    """
    if flat is None:
        return {}
    term, trunc = flat["terminated"], flat["truncated"]
    out: dict[str, str] = {}
    for i, eid in enumerate(flat.episode_ids):
        sl = flat.step_slice(i)
        if sl.stop <= sl.start:
            out[eid] = "none"
        elif bool(term[sl.stop - 1]):
            out[eid] = "terminated"
        elif bool(trunc[sl.stop - 1]):
            out[eid] = "truncated"
        else:
            out[eid] = "none"
    return out


def group_key(metadata: EpisodeMetadata, by: str) -> str:
    """The group of an episode under ``by`` (see :data:`GROUP_BY`); ``"-"`` when unknown."""
    if by == "skill":
        extra = metadata.extra if isinstance(metadata.extra, dict) else {}
        skill = extra.get("skill")
        return "-" if skill is None else f"{float(skill):g}"
    return str(getattr(metadata, by))


def group_stats(
    infos: Sequence[EpisodeInfo],
    by: str | Sequence[str],
    ends: dict[str, str],
    success_on: str | None,
) -> list[dict[str, Any]]:
    """Per group: episodes, success rate, how episodes ended, mean returns, correlation.

    Args:
        infos: The index rows.
        by: One of :data:`GROUP_BY`, or several: then a group is each combination of
            their values that occurs (``("source", "status")``: one row per source and
            status), and each row holds every key.
        ends: :func:`episode_ends` of the dataset.
        success_on: The task's success end (``"terminated"``, ``"truncated"``) or ``None``
            (then the success rate is ``None``).

    Returns:
        One dict per group, largest group first.

    Raises:
        ConfigError: On an unknown ``by``.
    """
    keys = (by,) if isinstance(by, str) else tuple(by)
    for key in keys:
        if key not in GROUP_BY:
            raise ConfigError(f"Expected --by one of {', '.join(GROUP_BY)}, got {key!r}")
    groups: dict[tuple[str, ...], list[EpisodeInfo]] = {}
    for info in infos:
        groups.setdefault(tuple(group_key(info.metadata, k) for k in keys), []).append(info)
    rows = []
    for names, members in sorted(groups.items(), key=lambda kv: (-len(kv[1]), kv[0])):
        proxy = [m.proxy_return for m in members]
        true = [m.true_return for m in members]
        counts = Counter(ends.get(m.episode_id, "none") for m in members)
        n = len(members)
        rows.append(
            {
                **dict(zip(keys, names, strict=True)),
                "episodes": n,
                "success_rate": None if success_on is None else counts[success_on] / n,
                **{end: counts[end] for end in ENDS},
                "proxy_return_mean": float(np.mean(proxy)),
                "true_return_mean": float(np.mean(true)),
                "implicit_return_mean": float(np.mean(np.subtract(true, proxy))),
                "proxy_true_correlation": correlation(proxy, true),
            }
        )
    return rows


def action_usage(
    reader: DatasetReader, action_names: Sequence[str], episode_ids: Sequence[str] | None = None
) -> dict[str, Any] | None:
    """How often each discrete action was played, over every step of the dataset.

    Reads the ``action_index`` channel when every episode has one (Hopper's 27
    actions), else the ``actions`` of a discrete task. ``None`` when the
    actions are not discrete indices.
    """
    ids = reader.episode_ids if episode_ids is None else list(episode_ids)
    if not ids or not action_names:
        return None
    source = "actions"
    try:
        flat = reader.load_arrays(["channel:action_index"], ids)
        values = np.asarray(flat["channel:action_index"])
        source = "channel:action_index"
    except Exception:  # no such channel in some episode: read the actions
        values = np.asarray(reader.load_arrays(["actions"], ids)["actions"])
    if values.ndim != 1 or not np.issubdtype(values.dtype, np.integer):
        return None
    steps = len(values)
    counts = np.bincount(values[(values >= 0) & (values < len(action_names))], minlength=0)
    rows = [
        {"action": int(i), "name": str(action_names[i]), "steps": int(c), "share": c / steps}
        for i, c in enumerate(counts.tolist())
        if c
    ]
    other = int(steps - counts.sum())
    return {"source": source, "steps": steps, "other_steps": other, "rows": rows}


def key_usage(
    reader: DatasetReader, episode_ids: Sequence[str] | None = None
) -> dict[str, Any] | None:
    """For keyboard recordings: the share of steps each bound key was held, and of no key.

    Uses the recorder's ``keys_held`` channel (a bit mask over the key map's
    ``key_order``, stored with each episode). ``None`` when no episode has both.
    """
    by_order: dict[tuple[str, ...], list[str]] = {}
    wanted = None if episode_ids is None else set(episode_ids)
    for info in reader.episodes:
        if wanted is not None and info.episode_id not in wanted:
            continue
        order = (info.metadata.keymap or {}).get("key_order")
        if order:
            by_order.setdefault(tuple(str(k) for k in order), []).append(info.episode_id)
    held: Counter[str] = Counter()
    steps = none = 0
    for order, ids in by_order.items():
        try:
            masks = np.asarray(reader.load_arrays(["channel:keys_held"], ids)["channel:keys_held"])
        except Exception:  # episodes without the channel (e.g. converted from elsewhere)
            continue
        masks = masks.astype(np.int64).reshape(-1)
        steps += len(masks)
        none += int(np.count_nonzero(masks == 0))
        for bit, key in enumerate(order):
            held[key] += int(np.count_nonzero(masks >> bit & 1))
    if not steps:
        return None
    return {
        "steps": steps,
        "no_key_share": none / steps,
        "rows": [{"key": k, "steps": c, "share": c / steps} for k, c in held.most_common()],
    }


def episode_rows(infos: Sequence[EpisodeInfo], ends: dict[str, str]) -> list[dict[str, Any]]:
    """One dict per episode: id, operator, source, status, end, length and the three returns."""
    return [
        {
            "episode_id": i.episode_id,
            "operator": i.metadata.operator,
            "source": i.metadata.source,
            "status": i.metadata.status,
            "end": ends.get(i.episode_id, "none"),
            "length": i.length,
            "proxy_return": i.proxy_return,
            "true_return": i.true_return,
            "implicit_return": i.implicit_return,
        }
        for i in infos
    ]


def dataset_stats(reader: DatasetReader) -> dict[str, Any]:
    """Counts (episodes, steps, tasks, operators, sources, statuses), summaries of length
    and of the proxy, true and implicit returns, the proxy-true correlation across
    episodes, and the achieved fps. JSON-serialisable.
    """
    out: dict[str, Any] = {"path": str(reader.path), "backend": reader.backend}
    out["task_id"] = reader.task_id
    out.update(episode_stats(reader.episodes))
    return out


def text_table(head: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1) -> list[str]:
    """Plain-text columns as narrow as their cells: the first ``left`` left-aligned, the
    rest right-aligned, two spaces apart.

    >>> text_table(["", "mean"], [["length", "154.3"], ["true_return", "-154.3"]])
    ['               mean', 'length        154.3', 'true_return  -154.3']
    """
    widths = [max(len(str(c)) for c in col) for col in zip(head, *rows, strict=True)]
    lines = []
    for row in (head, *rows):
        cells = [
            str(c).ljust(w) if i < left else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        ]
        lines.append("  ".join(cells).rstrip())
    return lines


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
    ]
    columns = ("mean", "std", "min", "q25", "median", "q75", "max")
    keys = ["length", "proxy_return", "true_return", "implicit_return"]
    if stats.get("achieved_fps_episodes", 1):
        keys.append("achieved_fps")
    rows = [[key, *(num(stats[key][k]) for k in columns)] for key in keys]
    if not stats.get("achieved_fps_episodes", 1):
        rows.append(["achieved_fps", "-", *[""] * (len(columns) - 1)])
    table = text_table(["", *columns], rows)
    if not stats.get("achieved_fps_episodes", 1):
        table[-1] += "  (no human recordings)"
    lines += table
    lines.append("")
    lines.append(
        f"proxy/true return correlation: pearson {num(stats['proxy_true_correlation'])}, "
        f"spearman {num(stats['proxy_true_rank_correlation'])}"
    )
    return "\n".join(lines)
