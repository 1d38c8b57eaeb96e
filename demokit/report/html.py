"""Sections (:mod:`demokit.report.sections`) written as HTML: a report's ``index.html``.

Text is escaped. In paragraphs, list items and titles, markdown code spans
(between backticks) become ``<code>`` and markdown links (``[text](address)``)
become links; table cells are text alone, as they may hold data. The page
carries demokit's one style sheet (:mod:`demokit._style`) inline.

>>> inline("see `table.md` or [the JSON](summary.json) <here>")
'see <code>table.md</code> or <a href="summary.json">the JSON</a> &lt;here&gt;'
"""

from __future__ import annotations

import html
import re
from collections.abc import Sequence

from demokit._style import STYLE
from demokit.report.sections import Block, Bullets, Cell, Figure, Paragraph, Section, Table, cell

_INLINE = re.compile(r"`([^`]*)`|\[([^\]]*)\]\(([^)\s]*)\)")


def inline(text: str) -> str:
    """``text`` escaped for HTML, its code spans as ``<code>`` and its links as ``<a>``."""
    out, at = [], 0
    for m in _INLINE.finditer(text):
        out.append(html.escape(text[at : m.start()]))
        if m.group(1) is not None:
            out.append(f"<code>{html.escape(m.group(1))}</code>")
        else:
            out.append(f'<a href="{html.escape(m.group(3))}">{html.escape(m.group(2))}</a>')
        at = m.end()
    out.append(html.escape(text[at:]))
    return "".join(out)


def _cell(c: Cell, tag: str) -> str:
    swatch = ""
    if c.swatch is not None:
        swatch = (
            f"<span class='swatch demo' style='border-color:{html.escape(c.swatch.colour)}'></span>"
            if c.swatch.dashed
            else f"<span class='swatch' style='background:{html.escape(c.swatch.colour)}'></span>"
        )
    return f"<{tag}>{swatch}{html.escape(c.text)}</{tag}>"


def table(t: Table) -> str:
    """A ``<table>``: its header row, then one row a line."""
    css = "" if t.css_class is None else f" class='{html.escape(t.css_class)}'"
    head = "" if t.header is None else "<tr>" + "".join(_cell(Cell(h), "th") for h in t.header)
    rows = ["<tr>" + "".join(_cell(cell(c), "td") for c in row) + "</tr>\n" for row in t.rows]
    return f"<table{css}>" + (head + "</tr>\n" if head else "") + "".join(rows) + "</table>"


def block(b: Block) -> str:
    """One block as HTML."""
    if isinstance(b, Paragraph):
        return f"<p>{inline(b.text)}</p>"
    if isinstance(b, Bullets):
        return "<ul>" + "".join(f"<li>{inline(item)}</li>" for item in b.items) + "</ul>"
    if isinstance(b, Table):
        return table(b)
    if isinstance(b, Figure):
        return f'<img src="{html.escape(b.src)}" alt="{html.escape(b.alt)}">'
    raise TypeError(f"Expected a section block, got {type(b).__name__}")


def section(s: Section) -> str:
    """A section: its ``<h2>`` (none for the lead), then its blocks, one a line."""
    parts = [] if s.title is None else [f"<h2>{inline(s.title)}</h2>"]
    return "\n".join(parts + [block(b) for b in s.blocks]) + "\n"


def page(title: str, sections: Sequence[Section], facts: Sequence[tuple[str, str]] = ()) -> str:
    """A whole page: the title, the facts (a name-value list), then the sections."""
    e = html.escape
    about = "".join(f"<dt>{e(k)}</dt><dd>{e(v)}</dd>" for k, v in facts)
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{e(title)}</title><link rel='icon' href='data:,'>"
        f"<style>{STYLE}</style></head><body class='report'>\n"
        f"<h1>{e(title)}</h1>\n"
        + (f"<dl>{about}</dl>\n" if facts else "")
        + "".join(section(s) for s in sections)
        + "</body></html>\n"
    )


__all__ = ["block", "inline", "page", "section", "table"]
