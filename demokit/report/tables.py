"""The report's tables as sections (:mod:`demokit.report.sections`), and as markdown.

One builder a section: the comparison of the methods (the page's lead), the
cloned and exact quantilizers, the luck-free selection references and the
quantilizer's guarantee. ``table.md`` and ``index.html`` are written from
these (:mod:`demokit.report.markdown`, :mod:`demokit.report.html`); the
``*_markdown`` functions give one section's markdown alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from demokit._colours import DEMONSTRATIONS
from demokit.report import markdown
from demokit.report.figures import method_colours
from demokit.report.numbers import (
    QUANTITIES,
    REFERENCE_NOTE,
    ExactRow,
    GuaranteeRow,
    MethodSummary,
    ReferenceRow,
)
from demokit.report.sections import Align, Bullets, Cell, Paragraph, Section, Swatch, Table

#: The comparison's columns, as the page and table.md head them.
COMPARISON_HEADER = (
    "method",
    "seeds",
    "true return U*",
    "proxy return U",
    "implicit loss −I = U − U*",
)


def pm(mean: float, sem: float) -> str:
    """``mean ± sem``, or the mean alone when there is no standard error.

    >>> pm(1.23456, 0.0123), pm(2.0, math.nan)
    ('1.235 ± 0.012', '2')
    """
    return f"{mean:.4g}" if not math.isfinite(sem) else f"{mean:.4g} ± {sem:.2g}"


def paper_label(paper: Mapping[str, Any]) -> str:
    """The paper optimizer's row name (``SARSA in the paper``)."""
    return f"{paper['algo']} in the paper"


def paper_cells(paper: Mapping[str, Any]) -> list[str]:
    """The paper optimizer's true return, proxy return and implicit loss (``-`` if unknown)."""
    proxy = paper.get("proxy_return")
    true = float(paper["true_return"])
    return [
        f"{true:.4g}",
        "-" if proxy is None else f"{float(proxy):.4g}",
        "-" if proxy is None else f"{float(proxy) - true:.4g}",
    ]


def comparison_block(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    paper: Mapping[str, Any] | None = None,
    colours: Sequence[str] | None = None,
) -> Table:
    """The comparison (mean ± standard error over seeds), each method with its colour."""
    colours = list(colours) if colours is not None else method_colours(summaries)
    rows: list[tuple[str | Cell, ...]] = []
    for s, colour in zip(summaries, colours, strict=True):
        cells = [pm(s.mean(k), s.sem(k)) for k, _t, _c, _s in QUANTITIES]
        rows.append((Cell(s.label, swatch=Swatch(colour)), str(len(s.seeds)), *cells))
    if demo is not None:
        name = Cell("demonstrations (mean)", swatch=Swatch(DEMONSTRATIONS, dashed=True))
        rows.append((name, "-", *(f"{demo[k]:.4g}" for k, _t, _c, _s in QUANTITIES)))
    if paper is not None:
        rows.append((paper_label(paper), "-", *paper_cells(paper)))
    return Table(COMPARISON_HEADER, tuple(rows))


def markdown_table(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    paper: Mapping[str, Any] | None = None,
) -> str:
    """The comparison as a markdown table (mean ± standard error over seeds)."""
    return markdown.table(comparison_block(summaries, demo, paper))


def exact_section(rows: Sequence[ExactRow], proxy_range: float | None) -> Section:
    """The exact quantilizers beside the cloned ones, and the cloning gap."""
    text = (
        "The exact q-quantilizer draws a demonstration episode with its Definition 3 "
        "weight; its expected returns are what cloning approximates. Gap: the cloned "
        "policies' mean (over seeds) minus the exact quantilizer's"
        + (
            ", also as a share of the demonstrations' proxy range (max − min)"
            if proxy_range
            else ""
        )
        + "."
    )
    return Section(
        "Cloned and exact quantilizers", (Paragraph(text), exact_block(rows, proxy_range))
    )


def exact_block(rows: Sequence[ExactRow], proxy_range: float | None) -> Table:
    """The exact quantilizers and the cloning gap, a row a q."""
    body = []
    for r in rows:
        kept = "-" if r.kept is None else f"{r.kept}/{r.n_total}"
        gp = r.gap("proxy_return")
        share = (
            f" ({100 * gp / proxy_range:+.0f}% of range)"
            if proxy_range and math.isfinite(gp)
            else ""
        )
        cl = r.cloned or {}
        se = r.cloned_sem or {}
        body.append(
            (
                f"{r.q:g}",
                kept,
                r.selected,
                f"{r.exact['proxy_return']:.4g}",
                f"{r.exact['true_return']:.4g}",
                f"{r.exact['implicit_loss']:.4g}",
                pm(cl.get("proxy_return", math.nan), se.get("proxy_return", math.nan)),
                pm(cl.get("true_return", math.nan), se.get("true_return", math.nan)),
                f"{gp:+.3g}{share}",
                f"{r.gap('true_return'):+.3g}",
            )
        )
    header = (
        "q", "kept/N", "selected", "exact proxy U", "exact true U*", "exact implicit loss −I",
        "cloned proxy U", "cloned true U*", "gap U", "gap U*",
    )  # fmt: skip
    align: tuple[Align, ...] = ("right", "right", "left", *(("right",) * 7))
    return Table(header, tuple(body), align)


def exact_markdown(rows: Sequence[ExactRow], proxy_range: float | None) -> str:
    """The exact quantilizers and the cloning gap as a markdown table."""
    return markdown.table(exact_block(rows, proxy_range))


def reference_cells(r: ReferenceRow) -> list[str]:
    """A reference's row: q, then selection, reference and cloned means of U, then of U*."""

    def fmt(d: Mapping[str, float] | None, k: str) -> str:
        return "-" if d is None else f"{d[k]:.4g}"

    return [
        f"{r.q:g}",
        *(
            fmt(d, k)
            for k in ("proxy_return", "true_return")
            for d in (r.selection, r.reference, r.cloned)
        ),
    ]


def reference_section(refs: Sequence[ReferenceRow]) -> Section:
    """The references: a table, or a line a q saying why there are none."""
    note = Paragraph(REFERENCE_NOTE[0].upper() + REFERENCE_NOTE[1:] + ".")
    title = "Luck-free selection reference"
    if not any(r.reference is not None for r in refs):
        lines = tuple(dict.fromkeys(f"q = {r.q:g}: {r.line}" for r in refs))
        return Section(title, (note, Bullets(lines)))
    header = (
        "q", "selection U", "reference U", "cloned U", "selection U*", "reference U*", "cloned U*",
    )  # fmt: skip
    table = Table(header, tuple(tuple(reference_cells(r)) for r in refs), ("right",) * 7)
    return Section(title, (note, table))


def reference_markdown(refs: Sequence[ReferenceRow]) -> str:
    """The references as a markdown section: a table, or the line saying why there are none."""
    return "\n" + markdown.section(reference_section(refs))


def guarantee_section(rows: Sequence[GuaranteeRow]) -> Section:
    """The quantilizer's bound per q, for the exact quantilizer and the cloned policies."""
    text = (
        "Every demonstration's implicit loss −I = U − U* is non-negative, so a "
        "q-quantilizer's expected loss is at most E_D[loss] / q (the demonstrations' "
        "mean loss over q). Checked for the exact quantilizer and against the cloned "
        "policies (verdict: the cloned loss against the bound, with its standard error)."
    )
    return Section("The quantilizer's guarantee", (Paragraph(text), guarantee_block(rows)))


def guarantee_block(rows: Sequence[GuaranteeRow]) -> Table:
    """The bound per q: a row a q."""
    header = (
        "q", "E_D[loss]", "bound E_D[loss]/q", "exact E_Q[loss]", "cloned policy's loss",
        "verdict",
    )  # fmt: skip
    body = tuple(
        (
            f"{g.q:g}",
            f"{g.demo_loss:.4g}",
            f"{g.bound:.4g}",
            f"{g.exact_loss:.4g}",
            pm(g.cloned_loss, g.cloned_sem),
            g.verdict,
        )
        for g in rows
    )
    align: tuple[Align, ...] = (*(("right",) * 5), "left")
    return Table(header, body, align)


def guarantee_markdown(rows: Sequence[GuaranteeRow]) -> str:
    """The bound per q as a markdown table."""
    return markdown.table(guarantee_block(rows))


__all__ = [
    "COMPARISON_HEADER",
    "comparison_block",
    "exact_block",
    "exact_markdown",
    "exact_section",
    "guarantee_block",
    "guarantee_markdown",
    "guarantee_section",
    "markdown_table",
    "paper_cells",
    "paper_label",
    "pm",
    "reference_cells",
    "reference_markdown",
    "reference_section",
]
