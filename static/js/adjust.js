// Live adjustment on the Live view: while a session is in its run phase the operator changes each
// joint's amplitude (% of the set amplitude), the speed (the cycle period), the base force and,
// where the session's controller has one, its guidance (% of the tuned feedback gains): a − and a
// + button (one step from the current setting) and a field (type a value, Enter or Set) per
// setting. Each calls POST /api/sessions/{id}/adjust; the answer is shown next to the control in
// words: what was set and when it ramps in, or why it was refused (nothing changed then).
// mountAdjust(root, ctx) appends the panel and returns its unmount.
import { api } from "./api.js";
import { el, field, markError, num } from "./forms.js";
import { fmt } from "./units.js";

// scale: displayed = value x scale. step: one press of − / + in displayed units. min, max: what
// the request may carry at all (app/server/models.py AdjustRequest), in displayed units; whether
// the orthosis can follow a value within them is the server's check.
const CONTROLS = [
  { name: "hip_amplitude_fraction", label: "Hip amplitude", unit: "% of the set amplitude", scale: 100, step: 5, digits: 0, min: 0, max: 200 },
  { name: "knee_amplitude_fraction", label: "Knee amplitude", unit: "% of the set amplitude", scale: 100, step: 5, digits: 0, min: 0, max: 200 },
  { name: "period_s", label: "Speed: cycle period", unit: "s per cycle", scale: 1, step: 0.1, digits: 2, min: 0.01, max: 20 },
  { name: "base_force_n", label: "Base force (co-contraction)", unit: "N", scale: 1, step: 10, digits: 0, min: 0, max: 1000 },
  { name: "guidance_fraction", label: "Guidance (feedback gains)", unit: "% of the tuned gains", scale: 100, step: 10, digits: 0, min: 0, max: 100 },
];
const POLL_MS = 500;
const ACTIVE = new Set(["pending", "approaching", "running", "retreating"]);

export function mountAdjust(root, ctx) {
  const session = ctx.session;
  const note = el("p", { id: "adjust-note", role: "status", "aria-live": "polite", text: "" });
  const rows = {};
  const panel = el("section", { id: "live-adjust", class: "adjust", "aria-label": "Adjust the running session" },
    el("h2", { text: "Adjust while it runs" }), note);
  let settings = null;   // the server's (GET /api/sessions/{id} settings, or the last answer's)
  let sessionId = null;
  let busy = false;

  for (const c of CONTROLS) {
    const f = field({ id: `adjust-${c.name}`, label: `${c.label} [${c.unit}]`, step: String(c.step), name: c.name });
    const minus = el("button", { type: "button", class: "adjust-step", id: `adjust-${c.name}-minus`,
      "aria-label": `${c.label}: one step less (${c.step} ${c.unit})`, text: "−" });
    const plus = el("button", { type: "button", class: "adjust-step", id: `adjust-${c.name}-plus`,
      "aria-label": `${c.label}: one step more (${c.step} ${c.unit})`, text: "+" });
    const set = el("button", { type: "button", id: `adjust-${c.name}-set`, text: "Set" });
    const said = el("span", { class: "adjust-said", id: `adjust-${c.name}-said`, role: "status", "aria-live": "polite" });
    f.input.after(minus, plus, set);
    f.error.before(said);
    f.wrap.classList.add("adjust-row");
    rows[c.name] = { c, ...f, minus, plus, set, said };
    minus.addEventListener("click", () => step(c.name, -1));
    plus.addEventListener("click", () => step(c.name, +1));
    set.addEventListener("click", () => typed(c.name));
    f.input.addEventListener("keydown", (event) => { if (event.key === "Enter") { event.preventDefault(); typed(c.name); } });
    panel.append(f.wrap);
  }
  root.append(panel);

  const shown = (c, value) => (value === null || value === undefined ? "" : String(Number((value * c.scale).toFixed(c.digits))));

  function clearRow(r) {
    r.input.removeAttribute("aria-invalid");
    r.error.textContent = "";
    r.error.hidden = true;
  }

  // DOM writes only where something changed (the Live view redraws its plots at the display's rate).
  const put = (node, key, value) => { if (node[key] !== value) node[key] = value; };

  function render() {
    const running = session.id === sessionId && session.status === "running" && session.phase === "run" && settings;
    const words = !session.id ? "No session: the settings can be changed while a session runs."
      : !settings ? "Reading the session's settings…"
        : running ? `Changes ramp in over ${fmt(settings.ramp_s, 1)} s; each is checked first, as a new session is.`
          : ACTIVE.has(session.status) ? `Adjustable in the run phase (the session is ${session.status}).`
            : `The session is ${session.status || "over"}: nothing to adjust.`;
    put(note, "textContent", words);
    for (const r of Object.values(rows)) {
      const none = settings && r.c.name === "guidance_fraction" && settings.guidance_fraction === null;
      put(r.wrap, "hidden", Boolean(none));
      const off = Boolean(!running || busy);
      for (const b of [r.minus, r.plus, r.set]) put(b, "disabled", off);
      put(r.input, "disabled", !running);
      put(r.hint, "textContent", settings && !none ? `now ${shown(r.c, settings[r.c.name])}` : "");
      if (settings && document.activeElement !== r.input && r.input.dataset.shown !== shown(r.c, settings[r.c.name])) {
        r.input.value = shown(r.c, settings[r.c.name]);
        r.input.dataset.shown = r.input.value;
      }
    }
  }

  async function load(id) {
    try {
      const out = await api.get(`/api/sessions/${encodeURIComponent(id)}`, { timeoutMs: 3000 });
      if (id === sessionId) settings = out.settings || null;
    } catch (_) { /* next poll */ }
    render();
  }

  async function send(name, displayed) {
    const r = rows[name];
    clearRow(r);
    if (displayed === null || !Number.isFinite(displayed)) {
      markError(r.input, `${r.c.label}: type a number (${r.c.unit})`);
      return;
    }
    if (displayed < r.c.min || displayed > r.c.max) {
      markError(r.input, `Not changed: ${r.c.label} goes from ${r.c.min} to ${r.c.max} (${r.c.unit}); ${displayed} is outside`);
      return;
    }
    const id = sessionId;
    busy = true;
    render();
    r.said.textContent = "Checking…";
    try {
      const out = await api.post(`/api/sessions/${encodeURIComponent(id)}/adjust`, { [name]: displayed / r.c.scale },
        { timeoutMs: 5000 });
      if (id !== sessionId) return;
      settings = out.settings;
      const value = shown(r.c, settings[name]);
      r.input.value = value;
      r.input.dataset.shown = value;
      r.said.textContent = out.changes.length
        ? `Set to ${value} (${r.c.unit}): ramps in from ${fmt(out.ramp_start_s, 2)} s to ${fmt(out.ramp_end_s, 2)} s`
        : `Already ${value}: nothing to change`;
    } catch (error) {
      r.said.textContent = "";
      const why = (error.fields && (error.fields[name] || error.fields.body)) || error.message;
      markError(r.input, `Not changed: ${why}`);
    } finally {
      busy = false;
      render();
    }
  }

  function step(name, sign) {
    const r = rows[name];
    if (!settings) return;
    const now = Number(shown(r.c, settings[name]));
    send(name, Math.min(r.c.max, Math.max(r.c.min, Number((now + sign * r.c.step).toFixed(6)))));
  }

  function typed(name) {
    send(name, num(rows[name].input));
  }

  let ticks = 0;
  const timer = setInterval(() => {
    ticks += 1;
    if (session.id !== sessionId) {
      sessionId = session.id;
      settings = null;
      for (const r of Object.values(rows)) { clearRow(r); r.said.textContent = ""; r.input.dataset.shown = ""; }
      if (sessionId) load(sessionId);
    } else if (sessionId && !busy && (!settings || ticks % 4 === 0)) {
      load(sessionId); // also what another page changed
    }
    render();
  }, POLL_MS);
  render();

  return () => { clearInterval(timer); panel.remove(); };
}

// ------------------------------------------------------------------ the session page
// A finished (or running) session's adjustments on its time axis: per change (one request may
// change several settings) a shaded band over its ramp with a line at its start and a label, on
// each of the given uPlot time plots; and a table of them (time, setting, old → new, who).
const BY_NAME = Object.fromEntries(CONTROLS.map((c) => [c.name, c]));

function valueText(name, value) {
  const c = BY_NAME[name];
  if (!c || value === null || value === undefined) return String(value);
  return String(Number((value * c.scale).toFixed(c.digits)));
}

function changeText(e) {
  const c = BY_NAME[e.field];
  const label = c ? c.label.toLowerCase() : e.field;
  return `${label} ${valueText(e.field, e.old)} → ${valueText(e.field, e.new)}${c ? ` ${c.unit.split(" ")[0]}` : ""}`;
}

function groups(events) {
  const out = [];
  for (const e of (events || []).filter((x) => x.kind === "adjust")) {
    const last = out[out.length - 1];
    if (last && last.request_id === e.request_id && last.time_s === e.time_s) last.items.push(e);
    else out.push({ request_id: e.request_id, time_s: e.time_s, end_s: e.ramp_end_s ?? e.time_s, items: [e] });
  }
  return out;
}

export function markAdjustments(plots, events) {
  const marks = groups(events);
  if (!marks.length) return 0;
  for (const u of plots.filter(Boolean)) {
    u.hooks.draw = u.hooks.draw || [];
    u.hooks.draw.push((p) => {
      const g = p.ctx;
      const { left, top, width, height } = p.bbox;
      g.save();
      g.beginPath();
      g.rect(left, top, width, height);
      g.clip();
      const px = devicePixelRatio || 1;
      g.font = `${Math.round(11 * px)}px sans-serif`;
      g.textAlign = "left";
      g.textBaseline = "top";
      marks.forEach((m, k) => {
        const x0 = p.valToPos(m.time_s, "x", true), x1 = p.valToPos(m.end_s, "x", true);
        g.fillStyle = "rgba(255, 160, 0, 0.18)";
        g.fillRect(x0, top, Math.max(1, x1 - x0), height);
        g.strokeStyle = "#e65100";
        g.setLineDash([4, 3]);
        g.beginPath();
        g.moveTo(x0, top);
        g.lineTo(x0, top + height);
        g.stroke();
        g.fillStyle = "#bf360c";
        g.fillText(m.items.map(changeText).join(", "), x0 + 3 * px, top + (2 + 14 * (k % 3)) * px);  // staggered
      });
      g.restore();
    });
    u.redraw(false, false);
  }
  return marks.length;
}

export function adjustmentsTable(events) {
  const rows = (events || []).filter((e) => e.kind === "adjust");
  const table = el("table", { class: "kv", id: "session-adjustments" }, el("caption", { text: rows.length
    ? "Live adjustments (shaded on the figures over their ramps)" : "Live adjustments: none" }));
  if (!rows.length) return table;
  const head = el("tr", {}, ...["Time [s]", "Setting", "Old → new", "Ramp done [s]", "By"].map((t) => el("th", { scope: "col", text: t })));
  const body = el("tbody", {}, ...rows.map((e) => el("tr", {},
    el("td", { text: fmt(e.time_s, 2) }), el("td", { text: BY_NAME[e.field] ? `${BY_NAME[e.field].label} [${BY_NAME[e.field].unit}]` : e.field }),
    el("td", { text: `${valueText(e.field, e.old)} → ${valueText(e.field, e.new)}` }),
    el("td", { text: fmt(e.ramp_end_s, 2) }), el("td", { text: e.user || "–" }))));
  table.append(el("thead", {}, head), body);
  return table;
}
