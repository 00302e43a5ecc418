// The live view: one EventSource, arrays of recent ticks and poses, canvases redrawn per frame.
// No library and nothing from outside the robot: everything here is served by trackd itself.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  // What the browser tests read: how often the plots and the pose were redrawn with new data.
  const view = { frames: 0, plotUpdates: 0, poseUpdates: 0, lastEstopMs: null, connected: false };
  window.trackdView = view;

  const FEATURES = ["yaw error (deg)", "pitch (deg)", "roll (deg)", "distance (cm)"];
  const PLOTS = ["plot-yaw", "plot-pitch", "plot-roll", "plot-distance"];
  let info = { labels: {}, course: null, history_s: 180 };
  let ticks = [];   // [t, tick, yaw, pitch, roll, dist, proposed, applied, source, mode]
  let trail = [];   // [t, x, y, yaw]
  let now = 0, dirtyPlots = false, dirtyPose = false, status = null;

  // The token: from the address's #token=... once (then removed from the address bar), or typed.
  // It lives in this tab's sessionStorage and travels only in a header, never in a cookie.
  const tokenInput = $("token");
  function tokenFromHash() {
    const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
    if (fromHash) { sessionStorage.setItem("trackd-token", fromHash); history.replaceState(null, "", location.pathname); }
    tokenInput.value = sessionStorage.getItem("trackd-token") || "";
  }
  tokenFromHash();
  window.addEventListener("hashchange", tokenFromHash);
  tokenInput.addEventListener("change", () => sessionStorage.setItem("trackd-token", tokenInput.value.trim()));

  function say(text, bad) { const m = $("message"); m.textContent = text; m.className = bad ? "bad" : ""; }

  async function post(path, body, since) {
    const t0 = since === undefined ? performance.now() : since;
    let answer;
    try {
      const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json",
        "X-Trackd-Token": tokenInput.value.trim() }, body: JSON.stringify(body || {}) });
      answer = await r.json().catch(() => ({ ok: false, error: "HTTP " + r.status }));
    } catch (e) { answer = { ok: false, error: "the daemon did not answer: " + e }; }
    answer.ms = performance.now() - t0;
    return answer;
  }
  // Timed from the press itself (the event's time stamp) to the daemon's answer, which comes
  // only once the e-stop is latched and the motors are stopped on the wire.
  async function estop(event) {
    const a = await post("/api/estop", { reason: "web view" }, event ? event.timeStamp : undefined);
    view.lastEstopMs = a.ms;
    say(a.ok ? `e-stop latched (${a.ms.toFixed(0)} ms)` : "E-STOP REFUSED: " + a.error + " — use trackctl estop", !a.ok);
  }
  $("estop-button").addEventListener("click", estop);
  document.addEventListener("keydown", (e) => {
    if ((e.code === "Space" || e.key === "Escape") && e.target !== tokenInput) { e.preventDefault(); estop(e); }
  });
  $("resume-button").addEventListener("click", async () => {
    const a = await post("/api/resume"); say(a.ok ? "resumed" : "resume refused: " + a.error, !a.ok);
  });
  $("mode-button").addEventListener("click", async () => {
    const mode = $("mode-select").value;
    const a = await post("/api/mode", { mode }); say(a.ok ? "mode " + mode : "mode refused: " + a.error, !a.ok);
  });
  $("window").addEventListener("change", () => { dirtyPlots = true; });

  function trim() {
    const oldest = now - info.history_s;
    while (ticks.length && ticks[0][0] < oldest) ticks.shift();
    while (trail.length && trail[0][0] < oldest) trail.shift();
  }

  function connect() {
    const es = new EventSource("/events");
    es.onopen = () => { view.connected = true; badge("conn", "live", "ok"); };
    es.onerror = () => { view.connected = false; badge("conn", "reconnecting", "warn"); };
    es.onmessage = (e) => {
      const msg = JSON.parse(e.data);
      view.frames++;
      now = msg.t;
      if (msg.type === "init") {
        info = msg; ticks = msg.ticks; trail = msg.trail;
        $("course-name").textContent = msg.course ? msg.course.name : "(no simulated course: a real robot)";
        $("events").innerHTML = ""; (msg.events || []).forEach(addEvent);
        dirtyPlots = dirtyPose = true;
      } else {
        if (msg.ticks.length) { ticks.push(...msg.ticks); dirtyPlots = true; }
        if (msg.pose) { trail.push(msg.pose); dirtyPose = true; }
        (msg.events || []).forEach(addEvent);
      }
      if (msg.status !== undefined) { status = msg.status; showStatus(); }
      trim();
      requestAnimationFrame(draw);
    };
  }

  function badge(id, text, kind) { const b = $(id); b.textContent = text; b.className = "badge " + (kind || ""); }
  function label(id) { return id === null || id === undefined ? "—" : (info.labels[id] || String(id)); }
  function addEvent(ev) {
    const li = document.createElement("li");
    li.textContent = `${ev[1]}: ${ev[2]}`;
    const list = $("events"); list.insertBefore(li, list.firstChild);
    while (list.children.length > 50) list.removeChild(list.lastChild);
  }

  function showStatus() {
    const s = status;
    if (!s) return;
    const h = s.health || {};
    badge("health", h.ok ? "ok" : (h.reasons || []).join("; ") || "not ok", h.ok ? "ok" : "bad");
    $("mode").textContent = s.mode || "?";
    $("mission").textContent = s.mission_mode ? "(mission: " + s.mission_mode + ")" : "";
    const e = s.estop || {};
    badge("estop", e.latched ? "LATCHED: " + (e.reason || "") : "clear", e.latched ? "bad" : "ok");
    const l = s.link || {};
    badge("link", l.state || "?", l.state === "up" ? "ok" : "warn");
    const a = s.action || {}, p = s.policy || {}, t = s.teleop;
    const rows = [
      ["policy", `${p.name || "none"}` + (p.latency_ms != null ? `  ${p.latency_ms.toFixed(1)} ms` : "")],
      ["mission", s.mission_mode || "?"],
      ["applied", `${label(a.applied)} from ${a.source || "?"}`],
      ["proposed", label(a.proposed)],
      ["teleop", t ? `${t.source} ${t.connected ? "connected" : "silent"}${t.deadman ? ", dead-man held" : ""}` : "none"],
      ["override", s.override ? `${label(s.override.action_id)} for ${s.override.remaining_s.toFixed(1)} s` : "none"],
      ["uptime", s.uptime_s != null ? `${s.uptime_s.toFixed(0)} s` : "?"],
    ];
    $("info").innerHTML = rows.map(([k, v]) => `<tr><th>${k}</th><td>${escape(v)}</td></tr>`).join("");
    const tasks = Object.entries(s.tasks || {});
    $("tasks").innerHTML = "<tr><th>task</th><th>rate Hz</th><th>target</th><th>overruns</th></tr>" + tasks.map(([n, v]) =>
      `<tr><td>${escape(n)}</td><td class="num">${v.rate_hz != null ? v.rate_hz.toFixed(1) : "?"}</td>` +
      `<td class="num">${v.target_hz}</td><td class="num">${v.overruns}</td></tr>`).join("");
  }
  function escape(text) { const d = document.createElement("div"); d.textContent = String(text); return d.innerHTML; }

  function draw() {
    if (dirtyPlots) { drawPlots(); view.plotUpdates++; dirtyPlots = false; }
    if (dirtyPose) { drawCourse(); view.poseUpdates++; dirtyPose = false; }
  }

  function axes(ctx, w, h, lo, hi, title, span) {
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#444"; ctx.font = "11px sans-serif";
    ctx.fillText(title, 40, 11);
    ctx.fillText(hi.toFixed(0), 2, 14); ctx.fillText(lo.toFixed(0), 2, h - 16);
    ctx.fillText(`-${span} s`, 34, h - 2); ctx.fillText("now", w - 24, h - 2);
    ctx.strokeStyle = "#ddd"; ctx.beginPath(); ctx.moveTo(34, 0); ctx.lineTo(34, h - 12); ctx.lineTo(w, h - 12); ctx.stroke();
  }

  function drawPlots() {
    const span = Number($("window").value);
    const shown = ticks.filter((k) => k[0] >= now - span);
    for (let i = 0; i < 4; i++) {
      const c = $(PLOTS[i]), ctx = c.getContext("2d");
      const vals = shown.map((k) => k[2 + i]).filter((v) => v !== null);
      let lo = Math.min(...vals), hi = Math.max(...vals);
      if (!isFinite(lo)) { lo = 0; hi = 1; }
      if (hi - lo < 1) { hi += 0.5; lo -= 0.5; }
      axes(ctx, c.width, c.height, lo, hi, FEATURES[i] + (vals.length ? `  ${vals[vals.length - 1].toFixed(1)}` : ""), span);
      line(ctx, c, shown, (k) => k[2 + i], lo, hi, span, "#1565c0", false);
    }
    const c = $("plot-action"), ctx = c.getContext("2d");
    const ids = shown.flatMap((k) => [k[6], k[7]]).filter((v) => v !== null);
    const hi = Math.max(8, ...ids) + 1;
    const last = shown[shown.length - 1];
    axes(ctx, c.width, c.height, 0, hi, "action ID: applied (solid) " + (last ? label(last[7]) + " from " + last[8] : "") +
      ", proposed (dashed) " + (last ? label(last[6]) : ""), span);
    line(ctx, c, shown, (k) => k[7], 0, hi, span, "#2e7d32", true);
    ctx.setLineDash([5, 4]); line(ctx, c, shown, (k) => k[6], 0, hi, span, "#ef6c00", true); ctx.setLineDash([]);
  }

  function line(ctx, c, rows, pick, lo, hi, span, color, step) {
    const w = c.width, h = c.height - 12, x0 = 34;
    const X = (t) => x0 + (w - x0) * (1 - (now - t) / span), Y = (v) => h - 4 - (h - 16) * (v - lo) / (hi - lo);
    ctx.strokeStyle = color; ctx.lineWidth = 1.5; ctx.beginPath();
    let drawing = false, prev = null;
    for (const k of rows) {
      const v = pick(k);
      if (v === null) { drawing = false; continue; }
      if (!drawing) { ctx.moveTo(X(k[0]), Y(v)); drawing = true; }
      else { if (step) ctx.lineTo(X(k[0]), Y(prev)); ctx.lineTo(X(k[0]), Y(v)); }
      prev = v;
    }
    ctx.stroke();
  }

  function drawCourse() {
    const c = $("course"), ctx = c.getContext("2d"), course = info.course;
    ctx.clearRect(0, 0, c.width, c.height);
    const pose = trail[trail.length - 1];
    if (!course) { ctx.fillText("no simulated course (a real robot): the pose is not known", 10, 20); return; }
    const pad = 10, s = Math.min((c.width - 2 * pad) / course.length_m, (c.height - 30) / course.width_m);
    const X = (x) => pad + x * s, Y = (y) => c.height / 2 - y * s;
    ctx.fillStyle = "#eceff1"; ctx.fillRect(X(0), Y(course.width_m / 2), course.length_m * s, course.width_m * s);
    for (const [cx, cy, len, wid, hcm, yaw] of course.blocks) {
      ctx.save(); ctx.translate(X(cx), Y(cy)); ctx.rotate(-yaw * Math.PI / 180);
      ctx.fillStyle = `rgba(121,85,72,${Math.min(0.9, 0.25 + hcm / 20)})`; ctx.fillRect(-len * s / 2, -wid * s / 2, len * s, wid * s);
      ctx.restore();
    }
    ctx.fillStyle = "#555"; ctx.font = "10px sans-serif";
    for (const [kind, x] of course.features) if (kind !== "small") ctx.fillText(kind, X(x) - 8, c.height - 4);
    ctx.fillStyle = "#000"; ctx.fillRect(X(course.length_m), Y(course.width_m / 2), 4, course.width_m * s);
    ctx.strokeStyle = "#1565c0"; ctx.lineWidth = 1; ctx.beginPath();
    trail.forEach((p, i) => (i ? ctx.lineTo(X(p[1]), Y(p[2])) : ctx.moveTo(X(p[1]), Y(p[2])))); ctx.stroke();
    if (!pose) return;
    ctx.save(); ctx.translate(X(pose[1]), Y(pose[2])); ctx.rotate(-pose[3] * Math.PI / 180);
    ctx.fillStyle = "#c62828"; ctx.fillRect(-0.15 * s, -0.1 * s, 0.3 * s, 0.2 * s);
    ctx.fillStyle = "#fff"; ctx.beginPath(); ctx.moveTo(0.15 * s, 0); ctx.lineTo(0.02 * s, -0.06 * s); ctx.lineTo(0.02 * s, 0.06 * s); ctx.fill();
    ctx.restore();
    $("pose-text").textContent = `x ${pose[1].toFixed(2)} m of ${course.length_m} m, y ${pose[2].toFixed(2)} m, yaw ${pose[3].toFixed(0)}°`;
  }

  connect();
})();
