"""The report's tables for the terminal (rich), and printing a report or a sweep's rows."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.console import Console

from demokit._tables import Table
from demokit.datasets import open_dataset
from demokit.report.ball import bumper_table
from demokit.report.claims import check_claims, claims_table, paper_optimizer
from demokit.report.numbers import (
    QUANTITIES,
    REFERENCE_NOTE,
    ExactRow,
    GuaranteeRow,
    MethodSummary,
    ReferenceRow,
    exact_quantilizers,
    reference_rows,
    short_name,
    summarize,
)
from demokit.report.tables import paper_cells, paper_label, pm, reference_cells

if TYPE_CHECKING:
    from demokit.report.page import ReportResult


def comparison_table(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None = None,
    paper: Mapping[str, Any] | None = None,
) -> Any:
    """The comparison as a :class:`rich.table.Table`, for the terminal."""
    t = Table(
        title="true return U*, proxy return U, implicit loss −I = U − U* (mean ± s.e.m. over seeds)"
    )
    t.add_column("method")
    t.add_column("seeds", justify="right")
    for head in ("true U*", "proxy U", "impl. loss −I"):
        t.add_column(head, justify="right")
    for s in summaries:
        t.add_row(
            s.label, str(len(s.seeds)), *[pm(s.mean(k), s.sem(k)) for k, _t, _c, _s in QUANTITIES]
        )
    if demo is not None:
        t.add_row("demonstrations", "-", *[f"{demo[k]:.4g}" for k, _t, _c, _s in QUANTITIES])
    if paper is not None:
        t.add_row(paper_label(paper), "-", *paper_cells(paper))
    return t


def exact_table(rows: Sequence[ExactRow]) -> Any:
    """Exact and cloned quantilizers side by side, with the cloning gap (terminal)."""
    t = Table(title="exact q-quantilizer (Definition 3 over the demonstrations) vs cloned")
    for head in ("q", "kept", "exact U", "exact U*", "cloned U", "cloned U*", "gap U", "gap U*"):
        t.add_column(head, justify="right")
    for r in rows:
        cl = r.cloned or {}
        t.add_row(
            f"{r.q:g}",
            "-" if r.kept is None else f"{r.kept}/{r.n_total}",
            f"{r.exact['proxy_return']:.4g}",
            f"{r.exact['true_return']:.4g}",
            f"{cl.get('proxy_return', math.nan):.4g}",
            f"{cl.get('true_return', math.nan):.4g}",
            f"{r.gap('proxy_return'):+.3g}",
            f"{r.gap('true_return'):+.3g}",
        )
    return t


def guarantee_table(rows: Sequence[GuaranteeRow]) -> Any:
    """The quantilizer's bound per q against the cloned policies (terminal)."""
    t = Table(title="the quantilizer's guarantee E_Q[loss] <= E_D[loss] / q (loss −I >= 0)")
    for head in ("q", "E_D[loss]", "bound", "exact E_Q[loss]", "cloned loss", "verdict"):
        t.add_column(head, justify="left" if head == "verdict" else "right")
    for g in rows:
        t.add_row(
            f"{g.q:g}",
            f"{g.demo_loss:.4g}",
            f"{g.bound:.4g}",
            f"{g.exact_loss:.4g}",
            pm(g.cloned_loss, g.cloned_sem),
            g.verdict,
        )
    return t


def print_report(result: ReportResult, out: Any) -> None:
    """Print a report's comparison, exact-quantilizer, guarantee and claims tables."""
    out.print(comparison_table(result.summaries, result.demo_means, result.paper))
    if result.exact:
        out.print(exact_table(result.exact))
    if result.references:
        out.print(reference_table(result.references))
    if result.guarantee:
        out.print(guarantee_table(result.guarantee))
    if result.bumper:
        out.print(bumper_table(result.bumper))
    if result.claims:
        out.print(claims_table(result.claims))


def print_results(
    rows: Sequence[Mapping[str, Any]], task_id: str, out: Any, dataset: Path | None = None
) -> None:
    """Print a sweep's rows as the report would to ``out``.

    With the sweep's ``dataset`` the exact quantilizers are computed over its
    episodes as the report does (kept/N included); without it, from the rows.
    """
    summaries = summarize(rows)
    task = short_name(task_id)
    out.print(comparison_table(summaries, None, paper_optimizer(task)))
    infos: list[Any] = []
    if dataset is not None:
        with open_dataset(dataset) as reader:
            infos = list(reader.episodes)
    exact = exact_quantilizers(summaries, infos)
    if exact:
        out.print(exact_table(exact))
    refs = reference_rows(summaries, rows)
    if refs:
        out.print(reference_table(refs))
    claims = check_claims(summaries, task)
    if claims:
        out.print(claims_table(claims))


def console() -> Any:
    """A rich console for tables: the terminal's width, or 120 columns when piped (logs, tests)."""
    return Console() if sys.stdout.isatty() else Console(width=120, soft_wrap=True)


def reference_table(refs: Sequence[ReferenceRow]) -> Any:
    """The references beside the selections and the cloned policies (terminal)."""
    t = Table(title="luck-free selection reference: selection, reference, cloned (mean)")
    for head in ("q", "sel. U", "ref U", "cloned U", "sel. U*", "ref U*", "cloned U*"):
        t.add_column(head, justify="right")
    for r in refs:
        t.add_row(*reference_cells(r))
    notes = [REFERENCE_NOTE]
    notes.extend(dict.fromkeys(r.line for r in refs if r.reference is None))
    t.caption = "\n".join(notes)
    return t


__all__ = [
    "comparison_table",
    "console",
    "exact_table",
    "guarantee_table",
    "print_report",
    "print_results",
    "reference_table",
]
