// Session page (#/sessions/<id>): status, reason, settings, metrics, downloads; the paper-style
// figures of the session drawn from its log (log.csv fetched and parsed here): hip and knee
// flexion against time, the six pressures, and the ankle paths (GET /api/sessions/{id}/ankle:
// the server's forward kinematics with the session's link lengths); the 3D view beside them.
import { DEG, fmt, hipFlexionDeg, kneeFlexionDeg } from "../units.js";
import { parseLog } from "../csv.js";
import { angleFigures, ankleFigure, linkStyles, pressureFigure, register, unregister } from "../figures.js";
import { viewerFrame } from "../viewer.js";
import { diagnosisPanel } from "../diagnosis.js";
import { adjustmentsTable, markAdjustments } from "../adjust.js";
import { FINISHED, controllerText, downloads, h, romDeg, romText, statusBadge, trajectoryText, when } from "./history.js";

// A log larger than this is not parsed in the page (about 250 bytes a row): download it instead.
const MAX_LOG_BYTES = 60e6;
const PLOTS = ["session_hip", "session_knee", "session_pressure", "session_ankle"];

function kv(caption, rows) {
  return h("table", { class: "kv" }, h("caption", { text: caption }),
    h("tbody", {}, ...rows.map(([key, text, col]) => h("tr", {}, h("th", { scope: "row", text: key }),
      h("td", { dataset: col ? { col } : {}, text })))));
}

function settingsTable(s, session) {
  const meanHip = s.hip_mean_rad !== null ? hipFlexionDeg(s.hip_mean_rad) : null;
  const meanKnee = s.knee_mean_rad !== null ? kneeFlexionDeg(s.knee_mean_rad) : null;
  return kv("Settings", [
    ["Patient", session.patient_id || "–", "patient"],
    ["Trajectory", trajectoryText(s), "trajectory"],
    ["Hip flexion mean ± amplitude [deg]", `${fmt(meanHip)} ± ${fmt(s.hip_amplitude_rad !== null ? s.hip_amplitude_rad * DEG : null)}`, "hip_sine"],
    ["Knee flexion mean ± amplitude [deg]", `${fmt(meanKnee)} ± ${fmt(s.knee_amplitude_rad !== null ? s.knee_amplitude_rad * DEG : null)}`, "knee_sine"],
    ["Controller, base force", controllerText(s), "controller"],
    ["Lag compensation", s.lag_compensation === null ? "–" : (s.lag_compensation ? "on" : "off"), "lag"],
    ["Planned run [s]", fmt(s.planned_duration_s, 1), "planned"],
    ["Run phase in the log [s]", fmt(s.run_s, 2), "run_s"],
    ["Whole session [s]", fmt(s.session_time_s, 2), "session_time_s"],
    ["Cycles", fmt(s.cycles, 1), "cycles"],
    ["Control periods (log rows)", s.periods === null ? "–" : String(s.periods), "periods"],
    ["Started", when(s.started), "started"],
    ["Ended", when(s.ended), "ended"],
    ["Notes", session.notes || "–", "notes"],
  ]);
}

function metricsTable(s) {
  const pair = (obj, j, k = DEG, d = 2) => (obj && obj[j] !== null && obj[j] !== undefined ? fmt(obj[j] * k, d) : "–");
  return kv(`Tracking (run phase${s.metrics_source === "log" ? ", computed from the log" : ""})`, [
    ["Hip RMS error [deg]", pair(s.rmse_rad, "hip"), "rms_hip_deg"],
    ["Knee RMS error [deg]", pair(s.rmse_rad, "knee"), "rms_knee_deg"],
    ["Hip max error [deg]", pair(s.max_error_rad, "hip"), "max_hip_deg"],
    ["Knee max error [deg]", pair(s.max_error_rad, "knee"), "max_knee_deg"],
    ["Hip delay [ms]", pair(s.delay_s, "hip", 1000, 0), "delay_hip_ms"],
    ["Knee delay [ms]", pair(s.delay_s, "knee", 1000, 0), "delay_knee_ms"],
    ["Ankle RMS error [mm]", fmt(s.ankle_rmse_m !== null ? s.ankle_rmse_m * 1000 : null, 1), "ankle_rmse_mm"],
    ["Ankle path deviation [mm]", fmt(s.ankle_path_deviation_m !== null ? s.ankle_path_deviation_m * 1000 : null, 1), "ankle_dev_mm"],
    ["Saturated [% of time]", fmt(s.saturation_fraction !== null ? s.saturation_fraction * 100 : null, 1), "saturation_pct"],
    ["Hip flexion reached [deg]", `${romText(romDeg(s, "hip"))} (reference ${romText(romDeg(s, "hip", "rom_ref_rad"))})`, "rom_hip_deg"],
    ["Knee flexion reached [deg]", `${romText(romDeg(s, "knee"))} (reference ${romText(romDeg(s, "knee", "rom_ref_rad"))})`, "rom_knee_deg"],
  ]);
}

// "approach 0.00-2.80 s, run 2.81-4.33 s, retreat ..." from the log's phase column.
function phaseSpans(log) {
  const phase = log.text.phase;
  if (!phase) return "";
  const t = log.columns.time_s;
  const spans = [];
  for (let i = 0; i < log.rows; i++) {
    if (!spans.length || spans[spans.length - 1].name !== phase[i]) spans.push({ name: phase[i], t0: t[i], t1: t[i] });
    else spans[spans.length - 1].t1 = t[i];
  }
  return spans.map((p) => `${p.name} ${fmt(p.t0, 2)}–${fmt(p.t1, 2)} s`).join(", ");
}

async function viewerPanel(ctx, id) {
  const panel = h("section", { class: "viewer-panel", "aria-label": "3D view" }, h("h2", { text: "3D view" }));
  try {
    const r = await fetch("/viewer/", { credentials: "same-origin" });
    if (!r.ok) throw new Error(`${r.status}`);
    const frame = viewerFrame({ title: `3D view of the orthosis and the ankle paths of session ${id}` });
    frame.dataset.session = id;
    panel.append(frame);
    ctx.viewerSession = id;
    window.dispatchEvent(new CustomEvent("airgait:show-session", { detail: { id } }));
  } catch (_) {
    panel.append(h("p", { class: "note", id: "viewer-missing", text: "The 3D view is not available on this server; the figures show the same paths." }));
  }
  return panel;
}

export async function mount(el, ctx, params) {
  linkStyles();
  const id = params[0];
  const head = h("div", { class: "session-head" }, h("h1", { text: `Session ${id}` }));
  const status = h("div", { id: "session-status", role: "status" });
  const tables = h("div", { class: "session-tables" });
  const figs = h("div", { class: "column", id: "session-figures" });
  const side = h("div", { class: "column side" });
  const figNote = h("p", { class: "note", id: "figures-note", "aria-live": "polite", text: "Loading the log…" });
  el.append(head, status, tables, h("h2", { text: "Figures" }), figNote, h("div", { class: "figures" }, figs, side));
  el.dataset.figures = "loading";

  let session, summary;
  try {
    [session, summary] = await Promise.all([ctx.api.get(`/api/sessions/${id}`), ctx.api.get(`/api/sessions/${id}/summary`, { timeoutMs: 60000 })]);
  } catch (error) {
    status.textContent = error.status === 404 ? `No session ${id}.` : `The session could not be loaded: ${error.message}`;
    figNote.textContent = "";
    el.dataset.figures = "none";
    return () => unregister(ctx, PLOTS);
  }
  status.append(...[statusBadge(session.status), session.reason ? h("span", { class: "reason", id: "session-reason", text: ` ${session.reason}` }) : null,
    " ", downloads(session.links, id),
    session.patient_id ? h("span", {}, " · ", h("a", { href: `#/patients/${session.patient_id}/progress`, text: `Progress of ${session.patient_id}` })) : null,
    " · ", h("a", { href: "#/history", text: "History" })].filter((c) => c !== null));
  tables.append(settingsTable(summary, session), metricsTable(summary), adjustmentsTable(session.adjustments));
  if (summary.problem) tables.append(h("p", { class: "note", id: "summary-problem", text: summary.problem }));
  const diagnosis = diagnosisPanel(ctx, session);
  tables.insertAdjacentElement("afterend", diagnosis);
  const ankleBox = h("div", { id: "ankle-box" });
  side.append(ankleBox, await viewerPanel(ctx, id));

  // The figures from the log.
  try {
    const t0 = performance.now();
    const response = await ctx.api.get(session.links.log, { timeoutMs: 60000, raw: true });
    const bytes = Number(response.headers.get("content-length") || 0);
    if (bytes > MAX_LOG_BYTES) {
      throw new Error(`the log is ${(bytes / 1e6).toFixed(0)} MB, more than this page draws ` +
        `(${MAX_LOG_BYTES / 1e6} MB, about ${Math.round(MAX_LOG_BYTES / 250 / 200 / 60)} min at 200 Hz); download it instead`);
    }
    const log = parseLog(await response.text());
    const angles = angleFigures(figs, log);
    register(ctx, "session_hip", angles.plots.hip);
    register(ctx, "session_knee", angles.plots.knee);
    const muscles = (ctx.orthosis && ctx.orthosis.muscles) || ["hip_flexor", "hip_extensor", "knee_flexor",
      "knee_extensor", "bi_flexor", "bi_extensor"];
    const pressures = pressureFigure(figs, log, muscles).plot;
    register(ctx, "session_pressure", pressures);
    ctx.adjustmentMarks = markAdjustments([angles.plots.hip, angles.plots.knee, pressures], session.adjustments);
    ctx.sessionFigures = { id, rows: log.rows, drawnRows: angles.rows.length, timeSpanS: [log.columns.time_s[0], log.columns.time_s[log.rows - 1]] };
    try {
      const ankle = await ctx.api.get(`/api/sessions/${id}/ankle?max_points=3000`);
      register(ctx, "session_ankle", ankleFigure(ankleBox, ankle));
      ctx.sessionFigures.ankle = { pathLengthM: ankle.path_length_m, refPathLengthM: ankle.ref_path_length_m, rows: ankle.row };
    } catch (error) {
      ankleBox.append(h("p", { class: "note", text: `No ankle path: ${error.message}` }));
    }
    const running = !FINISHED.has(session.status);
    const phases = phaseSpans(log);
    figNote.textContent = `${log.rows} log rows, ${fmt(log.columns.time_s[log.rows - 1] - log.columns.time_s[0], 2)} s` +
      (angles.rows.length < log.rows ? `; drawn from ${angles.rows.length} of them (each stretch's least and greatest values kept)` : "") +
      (phases ? `; ${phases}` : "") +
      (running ? "; the session is still running: reload for the rest" : "") +
      ` (${Math.round(performance.now() - t0)} ms)`;
    el.dataset.figures = "ready";
  } catch (error) {
    figNote.textContent = `The figures could not be drawn: ${error.message}`;
    el.dataset.figures = "none";
  }
  return () => { diagnosis.dispose(); unregister(ctx, PLOTS); };
}
