// motionwords stage view. Reads the view's WebSocket JSON feed (SPEC.md section 13) and draws, per
// stream: the performer's 15 canonical joints (skeleton/<stream>), the top-K clips of its latest
// rank, each animated over its matched span from the index's poses (/api/clip/<n>), its match
// events as a timeline, and the daemon's status in a corner. Plain canvas, no library.
"use strict";

const JOINTS = ["root", "neck", "head", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle",
  "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist"];
const J = Object.fromEntries(JOINTS.map((n, i) => [n, i]));
// Bones as [a, b, side]: side 0 spine, 1 left, 2 right.
const BONES = [["root", "neck", 0], ["neck", "head", 0], ["root", "l_hip", 1], ["l_hip", "l_knee", 1],
  ["l_knee", "l_ankle", 1], ["root", "r_hip", 2], ["r_hip", "r_knee", 2], ["r_knee", "r_ankle", 2],
  ["neck", "l_shoulder", 1], ["l_shoulder", "l_elbow", 1], ["l_elbow", "l_wrist", 1],
  ["neck", "r_shoulder", 2], ["r_shoulder", "r_elbow", 2], ["r_elbow", "r_wrist", 2]]
  .map(([a, b, s]) => [J[a], J[b], s]);
const SIDE_COLOURS = ["#e6e9ef", "#58a6ff", "#ff9f43"];
const YAW = 0.45, PITCH = 0.28;         // fixed camera: turned 26 degrees, looking 16 degrees down
const VIEW_HEIGHT = 8.5;                // body-size units (humerus lengths) shown top to bottom
const TIMELINE_S = 40;                  // seconds of stream time on the timeline
const IDLE_S = 4;                       // a stream with no message for this long is shown idle
const REANCHOR_S = 0.75;                // a clip's playhead jumps to the rank's phase past this drift
const STALE_STATUS_MS = 3000;           // banner when no status arrived for this long (page clock; hello may change it)
const FRAME_MS = 1000 / 30;             // redraw rate

const state = {
  streams: new Map(), status: null, prevStatus: null, statusAt: 0, link: null, library: null,
  clips: new Map(), ws: null, wsOpen: false, wsClosedAt: performance.now(), focus: "", retryMs: 500,
  everConnected: false, fps: null, staleMs: STALE_STATUS_MS,
};
// For tests and latency measurement: [stream, seq, receive time (epoch ms)] per rank message.
window.mwRankLog = [];
window.mwState = state;

const $ = (sel, root = document) => root.querySelector(sel);
// DOM writes only when the text changes: a write, even of the same text, costs a layout.
function setText(el, text) { if (el.textContent !== text) el.textContent = text; }
const epochMs = () => performance.timeOrigin + performance.now();

function labelColour(label, light = 55) {
  let h = 0;
  for (const c of String(label ?? "")) h = (h * 31 + c.charCodeAt(0)) >>> 0;
  return `hsl(${h % 360} 70% ${light}%)`;
}

// ---------------------------------------------------------------- feed

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { state.wsOpen = true; state.everConnected = true; state.retryMs = 500; };
  ws.onmessage = (ev) => {
    const t = epochMs();
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    handle(msg, t);
  };
  ws.onclose = () => {
    if (state.wsOpen) state.wsClosedAt = performance.now();
    state.wsOpen = false;
    setTimeout(connect, state.retryMs);
    state.retryMs = Math.min(state.retryMs * 2, 3000);
  };
}

function handle(msg, t) {
  switch (msg.type) {
    case "hello":
      if (msg.stale_status_s > 0) state.staleMs = msg.stale_status_s * 1000;
      for (const s of state.streams.values()) { s.events = []; s.spans = []; s.open = null; }
      setLibrary(msg.library);
      break;
    case "library": setLibrary(msg.library); break;
    case "link": state.link = msg; break;
    case "status":
      if (state.status && msg.uptime_s < state.status.uptime_s) {
        // A new daemon: the old one's open matches ended with it (it sent no end event).
        for (const s of state.streams.values()) {
          if (s.open) { s.open.end = s.lastT; s.open = null; s.dirtyEvents = true; }
        }
      }
      state.prevStatus = state.status; state.status = msg; state.statusAt = performance.now();
      if (state.prevStatus && msg.uptime_s > state.prevStatus.uptime_s) {
        state.fps = (msg.frames_in - state.prevStatus.frames_in) / (msg.uptime_s - state.prevStatus.uptime_s);
      } else state.fps = null;
      break;
    case "rank":
      window.mwRankLog.push([msg.stream, msg.seq, t]);
      if (window.mwRankLog.length > 50000) window.mwRankLog.splice(0, 10000);
      onRank(stream(msg.stream), msg);
      break;
    case "event": onEvent(stream(msg.stream), msg); break;
    case "skeleton": onSkeleton(stream(msg.stream), msg); break;
    default: break;  // unknown types are ignored (newer view or daemon)
  }
}

function setLibrary(lib) {
  const same = state.library && lib && state.library.version === lib.version && state.library.path === lib.path;
  state.library = lib || null;
  if (!same) state.clips.clear();
}

function clipData(n) {
  if (!state.library || !state.library.has_poses) return null;
  let c = state.clips.get(n);
  if (!c) {
    c = { loading: true, data: null };
    state.clips.set(n, c);
    fetch(`/api/clip/${n}`).then((r) => (r.ok ? r.json() : null)).then((d) => {
      c.loading = false;
      c.missing = !d || !(d.n_poses > 0);
      if (d && d.n_poses > 0) {
        c.data = d;
        c.pos = Float32Array.from(d.pos);
        let floor = Infinity;
        for (let k = 1; k < c.pos.length; k += 3) floor = Math.min(floor, c.pos[k]);
        c.floor = floor;
      }
    }).catch(() => { state.clips.delete(n); });
  }
  return c.data ? c : c.missing ? false : null;
}

// ---------------------------------------------------------------- per-stream state

// Cards scrolled out of sight are not drawn: 16 performers must not slow the page down.
const visibility = new IntersectionObserver((entries) => {
  for (const entry of entries) {
    const s = state.streams.get(entry.target.dataset.stream);
    if (s) s.visible = entry.isIntersecting;
  }
});

function stream(id) {
  let s = state.streams.get(id);
  if (s) return s;
  const el = $("#performer-template").content.firstElementChild.cloneNode(true);
  el.dataset.stream = id;
  $(".stream-id", el).textContent = id;
  $(".stream-id", el).title = id;
  $(".card-head", el).addEventListener("click", () => setFocus(state.focus === id ? "" : id));
  s = { id, el, rank: null, rankAt: 0, skeleton: null, lastAt: performance.now(), lastT: null, firstT: null, events: [],
    spans: [], open: null, slots: [], floor: null, follow: null, matchEls: [] };
  s.visible = true;
  visibility.observe(el);
  state.streams.set(id, s);
  const ids = [...state.streams.keys()].sort();
  const after = ids[ids.indexOf(id) + 1];
  $("#stage").insertBefore(el, after ? state.streams.get(after).el : null);
  $("#empty").hidden = true;
  const btn = document.createElement("button");
  btn.type = "button"; btn.dataset.focus = id; btn.textContent = id;
  btn.addEventListener("click", () => setFocus(id));
  $("#focus-nav").appendChild(btn);
  if (state.focus === id) setFocus(id);
  return s;
}

function seen(s, t) {
  s.lastAt = performance.now();
  if (s.lastT !== null && t < s.lastT - 5) { s.events = []; s.spans = []; s.open = null; s.firstT = t; }  // restarted
  if (s.firstT === null) s.firstT = t;
  s.lastT = t;
}

function onRank(s, msg) {
  seen(s, msg.t);
  s.rank = msg; s.rankAt = performance.now();
  const now = performance.now();
  msg.results.forEach((e, i) => {
    let slot = s.slots[i];
    if (!slot || slot.clip !== e.clip) {
      slot = s.slots[i] = { clip: e.clip, anchorAt: now, anchorPlay: e.end_s };
    } else if (Math.abs(playhead(slot, now) - e.end_s) > REANCHOR_S) {
      slot.anchorAt = now; slot.anchorPlay = e.end_s;
    }
    slot.start = e.start_s; slot.end = e.end_s; slot.duration = e.clip_duration_s;
  });
  s.slots.length = msg.results.length;
  s.dirtyMatches = true;  // the DOM is updated once per drawn frame, not per message
}

function playhead(slot, now) {
  let p = slot.anchorPlay + (now - slot.anchorAt) / 1000;
  const hi = Math.max(slot.duration || slot.end, slot.end);
  if (p > hi) p = hi - slot.start > 0.05 ? slot.start + ((p - slot.start) % (hi - slot.start)) : slot.end;
  return p;
}

function onEvent(s, e) {
  seen(s, e.t);
  s.events.unshift(e);
  if (s.events.length > 200) s.events.length = 200;
  if (e.kind === "start") {
    if (s.open) s.open.end = e.t;
    s.open = { id: e.event_id, label: e.label || e.name, name: e.name, start: e.t, end: null, score: e.score };
    s.spans.push(s.open);
  } else {
    const span = s.open && s.open.id === e.event_id ? s.open
      : [...s.spans].reverse().find((x) => x.id === e.event_id && x.end === null);
    if (span) span.end = e.t;
    if (s.open === span) s.open = null;
  }
  if (s.spans.length > 300) s.spans.splice(0, 100);
  s.dirtyEvents = true;
}

function onSkeleton(s, msg) {
  seen(s, msg.t);
  s.skeleton = msg;
  let low = Infinity;
  for (const p of msg.pos) low = Math.min(low, p[1]);
  // The floor follows the lowest joint: down at once, up slowly (a jump must not lift it).
  s.floor = s.floor === null || low < s.floor ? low : s.floor + (low - s.floor) * 0.01;
  // The camera follows the root exactly in the ground plane (a lagging camera would let a
  // running performer drift out of the frame); the grid moving below shows the travel.
  const root = msg.pos[J.root];
  s.follow = [root[0], root[2]];
}

// ---------------------------------------------------------------- DOM

function renderMatches(s) {
  const list = $(".matches", s.el);
  const results = s.rank ? s.rank.results : [];
  while (s.matchEls.length < results.length) {
    const li = $("#match-template").content.firstElementChild.cloneNode(true);
    list.appendChild(li);
    s.matchEls.push(li);
  }
  while (s.matchEls.length > results.length) s.matchEls.pop().remove();
  results.forEach((e, i) => {
    const li = s.matchEls[i];
    li.dataset.clip = e.clip;
    setText($(".match-label", li), e.label || e.name);
    $(".match-label", li).style.color = labelColour(e.label || e.name, 68);
    setText($(".match-name", li), e.name);
    $(".match-name", li).title = `${e.name}: matched ${e.start_s.toFixed(2)}-${e.end_s.toFixed(2)} s`;
    $(".fill", li).style.width = `${Math.round(e.score * 100)}%`;
    setText($(".match-score", li), e.score.toFixed(2));
  });
  const top = results[0];
  setText($(".top1-label", s.el), top ? top.label || top.name : "–");
  $(".top1-label", s.el).style.color = top ? labelColour(top.label || top.name, 68) : "";
  setText($(".top1-score", s.el), top ? `${top.score.toFixed(2)} · ${top.name}` : "no match");
}

function renderEvents(s) {
  const ul = $(".events", s.el);
  ul.textContent = "";
  for (const e of s.events.slice(0, 12)) {
    const li = document.createElement("li");
    li.className = `event ${e.kind}`;
    if (s.open && e.kind === "start" && e.event_id === s.open.id) li.classList.add("current");
    const what = e.label && e.label !== e.name ? `${e.label} (${e.name})` : e.name;
    const tail = e.kind === "end" ? ` after ${Number(e.duration_s).toFixed(1)} s` : ` ${e.score.toFixed(2)}`;
    li.innerHTML = `${e.t.toFixed(1)} s <b>${e.kind}</b> `;
    li.appendChild(document.createTextNode(what + tail));
    ul.appendChild(li);
  }
}

function setFocus(id) {
  state.focus = id;
  document.body.classList.toggle("focused", Boolean(id));
  for (const s of state.streams.values()) s.el.classList.toggle("focus", s.id === id);
  for (const b of document.querySelectorAll("#focus-nav button")) b.classList.toggle("on", b.dataset.focus === id);
  if (location.hash !== (id ? `#focus=${encodeURIComponent(id)}` : "")) {
    history.replaceState(null, "", id ? `#focus=${encodeURIComponent(id)}` : location.pathname);
  }
}

function renderStatus() {
  const st = state.status, link = state.link;
  const statusFresh = st && performance.now() - state.statusAt < state.staleMs;
  const daemonUp = state.wsOpen && statusFresh && (!link || link.daemon === "up");
  const dEl = $("#st-daemon");
  setText(dEl, daemonUp ? `up ${Math.round(st.uptime_s)} s` : "unreachable");
  dEl.className = daemonUp ? "up" : "down";
  setText($("#st-streams"), st ? String(st.n_streams) : "–");
  setText($("#st-fps"), statusFresh && state.fps !== null ? state.fps.toFixed(0) : "–");
  if (st) {
    const drops = Object.entries(st.drops).filter(([, n]) => n > 0).sort((a, b) => b[1] - a[1]);
    setText($("#st-drops"), drops.length ? drops.map(([r, n]) => `${r} ${n}`).join(", ") : "none");
    setText($("#st-index"), `${st.index_version} · ${st.n_clips} clips`);
  }
  const lib = state.library;
  setText($("#st-poses"), !lib ? "none (names and scores only)"
    : !lib.has_poses ? "not in this index"
    : st && lib.version !== st.index_version ? `view's index ${lib.version} is not the daemon's`
    : `${lib.n_clips} clips at ${lib.pose_rate_hz} Hz`);

  const banner = $("#banner");
  banner.hidden = daemonUp;
  if (!daemonUp) {
    if (!state.wsOpen) {
      setText($("#banner-title"), "View server unreachable.");
      setText($("#banner-text"), `No connection to ${location.host} (is \`motionwords view\` running?).`);
      setText($("#banner-hint"), "");
    } else {
      setText($("#banner-title"), "Daemon unreachable.");
      const reason = link && link.daemon === "down" && link.reason ? link.reason
        : `no status message for ${((performance.now() - state.statusAt) / 1000).toFixed(0)} s`;
      setText($("#banner-text"), `${reason.charAt(0).toUpperCase()}${reason.slice(1)}.`);
      const hint = $("#banner-hint"), hintHtml = st ? "Showing the last results received."
        : "Start one with <code>motionwords serve --index INDEX</code> (or <code>motionwords demo --view</code>).";
      if (hint.innerHTML !== hintHtml) hint.innerHTML = hintHtml;
    }
  }
  document.body.classList.toggle("daemon-down", !daemonUp);
}

// ---------------------------------------------------------------- drawing

// Canvas sizes come from a ResizeObserver: reading clientWidth in the draw loop, after the
// DOM writes of the same frame, would force a layout per canvas.
const sizes = new WeakMap();
const resizer = new ResizeObserver((entries) => {
  const dpr = window.devicePixelRatio || 1;
  for (const e of entries) {
    sizes.set(e.target, [Math.round(e.contentRect.width * dpr), Math.round(e.contentRect.height * dpr)]);
  }
});

function fit(canvas) {
  let size = sizes.get(canvas);
  if (!size) {
    resizer.observe(canvas);
    const dpr = window.devicePixelRatio || 1;
    size = [Math.round(canvas.clientWidth * dpr), Math.round(canvas.clientHeight * dpr)];
    sizes.set(canvas, size);
  }
  const [w, h] = size;
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  return [w, h];
}

// Orthographic camera turned YAW about the vertical, tilted PITCH down, centred on (cx, cz).
function projector(w, h, cx, cz, floor) {
  const scale = h / (h < 250 ? VIEW_HEIGHT - 1.5 : VIEW_HEIGHT), cy = Math.cos(YAW), sy = Math.sin(YAW), cp = Math.cos(PITCH), sp = Math.sin(PITCH);
  const ground = h * 0.9;
  return (x, y, z) => {
    const dx = x - cx, dz = z - cz;
    const u = dx * cy - dz * sy, depth = dx * sy + dz * cy;
    return [w / 2 + u * scale, ground - ((y - floor) * cp - depth * sp) * scale];
  };
}

function drawGrid(ctx, proj, cx, cz, floor) {
  ctx.strokeStyle = "#222a36"; ctx.lineWidth = 1;
  const step = 2, n = 5, x0 = Math.round(cx / step) * step, z0 = Math.round(cz / step) * step;
  ctx.beginPath();
  for (let k = -n; k <= n; k++) {
    let a = proj(x0 + k * step, floor, z0 - n * step), b = proj(x0 + k * step, floor, z0 + n * step);
    ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
    a = proj(x0 - n * step, floor, z0 + k * step); b = proj(x0 + n * step, floor, z0 + k * step);
    ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
  }
  ctx.stroke();
}

function drawSkeleton(canvas, pose, cx, cz, floor, tint) {
  const [w, h] = fit(canvas);
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  const proj = projector(w, h, cx, cz, floor);
  drawGrid(ctx, proj, cx, cz, floor);
  if (!pose) return;
  const pts = pose.map((p) => proj(p[0], p[1], p[2]));
  const lw = Math.max(2, h / 80);
  ctx.lineCap = "round";
  for (const [a, b, side] of BONES) {
    ctx.strokeStyle = tint && side === 0 ? tint : SIDE_COLOURS[side];
    ctx.lineWidth = lw;
    ctx.beginPath(); ctx.moveTo(pts[a][0], pts[a][1]); ctx.lineTo(pts[b][0], pts[b][1]); ctx.stroke();
  }
  ctx.fillStyle = "#ffffff";
  for (const [x, y] of pts) { ctx.beginPath(); ctx.arc(x, y, lw * 0.9, 0, 2 * Math.PI); ctx.fill(); }
  const head = pts[J.head];
  ctx.beginPath(); ctx.arc(head[0], head[1], lw * 2.4, 0, 2 * Math.PI); ctx.stroke();
}

function clipPose(c, t) {
  const n = c.data.n_poses, f = Math.min(Math.max(t * c.data.rate_hz, 0), n - 1);
  const i = Math.floor(f), k = Math.min(i + 1, n - 1), w = f - i, p = c.pos, out = [];
  for (let j = 0; j < 15; j++) {
    const a = (i * 15 + j) * 3, b = (k * 15 + j) * 3;
    out.push([p[a] + (p[b] - p[a]) * w, p[a + 1] + (p[b + 1] - p[a + 1]) * w, p[a + 2] + (p[b + 2] - p[a + 2]) * w]);
  }
  return out;
}

// The clip's skeleton at its playhead, and along the bottom edge the clip's length with the
// matched span (start_s..end_s) and the playhead: all on the canvas (DOM writes per frame
// would cost a layout each).
function drawClip(li, slot, now) {
  const canvas = $(".clip-canvas", li);
  const c = clipData(slot.clip);
  const t = playhead(slot, now);
  const d = slot.duration || slot.end || 1;
  if (!c) {
    const [w, h] = fit(canvas);
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#55607a"; ctx.font = `${Math.round(h / 9)}px system-ui`; ctx.textAlign = "center";
    ctx.fillText(!state.library ? "no index poses" : !state.library.has_poses ? "no poses in index"
      : c === false ? "no poses for this clip" : "loading…", w / 2, h / 2);
  } else {
    const pose = clipPose(c, t);
    drawSkeleton(canvas, pose, pose[J.root][0], pose[J.root][2], c.floor, null);
  }
  const [w, h] = fit(canvas);
  const ctx = canvas.getContext("2d"), bar = Math.max(3, Math.round(h / 40)), y = h - bar - 2;
  ctx.fillStyle = "#222835"; ctx.fillRect(4, y, w - 8, bar);
  ctx.fillStyle = "#5b6b8c"; ctx.fillRect(4 + (w - 8) * slot.start / d, y, Math.max((w - 8) * (slot.end - slot.start) / d, 2), bar);
  ctx.fillStyle = "#ffffff"; ctx.fillRect(4 + (w - 8) * Math.min(t / d, 1) - 1, y - bar, 2, 3 * bar);
}

function drawTimeline(s) {
  const canvas = $(".timeline-canvas", s.el);
  const [w, h] = fit(canvas);
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, w, h);
  if (s.lastT === null) return;
  // A scrolling window of TIMELINE_S seconds; shorter (down to 10 s) while the stream is young.
  const right = s.lastT, span = Math.min(Math.max(right - (s.firstT ?? right), 10), TIMELINE_S);
  const left = right - span, x = (t) => ((t - left) / span) * w;
  ctx.fillStyle = "#2a3140";
  for (let t = Math.ceil(left / 5) * 5; t <= right; t += 5) ctx.fillRect(x(t), 0, 1, h);
  ctx.font = `${Math.round(h * 0.42)}px system-ui`; ctx.textBaseline = "middle";
  for (const span of s.spans) {
    const end = span.end === null ? right : span.end;
    if (end < left) continue;
    const x0 = Math.max(x(span.start), 0), x1 = Math.max(x(end), x0 + 2);
    const current = span === s.open;
    ctx.fillStyle = labelColour(span.label, current ? 58 : 38);
    ctx.fillRect(x0, h * 0.15, x1 - x0, h * 0.7);
    if (current) { ctx.strokeStyle = "#ffd166"; ctx.lineWidth = 2; ctx.strokeRect(x0 + 1, h * 0.15 + 1, x1 - x0 - 2, h * 0.7 - 2); }
    if (x1 - x0 > 40) { ctx.fillStyle = "#0c0f13"; ctx.fillText(span.label, x0 + 4, h / 2, x1 - x0 - 8); }
  }
}

let nDrawn = 0;
function draw() {
  const now = performance.now();
  nDrawn += 1;
  renderStatus();
  for (const s of state.streams.values()) {
    if ((state.focus && s.id !== state.focus) || !s.visible) continue;  // drawn when seen again
    if (s.dirtyMatches) { s.dirtyMatches = false; renderMatches(s); }
    if (s.dirtyEvents) { s.dirtyEvents = false; renderEvents(s); }
    const idle = (now - s.lastAt) / 1000;
    s.el.classList.toggle("idle", idle > IDLE_S);
    setText($(".age", s.el), idle > IDLE_S ? `idle ${idle.toFixed(0)} s` : s.lastT !== null ? `t ${s.lastT.toFixed(1)} s` : "");
    const sk = s.skeleton;
    drawSkeleton($(".live-canvas", s.el), sk ? sk.pos : null, s.follow ? s.follow[0] : 0, s.follow ? s.follow[1] : 0,
      s.floor ?? 0, s.open ? labelColour(s.open.label, 70) : null);
    setText($(".live-caption", s.el), sk ? "live" : "live · no skeleton topic from the daemon yet");
    const nm = $(".now-match", s.el);
    nm.hidden = !s.open;
    if (s.open) setText(nm, `● ${s.open.label} ${(Math.max(s.lastT - s.open.start, 0)).toFixed(1)} s`);
    // Library clips at half the rate of the live skeleton (with 16 performers: 80 canvases).
    if (nDrawn % 2 === 0 || state.focus) s.slots.forEach((slot, i) => { if (s.matchEls[i]) drawClip(s.matchEls[i], slot, now); });
    drawTimeline(s);
  }
}

let lastDraw = 0;
window.mwDrawMs = 0;  // how long a drawn frame takes (moving average), for the bench
function frame(t) {
  if (t - lastDraw >= FRAME_MS - 1) {
    lastDraw = t;
    const t0 = performance.now();
    draw();
    window.mwDrawMs += (performance.now() - t0 - window.mwDrawMs) * 0.05;
  }
  requestAnimationFrame(frame);
}

const m = /^#focus=(.+)$/.exec(location.hash);
if (m) state.focus = decodeURIComponent(m[1]);
$("#focus-nav button[data-focus='']").addEventListener("click", () => setFocus(""));
connect();
requestAnimationFrame(frame);
