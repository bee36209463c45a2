// The stop bar: Stop (soft: back to rest, then vent) and Emergency stop (vents at once), always in
// view, first in the tab order, Alt+S / Alt+E from anywhere. Plain REST with short timeouts and
// retries, so they work when the live stream has dropped; the session to stop comes from the
// stream, else from GET /api/sessions?limit=1. #session-state says status, phase and the time.
import { api } from "./api.js";
import { stream } from "./stream.js";
import { fmt } from "./units.js";

const ACTIVE = new Set(["pending", "approaching", "running", "retreating"]);
const PHASE_STATUS = { approach: "approaching", run: "running", retreat: "retreating" };

// The session as the page knows it (the Live view reads it too).
export const session = {
  id: null, status: null, phase: null, time_s: null,
  runStartS: null,   // session clock when the run phase began (seen on the stream)
  durationS: null,   // the run's duration (from the set-up that started it)
  final: null,       // GET /api/sessions/{id} once it ended
};

let ctx = null;
let feedback = "";       // the outcome of the last button press, shown with the state
let feedbackUntil = 0;

export function rememberDuration(id, durationS) {
  try { sessionStorage.setItem(`airgait.duration.${id}`, String(durationS)); } catch (_) { /* private mode */ }
  if (session.id === id) session.durationS = durationS; // the stream may have seen it first
}

function durationOf(id) {
  const v = Number(sessionStorage.getItem(`airgait.duration.${id}`));
  return Number.isFinite(v) && v > 0 ? v : null;
}

function say(text, ms = 6000) {
  feedback = text;
  feedbackUntil = performance.now() + ms;
  render();
}

export function stateText() {
  const parts = [];
  if (!stream.connected) parts.push("Live stream lost, reconnecting (Stop and Emergency stop still work)");
  if (session.id && session.status && ACTIVE.has(session.status)) {
    parts.push(`Session ${session.id}: ${session.status}`);
    if (session.phase) parts.push(`phase ${session.phase}`);
    if (session.time_s !== null) parts.push(`${fmt(session.time_s, 1)} s elapsed`);
    const left = remainingS();
    if (left !== null) parts.push(`${fmt(left, 1)} s left`);
  } else if (session.id && session.status) {
    parts.push(`Session ${session.id}: ${session.status}${session.final && session.final.reason ? ` (${session.final.reason})` : ""}`);
  } else if (stream.connected) {
    parts.push("No session running");
  }
  if (feedback && performance.now() < feedbackUntil) parts.push(feedback);
  return parts.join(" · ");
}

export function remainingS() {
  if (session.durationS === null || session.time_s === null) return null;
  if (session.phase === "run" && session.runStartS !== null) {
    return Math.max(0, session.durationS - (session.time_s - session.runStartS));
  }
  if (session.phase === "approach") return session.durationS; // the run has not begun
  return null;
}

let lastText = "";
function render() {
  const text = stateText();
  if (text !== lastText) {
    document.getElementById("session-state").textContent = text;
    lastText = text;
  }
}

function newSession(id) {
  Object.assign(session, { id, status: null, phase: null, time_s: null, runStartS: null,
    durationS: durationOf(id), final: null });
}

async function ended(id) {
  // The stream went idle after this session: ask the server how it ended.
  for (let attempt = 0; attempt < 5; attempt++) {
    try {
      const out = await api.get(`/api/sessions/${encodeURIComponent(id)}`, { timeoutMs: 2000 });
      if (session.id !== id) return;
      if (ACTIVE.has(out.status)) { await new Promise((r) => setTimeout(r, 200)); continue; }
      session.status = out.status;
      session.final = out;
      if (out.status === "aborted" || out.status === "interrupted") {
        ctx.alarm(`Session ${id} ${out.status}: ${out.reason || "no reason given"}`);
      }
      render();
      return;
    } catch (_) {
      await new Promise((r) => setTimeout(r, 300));
    }
  }
}

function onMessage(kind, m) {
  if (kind === "message") {
    if (m.type === "state" && m.session_id) {
      if (m.session_id !== session.id) newSession(m.session_id);
      if (m.phase === "run" && session.phase === "approach") session.runStartS = m.time_s;
      if (m.phase === "run" && session.runStartS === null && session.phase === null && m.time_s < 0.05) {
        session.runStartS = 0; // no approach phase (corrected if an approach follows)
      }
      // The server's status is "running" from the loop's start; the phase says more.
      session.status = m.status === "running" && PHASE_STATUS[m.phase] ? PHASE_STATUS[m.phase] : m.status;
      session.phase = m.phase;
      session.time_s = m.time_s;
      if (ACTIVE.has(m.status)) ctx.alarm(null);
    } else if (m.type === "idle" && session.id && ACTIVE.has(session.status)) {
      session.status = "ending";
      ended(session.id);
    } else if (m.type === "idle" && m.status && ACTIVE.has(m.status) && !session.final) {
      // A session is accepted but not yet moving (pending): learn its id from the index.
      poll();
    }
  }
  render();
}

// While the stream is down: the newest session from the index, once a second.
async function poll() {
  try {
    const list = await api.get("/api/sessions?limit=1", { timeoutMs: 1500 });
    const row = list.items[0];
    if (!row) return;
    if (row.id !== session.id) {
      if (!ACTIVE.has(row.status)) return; // an old session: nothing running
      newSession(row.id);
    }
    if (ACTIVE.has(row.status)) {
      session.status = row.status;
      if (row.live) { session.phase = row.live.phase; session.time_s = row.live.time_s; }
    } else if (ACTIVE.has(session.status) || session.status === "ending") {
      session.status = row.status;
      session.final = row;
      if (row.status === "aborted" || row.status === "interrupted") {
        ctx.alarm(`Session ${row.id} ${row.status}: ${row.reason || "no reason given"}`);
      }
    }
    render();
  } catch (_) { /* the server did not answer; try again */ }
}

// The session to stop: the stream's, else the index's newest if it is still going.
async function runningSessionId() {
  if (stream.connected && stream.last && stream.last.type === "state" && stream.last.session_id) {
    return stream.last.session_id;
  }
  for (let attempt = 0; attempt < 3; attempt++) {
    try {
      const list = await api.get("/api/sessions?limit=1", { timeoutMs: 1500 });
      const row = list.items[0];
      return row && ACTIVE.has(row.status) ? row.id : null;
    } catch (_) { /* retry */ }
  }
  return session.id && ACTIVE.has(session.status) ? session.id : null;
}

async function withRetries(fn, tries) {
  let last;
  for (let attempt = 0; attempt < tries; attempt++) {
    try { return await fn(); } catch (error) {
      last = error;
      if (error.status && error.status !== 0 && error.status < 500) throw error; // a real answer
    }
  }
  throw last;
}

export async function softStop() {
  say("Stopping…");
  try {
    const id = await runningSessionId();
    if (!id) { say("Stop: no session is running"); return null; }
    const out = await withRetries(() => api.post(`/api/sessions/${encodeURIComponent(id)}/stop`, undefined,
      { timeoutMs: 1500 }), 3);
    say(out.stopped ? "Stop sent: the leg returns to rest, then the muscles vent" : `Stop: ${out.detail}`);
    return out;
  } catch (error) {
    say(`Stop failed: ${error.message}. Press Emergency stop.`, 30000);
    return null;
  }
}

// The emergency stop. Its request leaves first, before anything else the press causes on the page
// (the request is started synchronously inside the input event's handler; the words come after),
// so the time from the press to the vent is the network's and the server's, not the page's.
export const estopLog = [];   // the latest presses: {how, eventMs, sentMs} (performance.now() clock)

export async function emergencyStop(how = "call", eventMs = null) {
  const sentMs = performance.now();
  const sending = withRetries(() => api.post("/api/stop", undefined, { timeoutMs: 1000 }), 5);
  estopLog.push({ how, eventMs, sentMs });
  if (estopLog.length > 20) estopLog.shift();
  say("Emergency stop…");
  try {
    const out = await sending;
    say(out.stopped ? "Emergency stop sent: every muscle vents at once" : "Emergency stop: no session was running");
    return out;
  } catch (error) {
    say(`Emergency stop failed: ${error.message}. Use the rig's hardware stop.`, 60000);
    return null;
  }
}

// The button acts on the press (pointerdown: mouse, touch or pen), as a hardware stop button
// does, not on the release a click waits for. A click without a press before it (Enter or Space
// on the focused button, assistive technology) stops too; the click that ends a press does not
// send the stop twice.
let pressedAt = -Infinity;
function onEstopPointer(event) {
  if (!event.isPrimary || event.button !== 0) return;
  pressedAt = performance.now();
  emergencyStop(event.pointerType || "pointer", event.timeStamp);
}
function onEstopClick(event) {
  if (performance.now() - pressedAt < 2000) return; // the end of a press already handled
  emergencyStop("click", event.timeStamp);
}

export function install(appCtx) {
  ctx = appCtx;
  document.getElementById("btn-stop").addEventListener("click", softStop);
  const estop = document.getElementById("btn-estop");
  estop.addEventListener("pointerdown", onEstopPointer);
  estop.addEventListener("click", onEstopClick);
  // Capture on the window: no view's own key handler runs first or can swallow the shortcut.
  window.addEventListener("keydown", (event) => {
    if (!event.altKey || event.ctrlKey || event.metaKey) return;
    if (event.code === "KeyE") {
      event.preventDefault();
      if (!event.repeat) emergencyStop("Alt+E", event.timeStamp);
    } else if (event.code === "KeyS") { event.preventDefault(); if (!event.repeat) softStop(); }
  }, { capture: true });
  stream.on(onMessage);
  setInterval(() => {
    if (!stream.connected) poll();
    render();
  }, 1000);
  render();
}
