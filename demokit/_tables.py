"""Terminal tables that never drop a character.

rich cuts a cell that does not fit its column with an ellipsis by default, so
in 80 columns, or in a log file, "-38.0217" could read "-38.02…". Every table
demokit prints is a :class:`Table`, whose columns fold a long cell onto the
next line instead, and no column gets narrower than its cells need up to
:data:`MIN_COLUMN` characters; a terminal narrower than that gets the table at
the width it needs (the terminal wraps the lines). A number wraps, it never
loses a digit.
"""

from __future__ import annotations

from typing import Any

from rich import table as _rich_table
from rich.console import Console, ConsoleOptions, RenderResult
from rich.text import Text

#: The narrowest a column is made while its cells are longer (they fold past it).
MIN_COLUMN = 10


class Table(_rich_table.Table):
    """A :class:`rich.table.Table` whose columns fold what does not fit (never an ellipsis).

    >>> import io
    >>> from rich.console import Console
    >>> t = Table("policy", "true U*")
    >>> t.add_row("mc-q0.1.pt", "-182.1±4.52")
    >>> console = Console(width=16, file=io.StringIO())
    >>> console.print(t)
    >>> "…" in console.file.getvalue()
    False

    Strings are plain text, never rich markup: a title such as
    ``E_Q[loss] <= E_D[loss] / q`` prints as typed.
    """

    def __init__(self, *headers: Any, **kwargs: Any) -> None:
        for key in ("title", "caption"):
            kwargs[key] = _plain(kwargs.get(key))
        super().__init__(*headers, **kwargs)

    def add_column(self, header: Any = "", *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("overflow", "fold")
        super().add_column(_plain(header), *args, **kwargs)

    def add_row(self, *cells: Any, **kwargs: Any) -> None:
        super().add_row(*(_plain(c) for c in cells), **kwargs)

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        longest = [
            max((_width(c) for c in [col.header, *col.cells]), default=1) for col in self.columns
        ]
        wanted = [min(max(n, 1), MIN_COLUMN) for n in longest]
        room = options.max_width - 1 - 3 * len(wanted)  # a border and padding per column
        if sum(wanted) > room:  # lay it out narrowly: no borders, then narrower columns
            self.box, self.show_edge = None, False
            room = options.max_width - 2 * len(wanted) - 1
        while sum(wanted) > room and max(wanted) > 1:
            wanted[wanted.index(max(wanted))] -= 1
        for column, n in zip(self.columns, wanted, strict=True):
            column.min_width = n if column.min_width is None else max(column.min_width, n)
        yield from super().__rich_console__(console, options)


def _plain(cell: Any) -> Any:
    """A string as plain text: ``E_D[loss]`` or a file named ``run[2].pt`` is not markup."""
    return Text(cell) if isinstance(cell, str) else cell


def _width(cell: Any) -> int:
    """The longest line of a cell as printed; 1 for what is not text."""
    if isinstance(cell, str):
        cell = Text(cell)
    if isinstance(cell, Text):
        return max((line.cell_len for line in cell.split()), default=1)
    return 1
