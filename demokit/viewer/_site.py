"""The static parts of the ``demokit browse`` site: its scripts (its style: :mod:`demokit._style`).

The pages carry their data in ``<script>`` tags (a page opened from disk may
not fetch files), and the scripts build the table, the scatter and the curves
with DOM calls only (``textContent``, never ``innerHTML`` of data).
"""

from __future__ import annotations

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
    const line = svgEl("line", {x1: sx(t), x2: sx(t), y1: box[1], y2: box[1] + box[3],
      stroke: D.q_colours[i], "stroke-dasharray": "5,4", "stroke-width": 1.5,
      class: "threshold", "data-q": q});
    const tip = svgEl("title");
    tip.textContent = D.selected[i];
    line.appendChild(tip);
    svg.appendChild(line);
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
    s.appendChild(document.createTextNode(D.selected[i] + (D.qs[i] < 1 ? " (dashed)" : "")));
    legend.appendChild(s);
  });
  if (D.qs.includes(1)) return;  // top 1 holds every episode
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
const T = E.length;
const LEFT = 64, RIGHT = 12, TOP = 6, BOTTOM = 18;
let cursor = 0, timer = null;

function resolveSeries() {
  const rew = E.plots[0].series, ret = E.plots[1].series;
  rew[2].values = rew[0].values.map((p, i) => {
    const u = rew[1].values[i];
    return p === null || u === null ? null : u - p;
  });
  for (let k = 0; k < 3; k++) {
    const out = [0];
    let sum = 0;
    for (const v of rew[k].values) {
      sum = v === null || sum === null ? null : sum + v;
      out.push(sum);
    }
    ret[k].values = out;
  }
}
function valueAt(plot, s, t) {
  if (plot.rows === "steps" && t >= T) return undefined;
  return s.values[t];
}
function show(v) {
  if (v === undefined) return "- (after the last step)";
  if (v === null) return "not finite";
  return String(v);
}
function actionName(s, v) {
  const names = E.action_names;
  const named = (s.key === "actions" && !E.action_index) || s.key === "channel:action_index";
  if (!named || typeof v !== "number" || !Number.isInteger(v) || v < 0 || v >= names.length)
    return null;
  return names[v];
}
function nearestIndex(t) {
  const kept = E.kept;
  let lo = 0, hi = kept.length;
  while (lo < hi) { const mid = (lo + hi) >> 1; if (kept[mid] < t) lo = mid + 1; else hi = mid; }
  if (lo === 0) return 0;
  if (lo === kept.length) return kept.length - 1;
  return t - kept[lo - 1] <= kept[lo] - t ? lo - 1 : lo;
}
function xOf(area, t) {
  const w = area.clientWidth - LEFT - RIGHT;
  return LEFT + (T > 0 ? t / T : 0) * w;
}
function drawPlot(plot, area, canvas) {
  const W = area.clientWidth, H = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, W, H);
  let lo = Infinity, hi = -Infinity;
  for (const s of plot.series) for (const v of s.values) {
    if (v === null) continue;
    if (v < lo) lo = v;
    if (v > hi) hi = v;
  }
  if (!isFinite(lo)) { lo = 0; hi = 1; }
  if (plot.bool) { lo = 0; hi = 1; }
  if (hi === lo) { const pad = Math.abs(hi) * 0.1 || 1; lo -= pad; hi += pad; }
  const pw = W - LEFT - RIGHT, ph = H - TOP - BOTTOM;
  const sy = v => TOP + ph - (v - lo) / (hi - lo) * ph;
  g.fillStyle = "#fbfbfc"; g.fillRect(LEFT, TOP, pw, ph);
  g.strokeStyle = "#ccc"; g.strokeRect(LEFT + 0.5, TOP + 0.5, pw, ph);
  g.font = "11px system-ui, sans-serif"; g.fillStyle = "#333";
  g.textAlign = "right"; g.textBaseline = "middle";
  const yt = plot.bool ? [0, 1] : niceTicks(lo, hi, ph > 80 ? 4 : 2);
  for (const t of yt) {
    g.strokeStyle = "#eee"; g.beginPath(); g.moveTo(LEFT, sy(t)); g.lineTo(LEFT + pw, sy(t));
    g.stroke(); g.fillText(fmt(t), LEFT - 5, sy(t));
  }
  g.textAlign = "center"; g.textBaseline = "top";
  for (const t of niceTicks(0, Math.max(T, 1), 10)) {
    if (t > T) continue;
    g.fillText(fmt(t), xOf(area, t), TOP + ph + 3);
  }
  for (const s of plot.series) {
    const vals = s.values, n = vals.length;
    g.strokeStyle = s.colour; g.fillStyle = s.colour; g.lineWidth = 1.4;
    if (plot.bool) {
      g.globalAlpha = 0.55;
      for (let i = 0; i < n; i++) {
        if (!vals[i]) continue;
        let j = i; while (j + 1 < n && vals[j + 1]) j++;
        const x0 = xOf(area, i), x1 = Math.max(x0 + 1, xOf(area, j + 1));
        g.fillRect(x0, TOP, x1 - x0, ph);
        i = j;
      }
      g.globalAlpha = 1;
      continue;
    }
    g.beginPath();
    let pen = false;
    if (n > 2 * pw) {  // many steps a pixel: each pixel column's lowest and highest value
      const cols = Math.max(1, Math.floor(pw));
      for (let c = 0; c < cols; c++) {
        const a = Math.floor(c / cols * n), b = Math.max(a + 1, Math.floor((c + 1) / cols * n));
        let mn = Infinity, mx = -Infinity;
        for (let i = a; i < b && i < n; i++) {
          const v = vals[i]; if (v === null) continue;
          if (v < mn) mn = v; if (v > mx) mx = v;
        }
        if (!isFinite(mn)) { pen = false; continue; }
        const x = LEFT + c + 0.5;
        if (pen) g.lineTo(x, sy(mn)); else g.moveTo(x, sy(mn));
        g.lineTo(x, sy(mx)); pen = true;
      }
    } else {
      for (let i = 0; i < n; i++) {
        const v = vals[i];
        if (v === null) { pen = false; continue; }
        const x = xOf(area, i), y = sy(v);
        if (!pen) g.moveTo(x, y);
        else if (plot.rows === "steps") g.lineTo(x, sy(vals[i - 1]));
        g.lineTo(x, y); pen = true;
        if (plot.rows === "steps" && i === n - 1) g.lineTo(xOf(area, i + 1), y);
      }
    }
    g.stroke();
  }
}
function buildPlots() {
  const holder = document.getElementById("plots");
  E.plots.forEach(plot => {
    const box = document.createElement("div");
    box.className = "plot"; box.id = "plot-" + plot.id;
    const head = document.createElement("div");
    head.className = "plot-title";
    head.appendChild(document.createTextNode(plot.title));
    if (plot.series.length > 1 || plot.bool) for (const s of plot.series) {
      const item = document.createElement("span");
      const sw = document.createElement("span");
      sw.className = "swatch"; sw.style.background = s.colour;
      item.appendChild(sw); item.appendChild(document.createTextNode(s.label));
      head.appendChild(item);
    }
    const area = document.createElement("div");
    area.className = "plot-area";
    const canvas = document.createElement("canvas");
    canvas.style.height = (plot.id === "rewards" || plot.id === "returns"
      || plot.series.length > 3 ? 120 : (plot.bool ? 44 : 72)) + "px";
    const line = document.createElement("div");
    line.className = "cursor";
    area.appendChild(canvas); area.appendChild(line);
    box.appendChild(head); box.appendChild(area);
    holder.appendChild(box);
    plot.area = area; plot.canvas = canvas; plot.line = line;
    const pick = ev => {
      const r = area.getBoundingClientRect(), w = r.width - LEFT - RIGHT;
      setCursor(Math.round((ev.clientX - r.left - LEFT) / w * T));
    };
    area.addEventListener("mousedown", ev => { stop(); pick(ev); });
    area.addEventListener("mousemove", ev => { if (ev.buttons === 1) pick(ev); });
  });
}
function redraw() {
  for (const p of E.plots) drawPlot(p, p.area, p.canvas);
  placeLines();
}
function placeLines() {
  for (const p of E.plots) p.line.style.left = xOf(p.area, cursor).toFixed(1) + "px";
}
const cells = [];
function addRow(body, label, key, get) {
  const tr = document.createElement("tr");
  const th = document.createElement("th"); th.textContent = label;
  const td = document.createElement("td"); td.dataset.key = key;
  tr.appendChild(th); tr.appendChild(td); body.appendChild(tr);
  cells.push([td, get]);
}
function addGroup(body, title) {
  const tr = document.createElement("tr"); tr.className = "group";
  const th = document.createElement("th"); th.colSpan = 2; th.textContent = title;
  tr.appendChild(th); body.appendChild(tr);
}
function buildReadouts() {
  const body = document.querySelector("#readouts tbody");
  addRow(body, "step", "step", t => `${t} of ${T}`);
  addRow(body, "frame shown", "frame",
    t => E.kept.length ? `observation ${E.kept[nearestIndex(t)]} (nearest of ${E.kept.length} kept)`
      : "none stored in this site");
  let grouped = true;
  const kinds = [["observations", "observation"], ["actions", "action"], ["channel:", "channels"]]
    .filter(([k]) => E.plots.some(p => p.series.length === 1 && p.series[0].key.startsWith(k)))
    .map(([, name]) => name);
  E.plots.forEach(plot => {
    if (plot.series.length > 1) addGroup(body, plot.title);
    else if (grouped) addGroup(body, kinds.join(", "));
    grouped = plot.series.length > 1;
    plot.series.forEach(s => addRow(body, plot.series.length > 1 ? s.label : plot.title, s.key,
      t => {
        const v = valueAt(plot, s, t), name = actionName(s, v);
        return name === null ? show(v) : `${name} (${v})`;
      }));
  });
  addGroup(body, "end flags and time");
  E.flags.forEach(s => addRow(body, s.label, s.key,
    t => show(t < T ? s.values[t] : undefined)));
}
function setCursor(t, remember = true) {
  t = Math.max(0, Math.min(T, Math.round(Number(t)) || 0));
  cursor = t;
  const slider = document.getElementById("cursor");
  if (Number(slider.value) !== t) slider.value = String(t);
  for (const [td, get] of cells) td.textContent = get(t);
  const frame = document.getElementById("frame");
  if (frame && E.sprite) {
    const j = nearestIndex(t), c = E.sprite.columns;
    const x = (j % c) * E.sprite.width, y = Math.floor(j / c) * E.sprite.height;
    frame.style.backgroundPosition = `${-x}px ${-y}px`;
    frame.dataset.frame = String(E.kept[j]);
  }
  placeLines();
  if (remember) history.replaceState(null, "", "#t=" + t);
}
function stop() {
  if (timer !== null) { clearInterval(timer); timer = null; }
  document.getElementById("play").textContent = "play";
}
function togglePlay() {
  if (timer !== null) { stop(); return; }
  if (cursor >= T) setCursor(0);
  document.getElementById("play").textContent = "pause";
  timer = setInterval(() => { if (cursor >= T) stop(); else setCursor(cursor + 1); },
    1000 / (E.fps || 30));
}
function onKey(ev) {
  if (ev.altKey || ev.ctrlKey || ev.metaKey) return;
  const slider = document.getElementById("cursor");
  const big = Math.max(1, Math.round(T / 10));
  const moves = {ArrowRight: ev.shiftKey ? 10 : 1, ArrowLeft: ev.shiftKey ? -10 : -1,
    PageDown: big, PageUp: -big};
  if (ev.target === slider && ev.key in moves) return;  // the slider moves itself
  if (ev.key in moves) setCursor(cursor + moves[ev.key]);
  else if (ev.key === "Home") setCursor(0);
  else if (ev.key === "End") setCursor(T);
  else if (ev.key === " " && ev.target.tagName !== "BUTTON") togglePlay();
  else return;
  if (ev.key !== " ") stop();
  ev.preventDefault();
}
function start() {
  resolveSeries();
  const frame = document.getElementById("frame");
  if (frame && E.sprite) {
    frame.style.width = E.sprite.width + "px"; frame.style.height = E.sprite.height + "px";
    frame.style.backgroundImage = `url("${E.sprite.src}")`;
  }
  buildPlots();
  buildReadouts();
  const slider = document.getElementById("cursor");
  slider.max = String(T);
  slider.addEventListener("input", () => { stop(); setCursor(slider.value); });
  document.getElementById("play").addEventListener("click", togglePlay);
  document.addEventListener("keydown", onKey);
  window.addEventListener("resize", redraw);
  const m = /^#t=(\\d+)$/.exec(location.hash);
  redraw();
  setCursor(m ? Number(m[1]) : 0, false);
}
start();
"""
