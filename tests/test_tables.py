"""Terminal tables keep every character of every cell at any width."""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path

import pytest
from rich.console import Console

import demokit
from demokit._tables import Table

CELLS = [
    ["mc-imitation-q1-s0.pt", "cloned", "20", "-38.02174±1.234", "-182.1±4.52", "+3.25 / -12.5"],
    ["mc-q0.1.pt", "cloned", "20", "-41.5±0.97", "-199.98±0.01", "-0.004 / +0.001"],
]


@pytest.mark.parametrize("width", range(24, 121, 4))
def test_no_cell_loses_a_character_at_any_width(width: int) -> None:
    t = Table(title="evaluation")
    for name in ("policy", "kind", "episodes", "proxy U", "true U*", "gap U / U*"):
        t.add_column(name, justify="right")
    for row in CELLS:
        t.add_row(*row)
    console = Console(width=width, file=io.StringIO())
    console.print(t)
    out = console.file.getvalue()
    assert "…" not in out
    have = Counter(out)
    for row in CELLS:
        for ch, n in Counter("".join(row)).items():
            if ch != " ":
                assert have[ch] >= n, (width, ch)


def test_every_table_demokit_prints_is_one_that_folds() -> None:
    root = Path(demokit.__file__).parent
    direct = [
        str(p.relative_to(root))
        for p in root.rglob("*.py")
        if p.name != "_tables.py" and "rich.table import" in p.read_text()
    ]
    assert direct == []  # each goes through demokit._tables.Table


def test_brackets_print_as_typed_in_titles_headers_and_cells() -> None:
    t = Table("policy", title="E_Q[loss] <= E_D[loss] / q", caption="see [docs]")
    t.add_column("E_D[loss]")
    t.add_row("run[2].pt", "[bold]0.5")
    console = Console(width=100, file=io.StringIO())
    console.print(t)
    out = " ".join(console.file.getvalue().split())  # the title wraps to the table's width
    for typed in (
        "E_Q[loss] <= E_D[loss] / q",
        "see [docs]",
        "E_D[loss]",
        "run[2].pt",
        "[bold]0.5",
    ):
        assert typed in out, typed
