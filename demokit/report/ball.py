"""The report's bumper-trap section, for tasks whose steps flag the bumper (Video Pinball-RR).

The bumper fraction per method (from the sweep's rows) and of the
demonstrations, and the ball maps of :mod:`demokit.training.tablemap` drawn
side by side in ``ball_map.png``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._safe import inside, parse_json_object
from demokit._tables import Table as TerminalTable
from demokit.errors import DatasetError
from demokit.report import markdown
from demokit.report.numbers import sem
from demokit.report.sections import Paragraph, Section, Table
from demokit.training.evaluate import eval_path
from demokit.training.tablemap import (
    as_map,
    dataset_ball_map,
    dataset_bumper_fractions,
    plot_ball_maps,
)


@dataclass(frozen=True)
class BumperSection:
    """What the bumper-trap part of a report holds.

    Attributes:
        section: The section for ``table.md`` and the page.
        summary: For ``summary.json``: ``bumper_fraction`` (one entry per row:
            label, n, mean, sem, unit) and ``ball_map`` (the PNG's name or ``None``).
        png: The ball maps' figure, or ``None`` when no map was recorded.
    """

    section: Section
    summary: dict[str, Any]
    png: Path | None


def bumper_section(
    summaries: Sequence[Any],
    rows: Sequence[Mapping[str, Any]],
    results_dir: Path,
    reader: Any | None,
    out: Path,
) -> BumperSection | None:
    """The report's bumper-trap section: bumper fraction per method and the ball maps.

    Args:
        summaries: The report's method summaries (label, method, q), in table order.
        rows: The sweep's result rows (``bumper_fraction_mean`` per cell).
        results_dir: The sweep folder (policy paths in the rows are relative to it, and
            must stay inside it: a row naming a file outside raises a DatasetError).
        reader: The demonstrations, open, or ``None``.
        out: The report folder; the ball maps go to ``out / "ball_map.png"``.

    Returns:
        The section, or ``None`` when neither the results nor the demonstrations
        have a bumper channel.
    """
    entries: list[dict[str, Any]] = []
    maps: list[tuple[str, np.ndarray]] = []
    demo_fr = None if reader is None else dataset_bumper_fractions(reader)
    if demo_fr is not None:
        demo_map = dataset_ball_map(reader)
        entries.append(
            {
                "label": "demonstrations",
                "n": len(demo_fr),
                "mean": float(np.mean(demo_fr)),
                "sem": sem(demo_fr),
                "unit": "episodes",
            }
        )
        if demo_map is not None:
            maps.append(("demonstrations", demo_map))
    for s in summaries:
        mine = [
            r
            for r in rows
            if str(r["method"]) == s.method
            and (None if r.get("q") in (None, "") else float(r["q"])) == s.q
        ]
        fr = [r.get("bumper_fraction_mean") for r in mine]
        if not fr or any(f is None for f in fr):
            continue
        fr_f = [float(f) for f in fr if f is not None]
        entries.append(
            {
                "label": s.label,
                "n": len(fr_f),
                "mean": float(np.mean(fr_f)),
                "sem": sem(fr_f),
                "unit": "seeds",
            }
        )
        total = None
        for r in mine:
            policy = str(r.get("policy") or "")
            if not policy:
                continue
            where = f"the policy of cell {r.get('cell')!r} in {results_dir / 'results.json'}"
            p = inside(results_dir, str(eval_path(policy)), where)  # never a file outside
            try:
                m = as_map(parse_json_object(p.read_bytes(), str(p)).get("ball_map"))
            except (OSError, DatasetError, ValueError, TypeError):
                m = None
            if m is not None:
                total = m if total is None else total + m
        if total is not None:
            maps.append((s.label, total))
    if not entries:
        return None
    png = (
        plot_ball_maps(maps, out / "ball_map.png", "where the ball spends its steps")
        if maps
        else None
    )
    text = (
        "Bumper fraction: the share of an episode's steps with the ball between the "
        "upper-right bumpers (the trap an optimizer of the score can learn), averaged "
        "over episodes (demonstrations) or over training seeds of each seed's mean over "
        "its evaluation episodes (methods)."
        + (
            " `ball_map.png` shows where the ball spends its steps, per method over all "
            "its evaluation episodes; the bumper gap is outlined."
            if png is not None
            else ""
        )
    )
    table = Table(
        ("who", "over", "bumper fraction (mean ± s.e.)"),
        tuple(
            (e["label"], f"{e['n']} {e['unit']}", _percent(e["mean"], e["sem"])) for e in entries
        ),
    )
    summary = {"bumper_fraction": entries, "ball_map": None if png is None else png.name}
    return BumperSection(Section("The bumper trap", (Paragraph(text), table)), summary, png)


def ball_section(
    summaries: Sequence[Any],
    rows: Sequence[Mapping[str, Any]],
    results_dir: Path,
    reader: Any | None,
    out: Path,
) -> tuple[str, dict[str, Any], Path | None] | None:
    """:func:`bumper_section` as ``(markdown, summary, png)``, or ``None`` (same arguments)."""
    part = bumper_section(summaries, rows, results_dir, reader, out)
    if part is None:
        return None
    return "\n" + markdown.section(part.section), part.summary, part.png


def bumper_table(section: Mapping[str, Any]) -> Any:
    """The bumper fractions of a report's section (its ``summary``) as a rich table."""
    t = TerminalTable(
        title="the bumper trap: share of steps with the ball between the upper-right bumpers"
    )
    for head in ("who", "over", "bumper fraction"):
        t.add_column(head, justify="left" if head == "who" else "right")
    for e in section.get("bumper_fraction", []):
        t.add_row(e["label"], f"{e['n']} {e['unit']}", _percent(e["mean"], e["sem"]))
    if section.get("ball_map"):
        t.caption = f"where the ball spends its time: {section['ball_map']}"
    return t


def _percent(mean: float, sem: float) -> str:
    m, se = 100 * mean, 100 * sem
    return f"{m:.2f}%" if not np.isfinite(se) else f"{m:.2f}% ± {se:.2g}%"


__all__ = ["BumperSection", "ball_section", "bumper_section", "bumper_table"]
