"""The report's section model: what a section says, whatever it is written as.

A report is a list of :class:`Section` objects; :mod:`demokit.report.markdown`
and :mod:`demokit.report.html` write the same sections as ``table.md`` and as
``index.html``. A section has a title and blocks in order: paragraphs
(:class:`Paragraph`, where text between backticks is code), tables
(:class:`Table`, rows of cells), bulleted lists (:class:`Bullets`) and figures
(:class:`Figure`).

>>> s = Section("Numbers", (Paragraph("Two rows."), Table(("a", "b"), (("1", "2"),))))
>>> [type(b).__name__ for b in s.blocks]
['Paragraph', 'Table']
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

#: How a table's column is aligned in markdown.
Align = Literal["left", "right"]


@dataclass(frozen=True)
class Swatch:
    """A method's colour beside its name (HTML only): filled, or dashed for the demonstrations."""

    colour: str
    dashed: bool = False


@dataclass(frozen=True)
class Cell:
    """One table cell: its text, whether it is stressed, and an optional swatch."""

    text: str
    strong: bool = False
    swatch: Swatch | None = None


@dataclass(frozen=True)
class Paragraph:
    """A paragraph of text; text between backticks is code."""

    text: str


@dataclass(frozen=True)
class Bullets:
    """A bulleted list, one item a line."""

    items: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    """A table: its header, its rows of cells (plain strings or :class:`Cell`).

    Attributes:
        header: The column titles; ``None`` for a table of name-value rows
            without one (HTML only: markdown needs a header).
        rows: The rows, each a tuple of cells.
        align: Each column's alignment; default: the first left, the others right.
        css_class: The HTML table's class, if any.
    """

    header: tuple[str, ...] | None
    rows: tuple[tuple[str | Cell, ...], ...]
    align: tuple[Align, ...] | None = None
    css_class: str | None = None

    def alignments(self) -> tuple[Align, ...]:
        n = len(self.header) if self.header is not None else len(self.rows[0]) if self.rows else 0
        if self.align is not None:
            return self.align
        return tuple("left" if i == 0 else "right" for i in range(n))


@dataclass(frozen=True)
class Figure:
    """An image of the report's folder, with its alternative text."""

    src: str
    alt: str


Block = Paragraph | Bullets | Table | Figure


@dataclass(frozen=True)
class Section:
    """A titled part of a report: its blocks in order (``title=None``: the page's lead)."""

    title: str | None
    blocks: tuple[Block, ...]


def cell(value: str | Cell) -> Cell:
    """``value`` as a :class:`Cell` (a string is a plain cell)."""
    return value if isinstance(value, Cell) else Cell(value)


__all__ = [
    "Align",
    "Block",
    "Bullets",
    "Cell",
    "Figure",
    "Paragraph",
    "Section",
    "Swatch",
    "Table",
    "cell",
]
