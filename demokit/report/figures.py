"""The report's figures (matplotlib, the ``report`` extra): the paper's figures 2 and 3.

- :func:`figure_demonstrations` (figure 2 style): every demonstration's proxy
  return against its true return, the top-``q`` thresholds of the swept
  leniencies as vertical lines, and both returns' histograms in the margins;
- :func:`figure_comparison` (figure 3 style): per method, the true return, the
  proxy return and the implicit loss ``−I = U − U*``, as the mean over seeds
  with one dot per seed and the demonstrations' mean as a dashed line.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._colours import DEMONSTRATIONS, REFERENCE, method_colour, q_colour
from demokit._paths import FILE_MARK
from demokit.report.numbers import QUANTITIES, MethodSummary, task_name
from demokit.training.select import quantilize


def method_colours(summaries: Sequence[MethodSummary]) -> list[str]:
    """Each method's colour (:func:`demokit._colours.method_colour`), whatever its column."""
    return [method_colour(s.method, s.q) for s in summaries]


def _plt() -> Any:
    """pyplot on the Agg backend (no window); late, as matplotlib is an extra."""
    import matplotlib  # late: matplotlib is optional

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # late: matplotlib is optional

    return plt


def figure_demonstrations(
    infos: Sequence[Any],
    qs: Sequence[float],
    path: Path,
    task_id: str,
    ranked: Sequence[Any] | None = None,
) -> Path:
    """Figure 2: proxy vs true return per demonstration, top-q thresholds, marginal histograms.

    Args:
        infos: The episodes drawn.
        qs: Leniencies whose thresholds are drawn, each in its quantilizer's colour.
        path: The PNG to write.
        task_id: The task, for the title.
        ranked: The episodes the selections rank (default: ``infos``); the
            legend says what each selection keeps (:meth:`Selection.describe`).
    """
    from matplotlib.ticker import MaxNLocator  # late: matplotlib is an extra

    plt = _plt()
    proxy = np.array([i.proxy_return for i in infos], np.float64)
    true = np.array([i.true_return for i in infos], np.float64)
    fig = plt.figure(figsize=(7.5, 6.5), dpi=120)
    gs = fig.add_gridspec(
        2, 2, width_ratios=(4, 1.2), height_ratios=(1.2, 4), wspace=0.05, hspace=0.05
    )
    ax = fig.add_subplot(gs[1, 0])
    top = fig.add_subplot(gs[0, 0], sharex=ax)
    right = fig.add_subplot(gs[1, 1], sharey=ax)
    ax.scatter(
        proxy,
        true,
        s=14,
        alpha=0.55,
        color=DEMONSTRATIONS,
        edgecolors="none",
        label=f"demonstrations (n={len(infos)})",
    )
    bins = min(40, max(10, len(infos) // 8))
    top.hist(proxy, bins=bins, color=DEMONSTRATIONS, alpha=0.7)
    right.hist(true, bins=bins, orientation="horizontal", color=DEMONSTRATIONS, alpha=0.7)
    for q in qs:
        sel = quantilize(ranked or infos, q)
        for a in (ax, top):
            a.axvline(sel.threshold, color=q_colour(q), linestyle="--", linewidth=1.4)
        ax.plot([], [], color=q_colour(q), linestyle="--", label=sel.describe(digits=5))
    ax.set_xlabel("proxy return U (per episode)")
    ax.set_ylabel("true return U* (per episode)")
    top.set_ylabel("episodes")
    # The right histogram's counts go on top, in the empty corner: at the bottom its
    # "0" sat next to the scatter's last proxy tick ("-20" "0" read "-200"). Neither
    # histogram labels its zero count, which touches the scatter's tick labels.
    right.xaxis.tick_top()
    right.xaxis.set_label_position("top")
    right.set_xlabel("episodes")
    top.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=True, prune="lower"))
    right.xaxis.set_major_locator(MaxNLocator(nbins=3, integer=True, prune="lower"))
    top.tick_params(labelbottom=False)
    right.tick_params(labelleft=False)
    ax.legend(
        loc="upper left", bbox_to_anchor=(0.0, -0.12), fontsize=8, framealpha=0.85, frameon=False
    )
    ax.grid(alpha=0.3)
    fig.suptitle(f"{task_name(task_id)} demonstrations: proxy vs true return", fontsize=11)
    fig.savefig(path, bbox_inches="tight", metadata={"Comment": FILE_MARK})
    plt.close(fig)
    return path


def plot_demonstrations(
    infos: Sequence[Any], qs: Sequence[float], path: Path, task_id: str
) -> Path:
    """Proxy against true return per episode, both histograms, the top-q thresholds (a PNG)."""
    return figure_demonstrations(infos, qs, path, task_id)


def figure_comparison(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    path: Path,
    task_id: str,
    proxy_optimum: float | None = None,
) -> Path:
    """Figure 3: per method true return, proxy return, implicit loss; mean and one dot per seed.

    ``proxy_optimum``, when given, is drawn across the proxy panel as "proxy optimum".
    """
    plt = _plt()
    n = len(summaries)
    fig, axes = plt.subplots(1, 3, figsize=(max(10.0, 1.2 * n * 3), 4.4), dpi=120)
    x = np.arange(n)
    rng = np.random.default_rng(0)
    colors = method_colours(summaries)
    for ax, (key, title, _col, _sign) in zip(axes, QUANTITIES, strict=True):
        means = [s.mean(key) for s in summaries]
        sems = [s.sem(key) for s in summaries]
        ax.hlines(means, x - 0.3, x + 0.3, colors=colors, linewidth=3)
        ax.errorbar(
            x,
            means,
            yerr=[0 if not math.isfinite(e) else e for e in sems],
            fmt="none",
            ecolor="black",
            capsize=5,
            linewidth=1,
        )
        for i, s in enumerate(summaries):
            v = np.asarray(s.values[key])
            jitter = rng.uniform(-0.15, 0.15, size=len(v))
            ax.scatter(
                np.full(len(v), x[i]) + jitter,
                v,
                s=24,
                color=colors[i],
                edgecolors="black",
                linewidths=0.6,
                zorder=3,
            )
        if demo is not None:
            ax.axhline(
                demo[key],
                color=DEMONSTRATIONS,
                linestyle="--",
                linewidth=1,
                label="demonstrations (mean)",
            )
        if proxy_optimum is not None and key == "proxy_return":
            ax.axhline(proxy_optimum, color=REFERENCE, linestyle=":", label="proxy optimum")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
        ax.set_xticks(x)
        ax.set_xticklabels([s.label for s in summaries], rotation=30, ha="right", fontsize=9)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-0.6, n - 0.4)
        ax.margins(y=0.15)
        ax.grid(axis="y", alpha=0.3)
    seeds = sorted({len(s.seeds) for s in summaries})
    fig.suptitle(
        f"{task_name(task_id)}: mean over seeds (line, ± s.e.m.), one dot per seed "
        f"(n = {'/'.join(str(k) for k in seeds)} seeds)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight", metadata={"Comment": FILE_MARK})
    plt.close(fig)
    return path


__all__ = ["figure_comparison", "figure_demonstrations", "method_colours", "plot_demonstrations"]
