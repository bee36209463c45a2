// The dashboard shell: a hash router over the views in ./views/, the stop bar, the alarm.
// Each view module exports `async mount(el, ctx, params)`, which may return an unmount function.
import { api } from "./api.js";
import { connect, dropForTest, stream } from "./stream.js";
import { emergencyStop, estopLog, install as installStopBar, rememberDuration, session, softStop } from "./stopbar.js";

const ROUTES = [
  [/^#\/patients$/, "./views/patients.js"],
  [/^#\/setup$/, "./views/setup.js"],
  [/^#\/live$/, "./views/live.js"],
  [/^#\/history$/, "./views/history.js"],
  [/^#\/sessions\/([A-Za-z0-9._-]+)$/, "./views/session.js"],
  [/^#\/patients\/([A-Za-z0-9._-]+)\/progress$/, "./views/progress.js"],
];

export const ctx = {
  api,
  orthosis: null,                    // GET /api/orthosis
  patientId: sessionStorage.getItem("airgait.patient") || null,
  setPatient(id) {
    ctx.patientId = id;
    if (id) sessionStorage.setItem("airgait.patient", id); else sessionStorage.removeItem("airgait.patient");
    document.getElementById("patient-badge").textContent = id ? `Patient: ${id}` : "No patient chosen";
  },
  alarm(message) {
    const el = document.getElementById("alarm");
    if (!message) { el.hidden = true; el.textContent = ""; return; }
    el.hidden = false;
    el.textContent = message;
  },
  navigate(hash) { if (location.hash === hash) route(); else location.hash = hash; },
  stream,                            // the live websocket (stream.js)
  session,                           // the session the stop bar tracks (stopbar.js)
  softStop, emergencyStop, rememberDuration, dropForTest,
  estopLog,                          // the latest emergency-stop presses (stopbar.js; the browser tests read it)
  plots: {},                         // the uPlot instances of the mounted view, by name (tests read them)
};
window.airgait = ctx; // for the browser tests and the curious engineer

let unmount = null;

let routeNo = 0;

async function route() {
  const hash = location.hash || "#/patients";
  const view = document.getElementById("view");
  const no = ++routeNo;
  if (typeof unmount === "function") { try { unmount(); } catch (_) { /* ignore */ } }
  unmount = null;
  // Each view mounts into its own container: a slower, older mount (its awaits still running
  // when the route changed) writes into a detached one and is unmounted when it resolves.
  const box = document.createElement("div");
  box.className = "view-box";
  view.replaceChildren(box);
  ctx.plots = {};
  for (const a of document.querySelectorAll("#nav a")) {
    a.toggleAttribute("aria-current", hash.startsWith(a.getAttribute("href")));
  }
  for (const [pattern, module] of ROUTES) {
    const match = hash.match(pattern);
    if (!match) continue;
    try {
      const mod = await import(module);
      const off = await mod.mount(box, ctx, match.slice(1));
      if (no !== routeNo) { if (typeof off === "function") { try { off(); } catch (_) { /* ignore */ } } return; }
      unmount = off;
    } catch (error) {
      if (no === routeNo) box.textContent = `This view could not be shown: ${error.message}`;
    }
    return;
  }
  box.textContent = "No such page.";
}

async function start() {
  // The stop bar first: its buttons work whatever happens to the rest of the page.
  installStopBar(ctx);
  connect();
  ctx.setPatient(ctx.patientId);
  try {
    ctx.orthosis = await api.get("/api/orthosis");
  } catch (error) {
    ctx.alarm(`Not signed in or server unreachable: ${error.message}`);
    return;
  }
  window.addEventListener("hashchange", route);
  await route();
  ctx.readyAt = performance.now(); // the first view is on screen (the browser tests read it)
}

start();
