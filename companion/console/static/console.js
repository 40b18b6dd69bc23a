// The swarm console's page: frames from the WebSocket (live) or from /api/replay (replay),
// drawn on canvas. No library, nothing from the internet. docs/console.md.
"use strict";
const S = JSON.parse(document.getElementById("console-settings").textContent);
const $ = (id) => document.getElementById(id);
// What a browser test reads: frames and draws counted, and per state change the time from
// the drone's message (its sender time) to the moment the page drew it.
const stats = window.consoleStats = { frames: 0, draws: 0, stateLatencyMs: [], msgAgeMs: [] };
const COLORS = ["#1565c0", "#c62828", "#2e7d32", "#6a1b9a", "#ef6c00", "#00838f", "#ad1457",
                "#4e342e", "#558b2f", "#283593"];
const colour = (id) => COLORS[(id - 1 + COLORS.length) % COLORS.length];
let frame = null, dirty = false, prevState = {}, trails = {}, replay = null, playing = false;
const TRAIL = 40;

// ---- views: top (x east, y north) and side (x east, y up), each with its own pan and zoom
function makeView(id, project) {
  // Until the user pans or zooms, the view fits everything seen so far (the curve and every
  // drone position), growing only; a double click goes back to that.
  const c = $(id), v = { c, ctx: c.getContext("2d"), project, scale: 1, cx: 0, cy: 0, auto: true };
  const box = [Infinity, Infinity, -Infinity, -Infinity];
  v.include = (p) => { const [x, y] = project(p); let grew = false;
    if (x < box[0]) { box[0] = x; grew = true; } if (y < box[1]) { box[1] = y; grew = true; }
    if (x > box[2]) { box[2] = x; grew = true; } if (y > box[3]) { box[3] = y; grew = true; }
    if (grew && v.auto) v.fit(); };
  v.fit = () => {
    const w = box[2] - box[0] + 3, h = box[3] - box[1] + 3;
    v.scale = Math.min(c.width / w, c.height / h);
    v.cx = (box[0] + box[2]) / 2; v.cy = (box[1] + box[3]) / 2;
  };
  S.curve.forEach(v.include); v.fit();
  v.px = (p) => { const [x, y] = project(p);
    return [c.width / 2 + (x - v.cx) * v.scale, c.height / 2 - (y - v.cy) * v.scale]; };
  c.addEventListener("wheel", (e) => { e.preventDefault();
    v.scale *= e.deltaY < 0 ? 1.15 : 1 / 1.15; v.auto = false; dirty = true; }, { passive: false });
  let drag = null;
  c.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => { if (!drag) return;
    v.cx -= (e.clientX - drag[0]) / v.scale; v.cy += (e.clientY - drag[1]) / v.scale; v.auto = false;
    drag = [e.clientX, e.clientY]; dirty = true; });
  c.addEventListener("dblclick", () => { v.auto = true; v.fit(); dirty = true; });
  return v;
}
const views = [makeView("top", (p) => [p[1], p[0]]), makeView("side", (p) => [p[1], -p[2]])];
window.consolePx = (id) => {  // where drone id is drawn in the top view (for the tests)
  const d = frame && frame.drones.find((x) => x.id === id);
  return d && d.pos ? views[0].px(d.pos) : null;
};

function line(ctx, pts, style, dash) {
  ctx.beginPath(); ctx.setLineDash(dash || []); ctx.strokeStyle = style;
  pts.forEach(([x, y], k) => (k ? ctx.lineTo(x, y) : ctx.moveTo(x, y))); ctx.stroke();
  ctx.setLineDash([]);
}

function drawFence(v, top) {
  const ctx = v.ctx, r = S.fence.radius_m, up = S.fence.max_altitude_m;
  ctx.lineWidth = 1.5;
  if (top) {
    const [x, y] = v.px([0, 0, 0]); ctx.beginPath(); ctx.strokeStyle = "#c62828";
    ctx.setLineDash([6, 4]); ctx.arc(x, y, r * v.scale, 0, 2 * Math.PI); ctx.stroke();
    ctx.setLineDash([]);
  } else {
    line(ctx, [v.px([0, -r, -up]), v.px([0, r, -up])], "#c62828", [6, 4]);
    line(ctx, [v.px([0, -r, 0]), v.px([0, r, 0])], "#8d6e63");
  }
}

function drawView(v, top) {
  const ctx = v.ctx; ctx.clearRect(0, 0, v.c.width, v.c.height); ctx.lineWidth = 1;
  drawFence(v, top);
  line(ctx, S.curve.map(v.px), "#90a4ae");
  if (!frame) return;
  const byId = Object.fromEntries(frame.drones.map((d) => [d.id, d]));
  for (const d of frame.drones) {
    if (!d.pos || !d.live) continue;
    for (const [k, dash] of [["lead", []], ["lag", [3, 3]]]) {
      const o = byId[d[k]];
      if (o && o.pos) line(ctx, [v.px(d.pos), v.px(o.pos)], colour(d.id) + "88", dash);
    }
  }
  for (const d of frame.drones) {
    if (!d.pos) continue;
    const grey = !d.live || d.age_s > 1.0, col = grey ? "#9e9e9e" : colour(d.id);
    const tr = (trails[d.id] || []).map(v.px);
    if (tr.length > 1) line(ctx, tr, col + "66");
    const [x, y] = v.px(d.pos);
    ctx.beginPath(); ctx.fillStyle = col; ctx.arc(x, y, 6, 0, 2 * Math.PI); ctx.fill();
    if (tr.length > 1) {  // the course over ground (the state message carries no yaw)
      const [px, py] = tr[Math.max(0, tr.length - 6)], dx = x - px, dy = y - py, n = Math.hypot(dx, dy);
      if (n > 1) line(ctx, [[x, y], [x + 14 * dx / n, y + 14 * dy / n]], col);
    }
    ctx.fillStyle = "#1d2430"; ctx.font = "11px system-ui";
    let label = String(d.id);
    if (d.layer && (d.state === "leaving" || d.state === "joining")) label += ` L${d.layer}`;
    if (grey && d.age_s != null) label += ` (${d.age_s.toFixed(1)} s)`;
    ctx.fillText(label, x + 8, y - 8);
  }
}

function drawRing() {
  const c = $("ring"), ctx = c.getContext("2d"), R = 100, cx = c.width / 2, cy = c.height / 2;
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.beginPath(); ctx.strokeStyle = "#90a4ae"; ctx.arc(cx, cy, R, 0, 2 * Math.PI); ctx.stroke();
  if (!frame) return;
  const ring = frame.drones.filter((d) => d.live && d.lead != null);
  const at = (phi, r) => [cx + r * Math.sin(phi), cy - r * Math.cos(phi)];
  const g = frame.figures.target_gap;
  if (g && ring.length) {  // where the others would sit, evenly spaced from the first
    for (let k = 0; k < ring.length; k++) line(ctx, [at(ring[0].phase + k * g, R - 8), at(ring[0].phase + k * g, R + 8)], "#b0bec5");
  }
  for (const d of frame.drones.filter((d) => d.phase != null && d.code != null)) {
    const [x, y] = at(d.phase, d.lead != null ? R : R - 30);
    ctx.beginPath(); ctx.fillStyle = d.live ? colour(d.id) : "#9e9e9e";
    ctx.arc(x, y, 7, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#fff"; ctx.font = "10px system-ui"; ctx.fillText(String(d.id), x - 3, y + 3);
  }
  const f = frame.figures;
  $("ring-text").textContent = g ? `target gap ${g.toFixed(3)} rad · spacing error ${fmt(f.spacing_err, 1)} %` : "no ring";
}

const fmt = (v, n) => (v == null ? "–" : Number(v).toFixed(n));

// The GNSS cell: the fix and the reported accuracy, eph/epv (m, 1 σ), as `companion status`.
const gnss = (d) => (d.gps || "–") + (d.eph == null && d.epv == null ? "" : ` ±${fmt(d.eph, 3)}/${fmt(d.epv, 3)} m`);

function cells(d) {
  if (d.code == null) return [d.id, d.state, "", "", "", "", "", "", "", "", "", "", "", "", "", ""];
  return [d.id, d.state, d.mode === "UNKNOWN" ? "–" : d.mode,
    (d.armed ? "armed" : "disarmed") + (d.in_air ? " / air" : " / ground"),
    d.battery == null ? "–" : `${d.battery} %`, gnss(d), d.ekf_ok ? "ok" : "–",
    fmt(d.age_s, 1), fmt(d.loss_pct, 0), d.hold_why || (d.held ? "holds" : ""),
    d.guard ? "pushing" : "", d.failsafe || "", d.layer || "",
    fmt(d.gap_ahead, 3), fmt(d.spacing_err, 1), `${d.cmd_ok ?? 0} / ${d.cmd_refused ?? 0}`];
}

function drawTable() {
  const body = document.querySelector("#drones tbody");
  const seen = new Set();
  for (const d of frame.drones) {
    seen.add(String(d.id));
    let tr = $(`drone-${d.id}`);
    if (!tr) {
      tr = document.createElement("tr"); tr.id = `drone-${d.id}`; tr.dataset.id = d.id;
      const names = ["id", "state", "mode", "armed", "battery", "gps", "ekf", "age", "loss", "hold", "guard", "failsafe", "layer", "gap", "spacing", "cmds"];
      tr.innerHTML = names.map((n) => `<td class="${n}"></td>`).join("") + '<td class="op"></td>';
      if (S.operator) {
        const b = document.createElement("button"); b.textContent = "Land"; b.className = "danger";
        b.dataset.action = "land"; b.dataset.target = d.id; b.addEventListener("click", ask);
        tr.lastChild.appendChild(b);
      }
      body.appendChild(tr);
    }
    cells(d).forEach((v, k) => { if (tr.children[k].textContent !== String(v)) tr.children[k].textContent = v; });
    tr.className = (!d.live || d.age_s > 1.0 ? "silent " : "") + (d.state === "failsafe" ? "failsafe" : "");
    const b = tr.querySelector("button");
    if (b) b.disabled = !(frame.enabled && (frame.enabled.land || []).includes(d.id));
  }
  for (const tr of [...body.children]) if (!seen.has(tr.dataset.id)) tr.remove();
}

function drawFigures() {
  const f = frame.figures;
  $("figures").innerHTML = [["N live", f.n_live], ["in ring", f.n_ring],
    ["spacing error", `${fmt(f.spacing_err, 1)} %`], ["in formation", `${fmt(f.formation_s, 0)} s`],
    ["closest approach", `${fmt(f.closest_m, 2)} m`]].map(([k, v]) => `<dt>${k}</dt><dd>${v}</dd>`).join("");
  if (frame.enabled) for (const b of document.querySelectorAll("#commands button")) {
    const who = frame.enabled[b.dataset.action] || []; b.disabled = who.length === 0;
    b.title = who.length ? `drones ${who.join(", ")} would take it` : "no drone would take it now";
  }
}

function addEvents(events) {
  const ol = $("events");
  for (const e of events) {
    const li = document.createElement("li"); li.className = e.kind;
    const when = S.mode === "live" ? new Date(e.t * 1000).toLocaleTimeString() : `${e.t.toFixed(1)} s`;
    li.textContent = `${when}  ${e.text}`; ol.prepend(li);
  }
  while (ol.children.length > 300) ol.lastChild.remove();
}

function draw() {
  if (!frame) return;
  const now = Date.now();
  for (const d of frame.drones) {  // the latency of each state change, as drawn
    if (d.code == null) continue;
    if (prevState[d.id] !== undefined && prevState[d.id] !== d.state && d.sent_s)
      stats.stateLatencyMs.push({ id: d.id, state: d.state, ms: now - d.sent_s * 1000 });
    prevState[d.id] = d.state;
  }
  const sent = frame.drones.filter((d) => d.live && d.sent_s).map((d) => d.sent_s);
  if (S.mode === "live" && sent.length) {
    stats.msgAgeMs.push(now - Math.max(...sent) * 1000);
    if (stats.msgAgeMs.length > 2000) stats.msgAgeMs.shift();
  }
  views.forEach((v, k) => drawView(v, k === 0)); drawRing(); drawTable(); drawFigures();
  stats.draws++; window.consoleFrame = frame;
}

function loop() { if (dirty) { dirty = false; draw(); } requestAnimationFrame(loop); }

function keepTrails(f) {
  for (const d of f.drones) {
    if (!d.pos || !d.live) continue;
    const t = trails[d.id] || (trails[d.id] = []); t.push(d.pos); if (t.length > TRAIL) t.shift();
    views.forEach((v) => v.include(d.pos));
  }
}

// ---- live
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(`${proto}//${location.host}/ws?token=${encodeURIComponent(S.token)}`);
  ws.onopen = () => { $("conn").textContent = "live"; $("conn").className = "ok"; };
  ws.onclose = () => { $("conn").textContent = "disconnected: retrying"; $("conn").className = "bad";
    setTimeout(connect, 1000); };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === "frame") { frame = msg; stats.frames++; keepTrails(msg); addEvents(msg.events); dirty = true; }
    else if (msg.type === "hello") addEvents(msg.events);
    else if (msg.type === "ack") showAck(msg);
  };
}

// ---- commands: a confirmation, then a POST with the page's token
const pending = {};
function ask(e) {
  const b = e.currentTarget, action = b.dataset.action, target = b.dataset.target;
  const who = target === "all" ? `drones ${(frame.enabled[action] || []).join(", ")}` : `drone ${target}`;
  $("confirm-text").textContent = `Send '${action}' to ${who}?`;
  const dlg = $("confirm");
  dlg.onclose = () => { if (dlg.returnValue === "ok") send(action, target === "all" ? "all" : Number(target)); };
  dlg.returnValue = ""; dlg.showModal();
}
async function send(action, target) {
  const r = await fetch("/api/command", { method: "POST", credentials: "same-origin",
    headers: { "Content-Type": "application/json", "X-Console-Token": S.token },
    body: JSON.stringify({ action, target }) });
  const li = document.createElement("li");
  if (r.status !== 202) { li.textContent = `${action} → ${target}: refused (${r.status}) ${await r.text()}`; li.className = "refused"; }
  else { const j = await r.json(); li.id = `ack-${j.id}`; pending[j.id] = j;
    li.textContent = `#${j.id} ${action} → ${target === "all" ? "all" : "drone " + target}: sent to ${j.drones.join(", ")}, waiting`; }
  $("acks").prepend(li);
}
function showAck(m) {
  const li = $(`ack-${m.id}`), p = pending[m.id]; if (!li || !p) return;
  const acked = m.acked.length ? m.acked.join(", ") : "none";
  li.textContent = `#${m.id} ${p.action} → ${p.target === "all" ? "all" : "drone " + p.target}: acknowledged by ${acked}` +
    (m.done ? (m.expected && m.expected.some((i) => !m.acked.includes(i)) ? ` — not by ${m.expected.filter((i) => !m.acked.includes(i)).join(", ")}` : " — done") : "…");
  li.dataset.acked = m.acked.join(","); li.dataset.done = m.done ? "1" : "";
}

// ---- replay: the whole flight at once, played here
async function startReplay() {
  const r = await fetch(`/api/replay?token=${encodeURIComponent(S.token)}`);
  replay = await r.json();
  $("replay-bar").hidden = false; $("conn").textContent = "replay"; $("conn").className = "ok";
  const tl = $("timeline"); tl.max = replay.duration;
  tl.addEventListener("input", () => show(Number(tl.value)));
  $("play").addEventListener("click", () => { playing = !playing; $("play").textContent = playing ? "❚❚ pause" : "▶ play"; last = null; });
  let last = null, t = 0;
  const tick = (ms) => {
    if (playing) { if (last != null) t = Math.min(replay.duration, Number(tl.value) + (ms - last) / 1000 * Number($("speed").value));
      tl.value = t; show(t); if (t >= replay.duration) { playing = false; $("play").textContent = "▶ play"; } }
    last = ms; requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick); show(0);
}
function show(t) {
  const k = Math.max(0, Math.min(replay.frames.length - 1, Math.round(t * 10)));
  frame = replay.frames[k]; stats.frames++;
  trails = {}; for (const f of replay.frames.slice(Math.max(0, k - TRAIL), k + 1)) keepTrails(f);
  $("clock").textContent = `${t.toFixed(1)} / ${replay.duration.toFixed(1)} s`;
  $("events").innerHTML = ""; addEvents(replay.events.filter((e) => e.t <= t).slice(-300));
  window.replayT = t; dirty = true;
}

$("swarm").textContent = S.swarm;
$("mode").textContent = S.mode === "replay" ? "replay" : S.operator ? `operator ${S.operator}` : "read-only";
if (S.operator && S.mode === "live") {
  $("commands").hidden = false;
  for (const b of document.querySelectorAll("#commands button")) b.addEventListener("click", ask);
} else document.querySelectorAll("th.op").forEach((th) => th.remove());
if (S.mode === "replay") startReplay(); else connect();
requestAnimationFrame(loop);
