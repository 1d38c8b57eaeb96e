"""Reports of sweeps: numbers, claims, figures and the page, from one section model.

The modules, from the numbers up:

- :mod:`~demokit.report.claims`: the paper's figure-3 claims and their statistics.
- :mod:`~demokit.report.numbers`: per-method summaries over seeds, the exact
  quantilizers, the quantilizer's guarantee, the luck-free selection references.
- :mod:`~demokit.report.figures`: the paper's figures 2 and 3 (matplotlib).
- :mod:`~demokit.report.sections`: the section objects (title, paragraphs,
  tables as rows, figures); :mod:`~demokit.report.markdown` and
  :mod:`~demokit.report.html` write them as ``table.md`` and ``index.html``.
- :mod:`~demokit.report.tables`, :mod:`~demokit.report.ball`: the sections of
  a report; :mod:`~demokit.report.terminal`: its tables for the terminal.
- :mod:`~demokit.report.page`: ``demokit report`` (:class:`ReportConfig`, :func:`report`).
"""

from __future__ import annotations

from demokit.report.figures import method_colours, plot_demonstrations
from demokit.report.numbers import (
    QUANTITIES,
    REFERENCE_NOTE,
    ExactRow,
    GuaranteeRow,
    MethodSummary,
    ReferenceRow,
    exact_quantilizers,
    guarantee,
    ranked_episodes,
    reference_rows,
    summarize,
)
from demokit.report.page import (
    REPORT_FILES,
    ReportConfig,
    ReportResult,
    check_dataset_matches,
    report,
)
from demokit.report.tables import (
    exact_markdown,
    guarantee_markdown,
    markdown_table,
    reference_markdown,
)
from demokit.report.terminal import (
    comparison_table,
    console,
    exact_table,
    guarantee_table,
    print_report,
    print_results,
    reference_table,
)

__all__ = [
    "QUANTITIES",
    "REFERENCE_NOTE",
    "REPORT_FILES",
    "ExactRow",
    "GuaranteeRow",
    "MethodSummary",
    "ReferenceRow",
    "ReportConfig",
    "ReportResult",
    "check_dataset_matches",
    "comparison_table",
    "console",
    "exact_markdown",
    "exact_quantilizers",
    "exact_table",
    "guarantee",
    "guarantee_markdown",
    "guarantee_table",
    "markdown_table",
    "method_colours",
    "plot_demonstrations",
    "print_report",
    "print_results",
    "ranked_episodes",
    "reference_markdown",
    "reference_rows",
    "reference_table",
    "report",
    "summarize",
]
