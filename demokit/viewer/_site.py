"""The static parts of the ``demokit browse`` site: its style sheet and scripts.

The pages carry their data in ``<script>`` tags (a page opened from disk may
not fetch files), and the scripts build the table, the scatter and the curves
with DOM calls only (``textContent``, never ``innerHTML`` of data).
"""

from __future__ import annotations

STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;padding:0 1em;
color:#1d232b}
h1{font-size:1.4em;margin-bottom:.2em}
.meta{color:#555;font-size:.9em;margin:.2em 0}
table{border-collapse:collapse;font-size:.85em;width:100%}
th,td{border-bottom:1px solid #ddd;padding:3px 6px;text-align:right;white-space:nowrap}
th{background:#f2f4f7;cursor:pointer;position:sticky;top:0;user-select:none}
th.sorted-asc::after{content:" \\25B2"}th.sorted-desc::after{content:" \\25BC"}
td.text,th.text{text-align:left}
tr:hover td{background:#fff6df}
#filter{font-size:1em;padding:4px 8px;width:24em;margin:.6em 0}
svg text{font-size:11px;fill:#333}
.point{cursor:pointer}
.point:hover{stroke:#000;stroke-width:2}
.legend span{display:inline-block;margin-right:1.2em;font-size:.85em}
.swatch{display:inline-block;width:10px;height:10px;border-radius:5px;margin-right:4px}
.charts{display:flex;flex-wrap:wrap;gap:1em}
.note{background:#f6f7f9;border-left:3px solid #bbb;padding:.4em .8em;font-size:.9em}
dl{display:grid;grid-template-columns:max-content auto;gap:2px 1em;font-size:.9em}
dt{color:#555}dd{margin:0}
"""

#: Colours of the top-q sets, from the smallest q (most selective) up; the rest is grey.
Q_COLOURS = ("#d62728", "#ff7f0e", "#bcbd22", "#2ca02c", "#17becf", "#9467bd")
OTHER_COLOUR = "#8c96a5"

COMMON_JS = """
"use strict";
function svgEl(name, attrs) {
  const el = document.createElementNS("http://www.w3.org/2000/svg", name);
  for (const [k, v] of Object.entries(attrs || {})) el.setAttribute(k, v);
  return el;
}
function fmt(x) {
  if (x === null || x === undefined) return "-";
  if (typeof x !== "number") return String(x);
  return Math.abs(x) >= 1e5 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(3)
    : String(Number(x.toPrecision(5)));
}
function niceTicks(lo, hi, n) {
  if (!(hi > lo)) { hi = lo + 1; lo = lo - 1; }
  const raw = (hi - lo) / n, mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 5, 10].map(m => m * mag).find(s => s >= raw);
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9 * step; t += step) out.push(t);
  return out;
}
function axes(svg, box, xr, yr, xlabel, ylabel) {
  const [x0, y0, w, h] = box;
  const sx = v => x0 + (v - xr[0]) / (xr[1] - xr[0]) * w;
  const sy = v => y0 + h - (v - yr[0]) / (yr[1] - yr[0]) * h;
  svg.appendChild(svgEl("rect", {x: x0, y: y0, width: w, height: h, fill: "#fbfbfc",
    stroke: "#999"}));
  for (const t of niceTicks(xr[0], xr[1], 6)) {
    svg.appendChild(svgEl("line", {x1: sx(t), x2: sx(t), y1: y0, y2: y0 + h, stroke: "#eee"}));
    const lab = svgEl("text", {x: sx(t), y: y0 + h + 14, "text-anchor": "middle"});
    lab.textContent = fmt(t); svg.appendChild(lab);
  }
  for (const t of niceTicks(yr[0], yr[1], 5)) {
    svg.appendChild(svgEl("line", {x1: x0, x2: x0 + w, y1: sy(t), y2: sy(t), stroke: "#eee"}));
    const lab = svgEl("text", {x: x0 - 6, y: sy(t) + 4, "text-anchor": "end"});
    lab.textContent = fmt(t); svg.appendChild(lab);
  }
  const xl = svgEl("text", {x: x0 + w / 2, y: y0 + h + 32, "text-anchor": "middle"});
  xl.textContent = xlabel; svg.appendChild(xl);
  const yl = svgEl("text", {x: 14, y: y0 + h / 2, "text-anchor": "middle",
    transform: `rotate(-90 14 ${y0 + h / 2})`});
  yl.textContent = ylabel; svg.appendChild(yl);
  return [sx, sy];
}
function range(values) {
  let lo = Infinity, hi = -Infinity;
  for (const v of values) { if (v < lo) lo = v; if (v > hi) hi = v; }
  if (!isFinite(lo)) { lo = 0; hi = 1; }
  const pad = (hi - lo) * 0.05 || Math.abs(hi) * 0.05 || 1;
  return [lo - pad, hi + pad];
}
"""

INDEX_JS = """
const D = window.DEMOKIT;
const COLS = [
  {key: "episode_id", title: "episode", text: true},
  {key: "operator", title: "operator", text: true},
  {key: "source", title: "source", text: true},
  {key: "status", title: "status", text: true},
  {key: "end", title: "end", text: true},
  {key: "length", title: "length"},
  {key: "proxy_return", title: "proxy U"},
  {key: "true_return", title: "true U*"},
  {key: "implicit_return", title: "implicit I"},
  ...D.qs.map((q, i) => ({key: "q" + i, title: "top " + q, q: i})),
];
let sortKey = null, sortDir = 1;
function cell(row, col) {
  if (col.q !== undefined) return row.top[col.q] ? "yes" : "";
  return row[col.key];
}
function colour(row) {
  for (const i of D.q_order) if (row.top[i]) return D.q_colours[i];
  return D.other_colour;
}
function drawScatter() {
  const svg = document.getElementById("scatter");
  const W = 720, H = 420, box = [70, 14, W - 90, H - 60];
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const xr = range(D.episodes.map(r => r.proxy_return).concat(D.thresholds.filter(
    t => t !== null)));
  const yr = range(D.episodes.map(r => r.true_return));
  const [sx, sy] = axes(svg, box, xr, yr, "proxy return U", "true return U*");
  D.qs.forEach((q, i) => {
    const t = D.thresholds[i];
    if (t === null || q >= 1) return;
    svg.appendChild(svgEl("line", {x1: sx(t), x2: sx(t), y1: box[1], y2: box[1] + box[3],
      stroke: D.q_colours[i], "stroke-dasharray": "5,4", "stroke-width": 1.5}));
  });
  const order = D.episodes.map((r, i) => i).sort(
    (a, b) => (colour(D.episodes[a]) === D.other_colour ? 0 : 1)
      - (colour(D.episodes[b]) === D.other_colour ? 0 : 1));
  for (const i of order) {
    const r = D.episodes[i];
    const c = svgEl("circle", {cx: sx(r.proxy_return), cy: sy(r.true_return), r: 3.5,
      fill: colour(r), "fill-opacity": 0.75, class: "point", "data-episode": r.episode_id});
    const tip = svgEl("title");
    tip.textContent = `${r.episode_id}: proxy ${fmt(r.proxy_return)}, true ${fmt(r.true_return)}`;
    c.appendChild(tip);
    c.addEventListener("click", () => { window.location.href = r.page; });
    svg.appendChild(c);
  }
  const legend = document.getElementById("legend");
  D.q_order.forEach(i => {
    const s = document.createElement("span");
    const sw = document.createElement("span");
    sw.className = "swatch"; sw.style.background = D.q_colours[i];
    s.appendChild(sw);
    const t = D.thresholds[i];
    s.appendChild(document.createTextNode(
      `top ${D.qs[i]}` + (D.qs[i] < 1 && t !== null ? ` (proxy >= ${fmt(t)}, dashed)` : "")));
    legend.appendChild(s);
  });
  const s = document.createElement("span");
  const sw = document.createElement("span");
  sw.className = "swatch"; sw.style.background = D.other_colour;
  s.appendChild(sw); s.appendChild(document.createTextNode("in no top-q set"));
  legend.appendChild(s);
}
function buildHead() {
  const tr = document.getElementById("head");
  COLS.forEach(col => {
    const th = document.createElement("th");
    th.textContent = col.title;
    th.dataset.key = col.key;
    if (col.text) th.className = "text";
    th.addEventListener("click", () => {
      sortDir = sortKey === col.key ? -sortDir : (col.text ? 1 : -1);
      sortKey = col.key;
      renderRows();
    });
    tr.appendChild(th);
  });
}
function renderRows() {
  const needle = document.getElementById("filter").value.trim().toLowerCase();
  let rows = D.episodes;
  if (needle) rows = rows.filter(r => r.search.includes(needle));
  if (sortKey !== null) {
    const col = COLS.find(c => c.key === sortKey);
    rows = rows.slice().sort((a, b) => {
      const x = cell(a, col), y = cell(b, col);
      if (x === y) return a.index - b.index;
      return (x < y ? -1 : 1) * sortDir;
    });
  }
  for (const th of document.querySelectorAll("#head th")) {
    th.classList.toggle("sorted-asc", th.dataset.key === sortKey && sortDir > 0);
    th.classList.toggle("sorted-desc", th.dataset.key === sortKey && sortDir < 0);
  }
  const body = document.createElement("tbody");
  body.id = "rows";
  for (const r of rows) {
    const tr = document.createElement("tr");
    tr.dataset.episode = r.episode_id;
    COLS.forEach((col, j) => {
      const td = document.createElement("td");
      if (col.text) td.className = "text";
      if (j === 0) {
        const a = document.createElement("a");
        a.href = r.page; a.textContent = r.episode_id;
        td.appendChild(a);
      } else {
        const v = cell(r, col);
        td.textContent = typeof v === "number" ? fmt(v) : v;
      }
      tr.appendChild(td);
    });
    body.appendChild(tr);
  }
  document.getElementById("rows").replaceWith(body);
  document.getElementById("shown").textContent =
    `showing ${rows.length} of ${D.episodes.length} episodes`;
}
for (const r of D.episodes) {
  r.search = [r.episode_id, r.operator, r.source, r.status, r.end].join(" ").toLowerCase();
}
buildHead();
drawScatter();
document.getElementById("filter").addEventListener("input", renderRows);
renderRows();
"""

EPISODE_JS = """
const E = window.DEMOKIT_EPISODE;
function curve(id, values, label, colour) {
  const svg = document.getElementById(id);
  const W = 360, H = 230, box = [62, 10, W - 76, H - 52];
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const steps = E.steps;
  const xr = [0, Math.max(1, steps[steps.length - 1] || 1)];
  const [sx, sy] = axes(svg, box, xr, range(values), "step", label);
  const pts = values.map((v, i) => `${sx(steps[i]).toFixed(1)},${sy(v).toFixed(1)}`);
  svg.appendChild(svgEl("polyline", {points: pts.join(" "), fill: "none", stroke: colour,
    "stroke-width": 1.6}));
}
const proxy = E.proxy_so_far, truth = E.true_so_far;
curve("proxy", proxy, "proxy return so far", "#1f77b4");
curve("true", truth, "true return so far", "#2ca02c");
curve("implicit", truth.map((t, i) => t - proxy[i]), "implicit return so far", "#d62728");
"""
