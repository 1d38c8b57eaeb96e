"""The report's section model: markdown and HTML written from the same sections."""

from __future__ import annotations

import re

from demokit._style import STYLE
from demokit.report import html, markdown
from demokit.report.claims import Claim, claims_section
from demokit.report.numbers import MethodSummary, ReferenceRow
from demokit.report.sections import Bullets, Cell, Figure, Paragraph, Section, Swatch, Table
from demokit.report.tables import comparison_block, reference_section


def _summary(label: str, q: float | None, true: tuple[float, ...]) -> MethodSummary:
    proxy = tuple(t + 10.0 for t in true)
    values = {
        "true_return": true,
        "proxy_return": proxy,
        "implicit_loss": tuple(p - t for p, t in zip(proxy, true, strict=True)),
    }
    method = "quantilizer" if q is not None else "tileq"
    return MethodSummary(method, label, q, tuple(range(len(true))), values)


def _md_cells(md: str) -> list[list[str]]:
    rows = [line.strip("|").split("|") for line in md.splitlines() if line.startswith("|")]
    cells = [[c.strip().replace("**", "") for c in r] for r in rows]
    return [r for r in cells if not all(set(c) <= set("-:") for c in r)]


def _html_cells(page: str) -> list[list[str]]:
    rows = re.findall(r"<tr>(.*?)</tr>", page, re.S)
    return [
        [re.sub(r"<[^>]+>", "", c) for c in re.findall(r"<t[hd]>(.*?)</t[hd]>", r, re.S)]
        for r in rows
    ]


def test_markdown_and_html_hold_the_same_tables_and_titles() -> None:
    import html as std_html

    summaries = [
        _summary("imitation", 1.0, (-120.0, -110.0)),
        _summary("Q-learning", None, (-200.0,)),
    ]
    demo = {"true_return": -150.0, "proxy_return": -60.0, "implicit_loss": 90.0}
    claims = [Claim("k", "the optimizer games", "proxy +3 ± 1 (df 2.0)", "holds")]
    refs = [ReferenceRow(1.0, None, None, {"proxy_return": 1.0, "true_return": 2.0}, "none here")]
    sections = [
        Section(None, (Paragraph("Task `t`."), comparison_block(summaries, demo, None))),
        reference_section(refs),
        claims_section(claims),
    ]
    md = markdown.page("T", sections)
    page = html.page("T", sections, [("task", "t")])
    assert _md_cells(md) == [[std_html.unescape(c) for c in r] for r in _html_cells(page)]
    titles = re.findall(r"^## (.*)$", md, re.M)
    assert titles == [std_html.unescape(t) for t in re.findall(r"<h2>(.*?)</h2>", page)]
    assert titles == ["Luck-free selection reference", "The paper's claims"]
    assert "| **holds** |" in md and "<li>q = 1: none here</li>" in page
    assert "Task <code>t</code>." in page and "Task `t`." in md


def test_swatches_and_figures_and_no_markup_from_cells() -> None:
    t = Table(
        ("who", "value"),
        (
            (Cell("a <b>", swatch=Swatch("#123456")), "`x`"),
            (Cell("d", swatch=Swatch("#abc", True)), "1"),
        ),
    )
    s = Section("Part", (t, Figure("f.png", "a figure"), Bullets(("one `c`",))))
    out = html.section(s)
    assert "<td><span class='swatch' style='background:#123456'></span>a &lt;b&gt;</td>" in out
    assert "<span class='swatch demo' style='border-color:#abc'></span>d" in out
    assert "<td>`x`</td>" in out  # a cell is data: its backticks stay text
    assert '<img src="f.png" alt="a figure">' in out and "<li>one <code>c</code></li>" in out
    md = markdown.section(s)
    assert md.startswith("## Part\n\n| who | value |\n| --- | ---: |\n| a <b> | `x` |\n")
    assert "![a figure](f.png)" in md and "- one `c`" in md


def test_the_report_page_and_the_browse_site_share_one_style_sheet() -> None:
    page = html.page("T", [Section(None, (Paragraph("p"),))])
    assert f"<style>{STYLE}</style>" in page and "<body class='report'>" in page
    assert ".report td" in STYLE and ".site th" in STYLE
    from demokit.viewer.browse import _page

    assert "<body class='site'>" in _page("T", "body", [])
