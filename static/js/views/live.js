// Live: the running session from the websocket /api/live. Hip and knee in the therapist's units
// (reference red dashed, measured blue, as in the paper's figures), the six pressures (MPa), the
// phase and the time, plain-language badges (tracking, loop, link, stream), the 3D view.
// Drawing is bounded so that the page's main thread stays free for input (the emergency stop
// above all): at most DRAW_HZ redraws a second, each plot drawn only while it is on screen and
// the page visible, with no more points than the plot has pixel columns (min/max per column).
import { el, toDisplay, units, unitText } from "../forms.js";
import { MEAS, MUSCLE_COLOURS, MUSCLE_DASH, REF, timePlot } from "../plots.js";
import { remainingS } from "../stopbar.js";
import { fmt } from "../units.js";
import { viewerFrame } from "../viewer.js";
import { mountAdjust } from "../adjust.js";

const WINDOW_S = 10;          // seconds shown (500 samples per series at the stream's 50 Hz)
const RMS_WINDOW_S = 5;       // tracking error: running RMS over the last 5 s
const ACTIVE = new Set(["pending", "approaching", "running", "retreating"]);
// 30 redraws a second look continuous for a 10 s window, and cost a third less than drawing at
// the stream's 50 Hz (one redraw of the three plots is ~9 ms of the main thread in headless
// chromium with software raster: docs/dashboard.md).
const DRAW_HZ = 30;

// Per pixel column the first, least, greatest and last sample (M4): the drawn line is the same as
// with every sample, with at most 4 points a column. Series arrays share the time axis.
export function decimate(t, ys, columns) {
  const n = t.length;
  if (n <= 4 * columns || n < 2) return [t, ...ys];
  const t0 = t[0], span = t[n - 1] - t0 || 1;
  const keep = new Uint8Array(n);
  let start = 0;
  while (start < n) {
    const col = Math.min(columns - 1, Math.floor(((t[start] - t0) / span) * columns));
    let end = start;
    while (end + 1 < n && Math.min(columns - 1, Math.floor(((t[end + 1] - t0) / span) * columns)) === col) end++;
    keep[start] = 1; keep[end] = 1;
    for (const y of ys) {
      let lo = start, hi = start;
      for (let i = start + 1; i <= end; i++) { if (y[i] < y[lo]) lo = i; if (y[i] > y[hi]) hi = i; }
      keep[lo] = 1; keep[hi] = 1;
    }
    start = end + 1;
  }
  const idx = [];
  for (let i = 0; i < n; i++) if (keep[i]) idx.push(i);
  return [idx.map((i) => t[i]), ...ys.map((y) => idx.map((i) => y[i]))];
}

// Plain-language thresholds. Tracking: the paper's sine tracks within a few degrees RMS; loop:
// lateness against the control period; link: round trip against the period too.
function trackingBadge(rmsHipDeg, rmsKneeDeg) {
  if (rmsHipDeg === null) return ["info", "Tracking: waiting for data"];
  const worst = Math.max(rmsHipDeg, rmsKneeDeg);
  const words = `hip ${fmt(rmsHipDeg, 1)}°, knee ${fmt(rmsKneeDeg, 1)}° RMS over ${RMS_WINDOW_S} s`;
  if (worst < 3) return ["ok", `Tracking good: ${words}`];
  if (worst < 8) return ["warn", `Tracking fair: ${words}`];
  return ["bad", `Tracking poor: ${words}`];
}

function loopBadge(worstLateS, periodS) {
  if (worstLateS === null) return ["info", "Loop: waiting for data"];
  const ms = worstLateS * 1000;
  if (worstLateS < 0.5 * periodS) return ["ok", `Loop on time (worst ${fmt(ms, 1)} ms late in 2 s)`];
  if (worstLateS < 2 * periodS) return ["warn", `Loop slightly late (worst ${fmt(ms, 1)} ms in 2 s)`];
  return ["bad", `Loop late: ${fmt(ms, 1)} ms behind (period ${fmt(periodS * 1000, 0)} ms)`];
}

export function linkBadge(link, periodS) {
  if (link === null || link === undefined) return ["ok", "Link: simulator (no network)"];
  if (!link.connected) return ["bad", "Link: disconnected from the orthosis"];
  const rtt = link.rtt_ms, p99 = link.rtt_p99_ms;
  const loss = Number.isFinite(link.state_loss) ? link.state_loss : 0;
  const parts = [];
  parts.push(rtt === null || rtt === undefined ? "round trip not measured yet" : `round trip ${fmt(rtt, 1)} ms${p99 !== null && p99 !== undefined ? ` (p99 ${fmt(p99, 1)} ms)` : ""}`);
  parts.push(`${fmt(loss * 100, 1)} % of state packets lost`);
  if (link.command_loss !== null && link.command_loss !== undefined) parts.push(`${fmt(link.command_loss * 100, 1)} % of commands lost`);
  if (link.state_age_ms !== null && link.state_age_ms !== undefined) parts.push(`last state ${fmt(link.state_age_ms, 0)} ms old`);
  const periodMs = periodS * 1000;
  const bad = loss > 0.05 || (p99 ?? rtt ?? 0) > 4 * periodMs || (link.state_age_ms ?? 0) > 10 * periodMs;
  const warn = loss > 0.01 || (p99 ?? rtt ?? 0) > periodMs;
  return [bad ? "bad" : warn ? "warn" : "ok", `Link ${bad ? "poor" : warn ? "fair" : "good"}: ${parts.join(", ")}`];
}

function setBadge(node, [level, text]) {
  if (node.textContent !== text) node.textContent = text;
  const cls = `badge ${level}`;
  if (node.className !== cls) node.className = cls;
}

export async function mount(root, ctx) {
  const stream = ctx.stream;
  const session = ctx.session;
  const periodS = 1 / ctx.orthosis.rate_hz;
  const status = el("p", { id: "live-status", role: "status", "aria-live": "polite", text: "Waiting for the live stream…" });
  const badges = {
    stream: el("span", { id: "badge-stream", class: "badge" }),
    tracking: el("span", { id: "badge-tracking", class: "badge" }),
    loop: el("span", { id: "badge-loop", class: "badge" }),
    link: el("span", { id: "badge-link", class: "badge" }),
  };
  const hipBox = el("div", { id: "plot-live-hip", class: "plot" });
  const kneeBox = el("div", { id: "plot-live-knee", class: "plot" });
  const pBox = el("div", { id: "plot-live-pressure", class: "plot" });
  const toSetup = el("a", { href: "#/setup", text: "Set up a new session" });
  let frame = null;
  const viewerBox = el("section", { id: "live-viewer", "aria-label": "3D view" }, el("h2", { text: "The leg in 3D" }));
  const noViewer = (why) => viewerBox.append(el("p", { id: "viewer-missing", text: `The 3D view is not available: ${why}` }));
  // Embedded only when this server has it (/viewer/ is served by the app, behind the token).
  fetch("/viewer/", { method: "GET", credentials: "same-origin" }).then((r) => {
    if (!r.ok) { noViewer(`this server does not serve it (${r.status})`); return; }
    try {
      frame = viewerFrame();
      viewerBox.append(frame);
    } catch (error) { noViewer(error.message); }
  }, (error) => noViewer(error.message));
  root.append(el("h1", { text: "Live session" }), status,
    el("div", { class: "badges", role: "group", "aria-label": "Session health" }, badges.stream, badges.tracking, badges.loop, badges.link),
    el("div", { class: "live-grid" }, el("div", { class: "live-plots" }, hipBox, kneeBox, pBox), viewerBox), toSetup);
  const offAdjust = mountAdjust(root, ctx); // the live adjustment controls (adjust.js)

  // The bounded window: plain arrays, trimmed from the front.
  const buf = { t: [], hipRef: [], hip: [], kneeRef: [], knee: [], p: [[], [], [], [], [], []] };
  const err = []; // [t, hipErrDeg, kneeErrDeg] for the running RMS
  const late = []; // [t, lateness_s]
  let sessionId = null;
  let lastSeq = -1;
  let dirty = false;
  let lastLink = undefined;
  // redraws: frames that drew; plotDraws: plots drawn (a plot off screen is skipped); points: the
  // samples of the latest plot drawn (after decimation); hiddenFrames: frames skipped as hidden.
  const stats = { messages: 0, redraws: 0, plotDraws: 0, startedAt: performance.now(), lastRedrawAt: 0, maxGapMs: 0,
    hiddenFrames: 0, points: 0 };
  ctx.liveStats = stats;

  const u = unitText();
  const yLabel = units.mode === "rad" ? "model angle (rad)" : "flexion (°)";
  const plots = {
    hip: timePlot(hipBox, { title: "Hip", yLabel, height: 200, live: true,
      series: [{ label: `reference (${u})`, ...REF }, { label: `measured (${u})`, ...MEAS }], data: [[], [], []] }),
    knee: timePlot(kneeBox, { title: "Knee", yLabel, height: 200, live: true,
      series: [{ label: `reference (${u})`, ...REF }, { label: `measured (${u})`, ...MEAS }], data: [[], [], []] }),
    pressure: timePlot(pBox, { title: "Commanded pressures", yLabel: "pressure (MPa)", height: 220, live: true,
      yRange: [0, Math.max(0.5, ctx.orthosis.pressure_range_mpa[1])],
      series: ctx.orthosis.muscles.map((m, i) => ({ label: m.replaceAll("_", " "), stroke: MUSCLE_COLOURS[i], dash: MUSCLE_DASH[i], width: 1.5 })),
      data: [[], [], [], [], [], [], []] }),
  };
  Object.assign(ctx.plots, plots);

  function reset(id) {
    sessionId = id;
    lastSeq = -1;
    for (const k of ["t", "hipRef", "hip", "kneeRef", "knee"]) buf[k].length = 0;
    for (const a of buf.p) a.length = 0;
    err.length = 0;
    late.length = 0;
    dirty = true;
  }

  function trim(tNow) {
    let n = 0;
    while (n < buf.t.length && buf.t[n] < tNow - WINDOW_S) n++;
    if (n > 0) {
      for (const k of ["t", "hipRef", "hip", "kneeRef", "knee"]) buf[k].splice(0, n);
      for (const a of buf.p) a.splice(0, n);
    }
    let e = 0;
    while (e < err.length && err[e][0] < tNow - RMS_WINDOW_S) e++;
    if (e) err.splice(0, e);
    let l = 0;
    while (l < late.length && late[l][0] < tNow - 2) l++;
    if (l) late.splice(0, l);
  }

  function onMessage(kind, m) {
    if (kind !== "message" || m.type !== "state" || !m.session_id) return;
    stats.messages += 1;
    if (m.session_id !== sessionId) reset(m.session_id);
    if (m.seq === lastSeq) return;
    if (buf.t.length && m.time_s < buf.t[buf.t.length - 1]) reset(m.session_id);
    lastSeq = m.seq;
    buf.t.push(m.time_s);
    buf.hipRef.push(toDisplay("hip", m.hip_ref_rad));
    buf.hip.push(toDisplay("hip", m.hip_rad));
    buf.kneeRef.push(toDisplay("knee", m.knee_ref_rad));
    buf.knee.push(toDisplay("knee", m.knee_rad));
    for (let i = 0; i < 6; i++) buf.p[i].push(m.pressure_mpa[i]);
    // Errors in degrees whatever the display unit (the badge speaks degrees).
    err.push([m.time_s, (m.hip_ref_rad - m.hip_rad) * 180 / Math.PI, (m.knee_ref_rad - m.knee_rad) * 180 / Math.PI]);
    late.push([m.time_s, m.lateness_s]);
    lastLink = m.link;
    trim(m.time_s);
    dirty = true;
  }

  function rms(col) {
    if (!err.length) return null;
    let s = 0;
    for (const row of err) s += row[col] * row[col];
    return Math.sqrt(s / err.length);
  }

  function words() {
    if (!stream.connected) return "Live stream lost, reconnecting… Stop and Emergency stop still work.";
    if (!session.id) return "No session running. Start one from the Set-up view.";
    const parts = [`Session ${session.id}: ${session.status || "…"}`];
    if (session.status === "pending") {
      parts.push("preparing: nothing is commanded yet (on the rig it first waits until the leg hangs still)");
    } else if (ACTIVE.has(session.status)) {
      if (session.phase) parts.push(`phase: ${session.phase}`);
      if (session.time_s !== null) parts.push(`elapsed ${fmt(session.time_s, 1)} s`);
      const left = remainingS();
      if (left !== null) parts.push(`remaining ${fmt(left, 1)} s`);
    } else if (session.final && session.final.reason) {
      parts.push(session.final.reason);
    }
    return parts.join(" · ");
  }

  // Which plots are on screen (scrolled away, they are not drawn; drawn again when they return).
  const boxes = { hip: hipBox, knee: kneeBox, pressure: pBox };
  const onScreen = { hip: true, knee: true, pressure: true };
  const stale = { hip: false, knee: false, pressure: false };
  const seen = typeof IntersectionObserver === "function" ? new IntersectionObserver((entries) => {
    for (const e of entries) {
      const name = e.target.dataset.plot;
      onScreen[name] = e.isIntersecting;
      if (e.isIntersecting && stale[name]) dirty = true;
    }
  }) : null;
  for (const [name, box] of Object.entries(boxes)) { box.dataset.plot = name; if (seen) seen.observe(box); }

  function columns(plot) { return Math.max(16, Math.round(plot.bbox ? plot.bbox.width : plot.width)); } // device pixels

  function draw() {
    const sets = { hip: [buf.hipRef, buf.hip], knee: [buf.kneeRef, buf.knee], pressure: buf.p };
    let drew = false;
    for (const name of ["hip", "knee", "pressure"]) {
      if (!onScreen[name]) { stale[name] = true; continue; }
      const data = decimate(buf.t, sets[name], columns(plots[name]));
      plots[name].setData(data);
      stale[name] = false;
      stats.plotDraws += 1;
      stats.points = data[0].length;
      drew = true;
    }
    return drew;
  }

  let raf = 0;
  let lastBadgeAt = 0;
  // Draw credit: DRAW_HZ per second of frames, so the redraws average min(DRAW_HZ, the display's
  // frame rate) whatever that rate is (60 Hz, or ~35 Hz when the compositor is busy). A frame draws
  // when it holds at least half a draw's credit (frame intervals jitter around 1/60 s: a whole
  // draw's credit would often need a third frame); at most one draw is banked, and one owed.
  let credit = 1, lastFrameAt = 0;
  function frameTick(now) {
    raf = 0;
    if (document.visibilityState === "hidden") { stats.hiddenFrames += 1; return; } // resumed by visibilitychange
    raf = requestAnimationFrame(frameTick);
    if (lastFrameAt) credit = Math.min(1, credit + ((now - lastFrameAt) * DRAW_HZ) / 1000);
    lastFrameAt = now;
    if (dirty && credit >= 0.5) {
      dirty = false;
      credit = Math.max(-1, credit - 1);
      if (draw()) {
        stats.redraws += 1;
        if (stats.lastRedrawAt) stats.maxGapMs = Math.max(stats.maxGapMs, now - stats.lastRedrawAt);
        stats.lastRedrawAt = now;
      }
    }
    if (now - lastBadgeAt > 200) { // words at 5 Hz: readable, cheap
      lastBadgeAt = now;
      const text = words();
      if (status.textContent !== text) status.textContent = text;
      setBadge(badges.stream, stream.connected ? ["ok", "Live stream connected"] : ["bad", "Live stream lost, reconnecting"]);
      const running = ACTIVE.has(session.status);
      setBadge(badges.tracking, running || err.length ? trackingBadge(rms(1), rms(2)) : ["info", "Tracking: no session running"]);
      const worst = late.length ? Math.max(...late.map((r) => r[1])) : null;
      setBadge(badges.loop, loopBadge(worst, periodS));
      setBadge(badges.link, linkBadge(lastLink, periodS));
    }
  }
  const off = stream.on(onMessage);
  raf = requestAnimationFrame(frameTick);
  // A hidden page draws nothing (no frame is even asked for); it draws the newest window when shown.
  function onVisibility() {
    if (document.visibilityState !== "hidden" && !raf) {
      dirty = true; stats.lastRedrawAt = 0; lastFrameAt = 0; credit = 1;
      raf = requestAnimationFrame(frameTick);
    }
  }
  document.addEventListener("visibilitychange", onVisibility);

  function resize() {
    for (const [name, p] of Object.entries(plots)) {
      const box = { hip: hipBox, knee: kneeBox, pressure: pBox }[name];
      p.setSize({ width: Math.max(320, Math.min((box.clientWidth || 640) - 10, 1100)), height: p.height });
    }
  }
  window.addEventListener("resize", resize);

  return () => {
    offAdjust();
    off();
    cancelAnimationFrame(raf);
    document.removeEventListener("visibilitychange", onVisibility);
    if (seen) seen.disconnect();
    window.removeEventListener("resize", resize);
    for (const p of Object.values(plots)) p.destroy();
    if (frame) frame.src = "about:blank";
  };
}
