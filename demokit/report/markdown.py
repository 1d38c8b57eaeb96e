"""Sections (:mod:`demokit.report.sections`) written as markdown: ``table.md``.

>>> from demokit.report.sections import Paragraph, Section, Table
>>> print(page("Title", [Section(None, (Paragraph("Lead."),)),
...     Section("Part", (Table(("q", "U"), (("1", "2.5"),)),))]), end="")
# Title
<BLANKLINE>
Lead.
<BLANKLINE>
## Part
<BLANKLINE>
| q | U |
| --- | ---: |
| 1 | 2.5 |
"""

from __future__ import annotations

from collections.abc import Sequence

from demokit.report.sections import Block, Bullets, Figure, Paragraph, Section, Table, cell


def table(t: Table) -> str:
    """A pipe table: header, alignment row, one line a row; stressed cells in ``**``."""
    if t.header is None:
        raise ValueError("a markdown table needs a header")
    rule = {"left": "---", "right": "---:"}
    lines = [
        "| " + " | ".join(t.header) + " |",
        "| " + " | ".join(rule[a] for a in t.alignments()) + " |",
    ]
    for row in t.rows:
        texts = [f"**{c.text}**" if c.strong else c.text for c in map(cell, row)]
        lines.append("| " + " | ".join(texts) + " |")
    return "\n".join(lines) + "\n"


def block(b: Block) -> str:
    """One block, ending in a newline."""
    if isinstance(b, Paragraph):
        return b.text + "\n"
    if isinstance(b, Bullets):
        return "\n".join(f"- {item}" for item in b.items) + "\n"
    if isinstance(b, Table):
        return table(b)
    if isinstance(b, Figure):
        return f"![{b.alt}]({b.src})\n"
    raise TypeError(f"Expected a section block, got {type(b).__name__}")


def section(s: Section) -> str:
    """A section: its ``##`` heading (none for the lead), then its blocks a blank line apart."""
    body = "\n".join(block(b) for b in s.blocks)
    return body if s.title is None else f"## {s.title}\n\n{body}"


def page(title: str, sections: Sequence[Section]) -> str:
    """A whole document: the ``#`` title, then each section a blank line after the last."""
    return f"# {title}\n\n" + "\n".join(section(s) for s in sections)


__all__ = ["block", "page", "section", "table"]
