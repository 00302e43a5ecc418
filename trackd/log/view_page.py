"""The run viewer's page: one HTML file with its CSS, its script and its data inline.

Nothing is fetched when it opens (no CDN, no font, no server): a robot's or a laptop's browser
shows it offline from ``file://``. The data is the JSON document of trackd.log.view in a
``<script type="application/json" id="trackd-data">`` element, so that a test (or a person) can
read it back exactly. Drawing is plain canvas 2D.
"""

from __future__ import annotations

import html
import json
from typing import Any

_CSS = """
body{font:13px/1.4 system-ui,sans-serif;margin:0;color:#222;background:#fafafa}
header{padding:8px 14px;background:#263238;color:#fff}header h1{font-size:16px;margin:0}
main{padding:8px 14px}table{border-collapse:collapse;width:100%;background:#fff}
th,td{border-bottom:1px solid #ddd;padding:3px 6px;text-align:left;vertical-align:top}
tr.run{cursor:pointer}tr.run:hover{background:#eef}tr.run.selected{background:#dde6ff}
.ok{color:#1b5e20;font-weight:600}.bad{color:#b71c1c;font-weight:600}.muted{color:#777}
#controls{display:flex;gap:10px;align-items:center;margin:10px 0}#scrub{flex:1}
#plots{position:relative;background:#fff;border:1px solid #ccc}
#plots canvas{display:block;width:100%}
#cursor{position:absolute;top:0;bottom:0;width:0;border-left:2px solid #e31a1c;pointer-events:none}
#readout{font-family:ui-monospace,monospace;white-space:pre;background:#fff;border:1px solid #ccc;padding:6px;
min-height:7em}
#side{display:grid;grid-template-columns:1fr 1fr;gap:10px;margin-top:10px}
span.sw{display:inline-block;width:12px;height:12px;margin:0 4px 0 10px;vertical-align:middle;
border:1px solid #999}
#pathbox{margin-top:8px}#pathbox canvas{display:block;width:100%;background:#fff;border:1px solid #ccc}
.cut-ok{color:#1b5e20}.cut-no{color:#b71c1c}code{background:#eee;padding:1px 3px}
button{font:inherit}
"""

_JS = r"""
'use strict';
const D = JSON.parse(document.getElementById('trackd-data').textContent);
const P = D.palette;
const LABELS = {yaw_rel_deg: 'yaw − ref (°)', pitch_deg: 'pitch (°)', roll_deg: 'roll (°)', distance_cm: 'distance (cm)'};
const PLOT_H = 92, STRIP_H = 26, LEFT = 70, RIGHT = 10;
let run = null, k = 0, cutA = null, cutB = null;
const $ = (id) => document.getElementById(id);
const fmt = (v, d = 2) => (v === null || v === undefined) ? '—' : Number(v).toFixed(d);
function colour(a) { return (run && run.action_colours[String(a)]) || P.actions[String(a)] || '#777'; }
function name(a) { return (a === null || a === undefined) ? 'none' : (run.action_names[String(a)] || String(a)); }

function listRuns() {
  const body = $('runs');
  D.runs.forEach((r, i) => {
    const tr = document.createElement('tr');
    tr.className = 'run'; tr.dataset.index = i;
    const cls = !r.outcome ? '' : r.outcome.outcome === 'delivered' ? 'ok' : r.outcome.outcome === 'stopped' ? 'muted' : 'bad';
    const out = r.outcome ? `<span class="${cls}">${esc(r.outcome.outcome)}</span>` +
      ` <span class="muted">${esc(r.outcome.reason)}</span>` : '<span class="muted">no outcome in the log</span>';
    const marks = r.marks.map(m => `${fmt(m.t_s)} s “${esc(m.label)}”`).join(', ') || '<span class="muted">none</span>';
    const idle = r.idle_spans.map(s => `${fmt(s[0])}–${fmt(s[1])}`).join(', ');
    tr.innerHTML = `<td>${esc(r.name)}</td><td>${out}</td><td>${fmt(r.duration_s, 1)} s</td><td>${marks}</td>` +
      `<td>${r.idle_spans.length} ${idle ? '<span class="muted">(' + idle + ' s)</span>' : ''}</td>` +
      `<td>${r.skipped ? '<span class="bad">' + esc(r.skipped) + '</span>' : '<span class="muted">nothing skipped</span>'}</td>`;
    tr.addEventListener('click', () => select(i));
    body.appendChild(tr);
  });
}
function esc(s) { return String(s).replace(/[&<>"]/g, c => ({'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;'}[c])); }

function select(i) {
  run = D.runs[i]; k = 0; cutA = cutB = null;
  document.querySelectorAll('tr.run').forEach(tr => tr.classList.toggle('selected', Number(tr.dataset.index) === i));
  $('title').textContent = run.name;
  const s = $('scrub'); s.max = Math.max(0, run.ticks.t.length - 1); s.value = 0;
  $('legend').innerHTML = 'applied action:' + Object.keys(run.action_names).map(a =>
    `<span class="sw" style="background:${colour(a)}"></span>${esc(run.action_names[a])}`).join('') +
    ' <span class="sw" style="background:#2e7d32;opacity:.5"></span>a cut is allowed (idle)';
  drawPlots(); drawPath(); scrub(0);
}

function xOf(t, w) { return LEFT + (w - LEFT - RIGHT) * (run.duration_s > 0 ? t / run.duration_s : 0); }
function tOf(x, w) { return Math.max(0, Math.min(run.duration_s, (x - LEFT) / (w - LEFT - RIGHT) * run.duration_s)); }

function drawPlots() {
  const box = $('plots'); box.querySelectorAll('canvas').forEach(c => c.remove());
  const w = box.clientWidth || 900, T = run.ticks;
  const rows = run.features.map((f, j) => ({label: LABELS[f] || f, ys: T.obs[j], h: PLOT_H}));
  rows.push({label: 'cut allowed', h: STRIP_H, cuts: true});
  rows.push({label: 'applied', h: STRIP_H, strip: true});
  for (const row of rows) {
    const c = document.createElement('canvas'); c.width = w; c.height = row.h; box.insertBefore(c, $('cursor'));
    const g = c.getContext('2d');
    g.font = '11px system-ui'; g.fillStyle = '#fff'; g.fillRect(0, 0, w, row.h);
    if (!row.cuts) for (const [a, b, id] of run.bands) {
      g.globalAlpha = row.strip ? 0.9 : P.action_alpha; g.fillStyle = colour(id);
      g.fillRect(xOf(a, w), 0, Math.max(1, xOf(b, w) - xOf(a, w)), row.h);
    }
    g.globalAlpha = 1;
    if (row.cuts) for (const [a, b] of run.cuts) {
      g.fillStyle = 'rgba(46,125,50,0.5)'; g.fillRect(xOf(a, w), 3, Math.max(2, xOf(b, w) - xOf(a, w)), row.h - 6);
    }
    if (row.ys) {
      const vals = row.ys.filter(v => v !== null);
      let lo = Math.min(...vals), hi = Math.max(...vals);
      if (!vals.length) { lo = 0; hi = 1; } if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
      const yOf = v => row.h - 6 - (row.h - 12) * (v - lo) / (hi - lo);
      g.strokeStyle = P.signal; g.lineWidth = 1.2; g.beginPath(); let pen = false;
      T.t.forEach((t, i) => { const v = row.ys[i]; if (v === null) { pen = false; return; }
        if (pen) g.lineTo(xOf(t, w), yOf(v)); else g.moveTo(xOf(t, w), yOf(v)); pen = true; });
      g.stroke();
      g.fillStyle = '#555'; g.textAlign = 'right'; g.fillText(fmt(hi, 1), LEFT - 4, 12);
      g.fillText(fmt(lo, 1), LEFT - 4, row.h - 4); g.textAlign = 'left';
    }
    const ends = [];  // per label row, where its last label ends: close marks stack, never overlap
    for (const e of run.events) {
      const col = P.events[e.kind]; if (!col) continue;
      const x = xOf(e.t_s, w);
      g.strokeStyle = col; g.lineWidth = 1; g.beginPath(); g.moveTo(x, 0); g.lineTo(x, row.h); g.stroke();
      if (row === rows[0]) {
        const text = e.kind === 'mark' ? 'mark: ' + e.message : e.kind;
        let line = ends.findIndex(end => end < x); if (line < 0) { line = ends.length; ends.push(0); }
        ends[line] = x + 6 + g.measureText(text).width;
        g.fillStyle = col; g.fillText(text, x + 3, 11 + 12 * line);
      }
    }
    g.fillStyle = '#222'; if (row.ys) g.fillText(row.label, LEFT + 4, row.h - 6); else g.fillText(row.label, 2, row.h / 2 + 4);
    g.strokeStyle = '#ccc'; g.strokeRect(LEFT, 0, w - LEFT - RIGHT, row.h);
    c.addEventListener('click', ev => { const r = c.getBoundingClientRect();
      scrubTo(tOf((ev.clientX - r.left) * (c.width / r.width), w)); });
  }
}

function scrubTo(t) {
  const T = run.ticks.t; let best = 0;
  for (let i = 0; i < T.length; i++) if (Math.abs(T[i] - t) < Math.abs(T[best] - t)) best = i;
  $('scrub').value = best; scrub(best);
}

function cutVerdict(t) {
  for (const [a, b] of run.cuts) if ((t > a || (a === 0 && t >= 0)) && t <= b + 1e-9) return {ok: true};
  // --snap: the nearest idle tick (the nearer end of an idle span; the earlier one on a tie).
  let best = null;
  for (const [a, b] of run.idle_spans) for (const c of [a, b])
    if (best === null || Math.abs(c - t) < Math.abs(best - t) || (Math.abs(c - t) === Math.abs(best - t) && c < best)) best = c;
  return {ok: false, snap: best};
}

function scrub(i) {
  if (!run) return;
  k = Math.max(0, Math.min(Number(i), run.ticks.t.length - 1));
  const T = run.ticks, t = T.t.length ? T.t[k] : 0, box = $('plots');
  const w = box.clientWidth || 900, c = box.querySelector('canvas');
  const x = xOf(t, w) * (c ? c.getBoundingClientRect().width / c.width : 1);
  $('cursor').style.left = x + 'px'; $('cursor').dataset.t = t;
  const v = cutVerdict(t);
  const cut = v.ok ? '<span class="cut-ok">a cut here is allowed: the robot is idle</span>' :
    `<span class="cut-no">no cut here: not idle</span>` + (v.snap === null ? ' (and no idle state in this run)' :
      `; --snap moves it to ${fmt(v.snap)} s (${v.snap - t >= 0 ? '+' : ''}${fmt(v.snap - t)} s)`);
  $('readout').innerHTML = T.t.length ? esc(`t ${fmt(t)} s   tick ${k}   mode ${T.mode[k]}   source ${T.source[k]}\n` +
    `applied  ${name(T.applied[k])}\nproposed ${name(T.proposed[k])}\n` +
    run.features.map((f, j) => `${(LABELS[f] || f).padEnd(15)} ${fmt(T.obs[j][k])}`).join('\n')) + '\n' + cut :
    'this run has no ticks';
  drawRobot(k); showCut();
}

let pathGeom = null;
function drawPath() {
  const box = $('pathbox'), c = $('path');
  if (!run.course || !run.path_xy) { box.style.display = run.path_note ? '' : 'none';
    $('pathnote').textContent = run.path_note || ''; c.style.display = 'none'; pathGeom = null; return; }
  box.style.display = ''; c.style.display = ''; $('pathnote').textContent = run.path_note || '';
  const C = run.course, w = c.width = box.clientWidth || 600, pad = 10;
  const s = (w - 2 * pad) / (C.length_m + 0.2), h = c.height = Math.round(2 * C.half_width_m * s + 2 * pad);
  const X = x => pad + x * s, Y = y => h / 2 - y * s;
  pathGeom = {X, Y, s};
  const g = c.getContext('2d'); g.clearRect(0, 0, w, h);
  g.strokeStyle = '#000'; g.strokeRect(X(0), Y(C.half_width_m), C.length_m * s, 2 * C.half_width_m * s);
  for (const f of C.features) {
    g.fillStyle = P.features[f.kind] || '#888'; g.strokeStyle = g.fillStyle;
    if (f.rect) { g.globalAlpha = 0.18; g.fillRect(X(f.rect[0]), Y(f.rect[1] + f.rect[3]), f.rect[2] * s, f.rect[3] * s); }
    else if (f.polygon) { g.globalAlpha = 0.6; g.beginPath(); f.polygon.forEach(([px, py], i) => i ? g.lineTo(X(px), Y(py)) : g.moveTo(X(px), Y(py))); g.fill(); }
    else if (f.x !== undefined) { g.globalAlpha = 0.9; g.setLineDash([3, 3]); g.beginPath(); g.moveTo(X(f.x), Y(C.half_width_m)); g.lineTo(X(f.x), Y(-C.half_width_m)); g.stroke(); g.setLineDash([]); }
    g.globalAlpha = 1;
  }
  g.fillStyle = P.features.door; g.fillRect(X(C.wall_x) - 2, Y(C.half_width_m), 4, 2 * C.half_width_m * s);
  const p = run.path_xy; g.lineWidth = 3;
  for (let i = 1; i < p.x.length; i++) { g.strokeStyle = colour(run.ticks.applied[i - 1]); g.beginPath();
    g.moveTo(X(p.x[i - 1]), Y(p.y[i - 1])); g.lineTo(X(p.x[i]), Y(p.y[i])); g.stroke(); }
  g.lineWidth = 1;
  $('pathlegend').innerHTML = 'course: ' + esc(C.name) + ' ' + [...new Set(C.features.map(f => f.kind)), 'door'].map(kd =>
    `<span class="sw" style="background:${P.features[kd]}"></span>${esc(P.feature_labels[kd] || kd)}`).join('');
  pathGeom.base = g.getImageData(0, 0, w, h);
}
function drawRobot(i) {
  if (!pathGeom || !run.path_xy) return;
  const c = $('path'), g = c.getContext('2d'), p = run.path_xy, j = Math.min(i, p.x.length - 1);
  g.putImageData(pathGeom.base, 0, 0);
  const x = pathGeom.X(p.x[j]), y = pathGeom.Y(p.y[j]), a = -p.yaw_deg[j] * Math.PI / 180;
  g.fillStyle = P.cursor; g.beginPath(); g.arc(x, y, 6, 0, 2 * Math.PI); g.fill();
  g.strokeStyle = P.cursor; g.lineWidth = 2; g.beginPath(); g.moveTo(x, y); g.lineTo(x + 16 * Math.cos(a), y + 16 * Math.sin(a)); g.stroke();
  c.dataset.robot = `${p.x[j].toFixed(3)},${p.y[j].toFixed(3)}`;
}

function showCut() {
  const t = run.ticks.t.length ? run.ticks.t[k] : 0;
  const parts = [];
  for (const [label, v] of [['start', cutA], ['end', cutB]]) if (v !== null) {
    const verdict = cutVerdict(v); parts.push(`${label} ${fmt(v)} s: ${verdict.ok ? 'idle, accepted' : 'not idle' +
      (verdict.snap === null ? '' : `, --snap moves it to ${fmt(verdict.snap)} s`)}`);
  }
  let cmd = '';
  if (cutA !== null && cutB !== null && cutA < cutB) {
    const snap = [cutA, cutB].some(v => !cutVerdict(v).ok) ? ' --snap' : '';
    cmd = `trackd learn edit ${run.path} --cut ${fmt(cutA)}:${fmt(cutB)}${snap} -o edited.tdlog`;
  }
  $('cut').innerHTML = (parts.length ? esc(parts.join('; ')) : 'set a span to cut with the buttons, at the cursor (' + fmt(t) + ' s)') +
    (cmd ? '<br><code id="cutcmd">' + esc(cmd) + '</code>' : '');
}

window.addEventListener('DOMContentLoaded', () => {
  listRuns();
  $('scrub').addEventListener('input', ev => scrub(ev.target.value));
  $('prev').addEventListener('click', () => { $('scrub').value = k - 1; scrub(k - 1); });
  $('next').addEventListener('click', () => { $('scrub').value = k + 1; scrub(k + 1); });
  $('seta').addEventListener('click', () => { cutA = run.ticks.t[k]; showCut(); });
  $('setb').addEventListener('click', () => { cutB = run.ticks.t[k]; showCut(); });
  window.addEventListener('resize', () => { if (run) { drawPlots(); drawPath(); scrub(k); } });
  if (D.runs.length) select(0);
  window.trackdView = {select, scrub, scrubTo, cutVerdict, run: () => run,
    state: () => ({run: run && run.name, k, t: run && run.ticks.t[k]})};
  document.body.dataset.ready = '1';
});
"""

_BODY = """
<header><h1>trackd run viewer <span class="muted" style="color:#b0bec5">trackd {version}, {count} run(s)</span></h1></header>
<main>
<table><thead><tr><th>run</th><th>outcome</th><th>duration</th><th>marks</th><th>idle spans (a cut may go there)</th>
<th>damage</th></tr></thead><tbody id="runs"></tbody></table>
<h2 id="title" style="font-size:15px;margin:12px 0 4px"></h2>
<div id="legend"></div>
<div id="controls"><button id="prev" title="previous tick">◀</button>
<input id="scrub" type="range" min="0" max="0" value="0" aria-label="scrub through the run">
<button id="next" title="next tick">▶</button><button id="seta">cut from here</button><button id="setb">cut to here</button></div>
<div id="plots"><div id="cursor"></div></div>
<div id="pathbox"><div id="pathlegend"></div><canvas id="path" width="600" height="120"></canvas><div id="pathnote" class="muted"></div></div>
<div id="side"><div id="readout"></div><div id="cut"></div></div>
</main>
"""


def render_page(data: dict[str, Any]) -> str:
    """The whole page for the JSON document ``data`` (trackd.log.view.view_data)."""
    # Strict JSON (NaN was made null); "</" escaped so that no value can close the script element.
    payload = json.dumps(data, allow_nan=False, ensure_ascii=False, separators=(",", ":")).replace("</", "<\\/")
    title = ", ".join(r["name"] for r in data["runs"][:3]) + (" …" if len(data["runs"]) > 3 else "")
    body = _BODY.format(version=html.escape(str(data.get("trackd", ""))), count=len(data["runs"]))
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>trackd runs: {html.escape(title)}</title><style>{_CSS}</style></head>\n<body>{body}"
            f'<script type="application/json" id="trackd-data">{payload}</script>\n'
            f"<script>{_JS}</script>\n</body></html>\n")
