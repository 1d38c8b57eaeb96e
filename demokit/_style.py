"""The one style sheet of demokit's web pages: the ``browse`` site and a report's page.

Rules both pages use come first; the rest apply to one page each, by the
class of its ``<body>``: ``site`` (every page of ``demokit browse``, which
links the sheet as ``style.css``) and ``report`` (a report's ``index.html``,
which carries it inline so that the folder stays its listed files).
"""

from __future__ import annotations

#: Both pages: the type, the colours, the name-value lists of facts, the swatches.
SHARED = """
body{font-family:system-ui,sans-serif;padding:0 1em;color:#1d232b}
dl{display:grid;grid-template-columns:max-content auto;gap:2px 1em;font-size:.9em}
dt{color:#555}dd{margin:0}
.swatch{display:inline-block}
"""

#: The browse site: a sortable table of episodes, the scatter, the episode timelines.
SITE = """
body.site{margin:1.5em auto;max-width:1200px}
.site h1{font-size:1.4em;margin-bottom:.2em}
.site .meta{color:#555;font-size:.9em;margin:.2em 0}
.site table{border-collapse:collapse;font-size:.85em;width:100%}
.site th,.site td{border-bottom:1px solid #ddd;padding:3px 6px;text-align:right;
white-space:nowrap}
.site th{background:#f2f4f7;cursor:pointer;position:sticky;top:0;user-select:none}
.site th.sorted-asc::after{content:" \\25B2"}.site th.sorted-desc::after{content:" \\25BC"}
.site td.text,.site th.text{text-align:left}
.site tr:hover td{background:#fff6df}
.site #filter{font-size:1em;padding:4px 8px;width:24em;margin:.6em 0}
.site svg text{font-size:11px;fill:#333}
.site .point{cursor:pointer}
.site .point:hover{stroke:#000;stroke-width:2}
.site .legend span{display:inline-block;margin-right:1.2em;font-size:.85em}
.site .swatch{width:10px;height:10px;border-radius:5px;margin-right:4px}
.site .charts{display:flex;flex-wrap:wrap;gap:1em}
.site .note{background:#f6f7f9;border-left:3px solid #bbb;padding:.4em .8em;font-size:.9em}
.site .timeline{display:flex;flex-wrap:wrap;gap:1.2em;align-items:flex-start;margin:.6em 0}
.site #frame{background-repeat:no-repeat;border:1px solid #ccc;background-color:#000}
.site .controls{display:flex;align-items:center;gap:.6em;margin:.4em 0}
.site #cursor{flex:1;min-width:14em}
.site #readouts{width:auto;font-size:.8em;font-variant-numeric:tabular-nums}
.site #readouts th,.site #readouts td{padding:1px 6px}
.site .frame-box{min-width:14em}
.site .frame-box .meta{font-size:.8em}
.site #readouts th{background:none;cursor:default;position:static;text-align:left;color:#555;
font-weight:normal}
.site #readouts td{text-align:left}
.site #readouts tr.group th{color:#1d232b;font-weight:600;padding-top:.5em}
.site .plot{margin:.3em 0}
.site .plot-title{font-size:.82em;color:#333;margin-left:64px}
.site .plot-title span{margin-left:1em}
.site .plot-area{position:relative;cursor:crosshair;user-select:none}
.site .plot-area canvas{display:block;width:100%}
.site .cursor{position:absolute;top:0;bottom:14px;width:0;border-left:1.5px solid #e4572e;
pointer-events:none}
"""

#: A report's page: ruled tables of numbers, the figures, code spans.
REPORT = """
body.report{max-width:1100px;margin:2em auto}
.report table{border-collapse:collapse}
.report td,.report th{border:1px solid #ccc;padding:4px 8px;text-align:right}
.report td:first-child,.report th:first-child{text-align:left}
.report table.settings td{text-align:left}
.report img{max-width:100%}
.report code{background:#f2f4f7;padding:0 3px;border-radius:3px}
.report .swatch{width:12px;height:12px;border-radius:2px;margin-right:6px;vertical-align:-1px}
.report .swatch.demo{border:2px dashed;width:8px;height:8px}
"""

#: The whole sheet.
STYLE = SHARED + SITE + REPORT

__all__ = ["REPORT", "SHARED", "SITE", "STYLE"]
