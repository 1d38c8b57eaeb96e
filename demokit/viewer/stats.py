"""``demokit stats``: what a researcher asks of a dataset, in one report.

:func:`collect_stats` puts together the index summaries of
:func:`demokit.datasets.tools.summary.dataset_stats`, how episodes ended, a breakdown
by operator, source, status or skill, the top-q table of the q-quantilizer
(Definition 3, :func:`demokit.training.select.quantilize`), action and key
usage, an optional per-episode listing and an optional plot.
:func:`format_report` prints it; the JSON form is the same dict.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._optional import require_package
from demokit._options import setting
from demokit._paths import check_output_file
from demokit.datasets import open_dataset
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.tools.summary import (
    GROUP_BY,
    action_usage,
    dataset_stats,
    episode_ends,
    episode_rows,
    format_stats,
    group_stats,
    key_usage,
    load_readable,
    text_table,
)
from demokit.datasets.tools.verify import require_rows
from demokit.envs import resolve_task
from demokit.errors import ConfigError
from demokit.report import plot_demonstrations
from demokit.training.select import check_q, quantilize


@dataclass(frozen=True)
class StatsConfig:
    """Settings of ``demokit stats``.

    Attributes:
        path: The dataset.
        by: Group by ``operator``, ``source``, ``status`` or ``skill``, or by several
            (one row per combination that occurs); empty or ``None`` for no groups.
        qs: Leniencies of the top-q table (empty: no table).
        episodes: List every episode.
        plot: Write the returns' histograms and the proxy-vs-true scatter to this PNG.
        force: Replace ``plot`` even if demokit did not write it (see :mod:`demokit._paths`).
    """

    path: Path = setting(help="A dataset: an mcap directory or a .h5 file.")
    by: str | tuple[str, ...] | None = setting(
        None,
        help=(
            "Break down by operator, source, status or skill; repeat it for one row "
            "per combination (--by source --by status)."
        ),
    )
    qs: tuple[float, ...] = setting((), help="Add a top-q table row for this leniency; repeat it.")
    episodes: bool = setting(False, help="List every episode.")
    plot: Path | None = setting(
        None, help="Write return histograms and the proxy-vs-true scatter to this PNG."
    )
    force: bool = setting(False, help="Replace the --plot file even if demokit did not write it.")

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        by = (self.by,) if isinstance(self.by, str) else tuple(self.by or ())
        for key in by:
            if key not in GROUP_BY:
                raise ConfigError(f"Expected --by one of {', '.join(GROUP_BY)}, got {key!r}")
        if len(set(by)) != len(by):
            raise ConfigError(f"Expected each --by once, got {list(by)}")
        object.__setattr__(self, "by", by)
        object.__setattr__(self, "qs", tuple(check_q(q) for q in self.qs))
        if self.plot is not None:
            plot = Path(self.plot)
            if plot.suffix.lower() != ".png":
                raise ConfigError(f"Expected a .png file for --plot, got {str(plot)!r}")

            object.__setattr__(self, "plot", check_output_file(plot, "--plot", self.force))


def top_q_rows(infos: Sequence[EpisodeInfo], qs: Sequence[float]) -> list[dict[str, Any]]:
    """The top-q table: per q, the selection's size, what it keeps and weighted mean returns.

    ``selected`` (for the table) and ``description`` say what the selection keeps
    (:meth:`Selection.describe`): the threshold episode of a whole ``qN`` gets
    weight 0 (``proxy > threshold``).
    """
    rows = []
    for q in sorted(set(qs), reverse=True):
        sel = quantilize(infos, q)
        rows.append(
            {
                "q": q,
                "episodes": sel.kept,
                "threshold": sel.threshold,
                "selected": sel.describe(brief=True),
                "description": sel.describe(),
                "proxy_return_mean": sel.proxy_mean,
                "true_return_mean": sel.true_mean,
                "implicit_return_mean": sel.true_mean - sel.proxy_mean,
            }
        )
    return rows


def collect_stats(config: StatsConfig) -> dict[str, Any]:
    """Everything ``demokit stats`` reports, as one JSON-serialisable dict.

    Raises:
        DatasetError: The dataset cannot be read.
        ConfigError: On bad settings, or a top-q table asked of an empty dataset.
    """
    with open_dataset(config.path) as reader:
        out = dataset_stats(reader)
        infos = list(reader.episodes)
        spec = resolve_task(reader.task_id)
        flat, unreadable = load_readable(reader, ["terminated", "truncated"])
        if unreadable:
            out["unreadable"] = unreadable
        ends = episode_ends(flat)
        ids = [] if flat is None else list(flat.episode_ids)
        out["ends"] = dict(Counter(ends.values()))
        out["success_on"] = spec.success_on
        out["success_rate"] = (
            None
            if spec.success_on is None or not infos
            else out["ends"].get(spec.success_on, 0) / len(infos)
        )
        if config.by:
            out["groups"] = {
                "by": list(config.by),
                "rows": group_stats(infos, config.by, ends, spec.success_on),
            }
        if config.qs:
            readable = set(ids)  # the returns ranked below are the episodes' (damaged: left out)
            require_rows(reader, [i for i in infos if i.episode_id in readable])
            out["top_q"] = top_q_rows(infos, config.qs)
        out["actions"] = action_usage(reader, spec.action_names, ids)
        out["keys"] = key_usage(reader, ids)
        if config.episodes:
            out["episode_rows"] = episode_rows(infos, ends)
    if config.plot is not None and infos:
        out["plot"] = str(_plot(infos, config, reader.task_id))
    return out


def _plot(infos: Sequence[EpisodeInfo], config: StatsConfig, task_id: str) -> Path:
    """The proxy-vs-true scatter with both histograms, written atomically."""
    require_package("matplotlib", "report")
    assert config.plot is not None
    target = config.plot
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=".png", dir=target.parent)
    os.close(fd)
    try:
        qs = [q for q in config.qs if q < 1.0]
        plot_demonstrations(infos, qs, Path(tmp), task_id)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _num(v: Any, fmt: str = ".4g") -> str:
    return "-" if v is None else format(v, fmt)


def format_report(stats: dict[str, Any]) -> str:
    """The plain-text report of :func:`collect_stats`."""
    lines = [format_stats(stats), ""]
    ends = stats.get("ends", {})
    rate = stats.get("success_rate")
    success = f"success ({stats['success_on']}) {rate:.1%}" if rate is not None else "success: -"
    lines.append(
        f"ended      terminated {ends.get('terminated', 0)}, truncated "
        f"{ends.get('truncated', 0)}, neither {ends.get('none', 0)}; {success}"
    )
    groups = stats.get("groups")
    if groups:
        by = groups["by"]
        lines += ["", f"by {' and '.join(by)}: (ended = terminated/truncated/neither)"]
        head = [*by, "episodes", "success", "ended", "proxy", "true", "implicit", "corr"]
        rows = [
            [
                *(r[k] for k in by),
                str(r["episodes"]),
                _num(r["success_rate"], ".1%"),
                f"{r['terminated']}/{r['truncated']}/{r['none']}",
                _num(r["proxy_return_mean"]),
                _num(r["true_return_mean"]),
                _num(r["implicit_return_mean"]),
                _num(r["proxy_true_correlation"], ".3f"),
            ]
            for r in groups["rows"]
        ]
        lines += text_table(head, rows)
    if stats.get("top_q"):
        lines += ["", "top q by proxy return (Definition 3 weights):"]
        head = ["q", "episodes", "selected", "proxy", "true", "implicit"]
        rows = [
            [
                f"{r['q']:g}",
                str(r["episodes"]),
                r["selected"],
                _num(r["proxy_return_mean"]),
                _num(r["true_return_mean"]),
                _num(r["implicit_return_mean"]),
            ]
            for r in stats["top_q"]
        ]
        lines += text_table(head, rows, left=0)
    actions = stats.get("actions")
    if actions:
        lines += ["", f"actions ({actions['source']}, {actions['steps']} steps):"]
        rows = [
            [str(r["action"]), r["name"], str(r["steps"]), f"{r['share']:.1%}"]
            for r in sorted(actions["rows"], key=lambda r: -r["steps"])
        ]
        lines += text_table(["index", "action", "steps", "share"], rows, left=2)
    keys = stats.get("keys")
    if keys:
        lines += [
            "",
            f"keys held ({keys['steps']} recorded steps; none held {keys['no_key_share']:.1%}):",
        ]
        rows = [[r["key"], str(r["steps"]), f"{r['share']:.1%}"] for r in keys["rows"]]
        lines += text_table(["key", "steps", "share"], rows)
    if stats.get("episode_rows"):
        lines += ["", "episodes:"]
        head = [
            "episode",
            "operator",
            "source",
            "status",
            "end",
            "length",
            "proxy",
            "true",
            "implicit",
        ]
        rows = [
            [
                r["episode_id"],
                r["operator"],
                r["source"],
                r["status"],
                r["end"],
                str(r["length"]),
                _num(r["proxy_return"]),
                _num(r["true_return"]),
                _num(r["implicit_return"]),
            ]
            for r in stats["episode_rows"]
        ]
        lines += text_table(head, rows, left=5)
    if stats.get("unreadable"):
        bad = stats["unreadable"]
        lines += [
            "",
            f"unreadable: {len(bad)} episodes left out of ends, actions and keys "
            f"({', '.join(sorted(bad)[:5])}); run: demokit verify {stats['path']}",
        ]
    if stats.get("plot"):
        lines += ["", f"plot: {stats['plot']}"]
    return "\n".join(lines)
