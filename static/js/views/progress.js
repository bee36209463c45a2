// Progress (#/patients/<id>/progress): a patient's finished sessions over time (GET
// /api/patients/{id}/progress): tracking RMS error, the range of motion reached (clinical flexion
// degrees) and the assistance settings (base force, frequency, controller), as uPlot time series
// (one point per session) and a table.
import { fmt } from "../units.js";
import { linkStyles, register, timePlot, unregister } from "../figures.js";
import { controllerText, h, rmsDeg, romDeg, romText, statusBadge, trajectoryText, when } from "./history.js";

const PLOTS = ["progress_error", "progress_rom", "progress_settings"];

function numCell(col, value, digits) {
  return h("td", { class: "num", dataset: value === null || value === undefined ? { col } : { col, value: String(value) },
    text: fmt(value, digits) });
}

export async function mount(el, ctx, params) {
  linkStyles();
  const id = params[0];
  el.append(h("h1", { text: `Progress of patient ${id}` }));
  const info = h("p", { id: "progress-info", role: "status" });
  el.append(info);
  let data, patient;
  try {
    [data, patient] = await Promise.all([ctx.api.get(`/api/patients/${id}/progress`, { timeoutMs: 120000 }), ctx.api.get(`/api/patients/${id}`)]);
  } catch (error) {
    info.textContent = error.status === 404 ? `No patient ${id}.` : `Progress could not be loaded: ${error.message}`;
    return () => unregister(ctx, PLOTS);
  }
  if (patient.display_name) el.querySelector("h1").textContent += ` (${patient.display_name})`;
  const rows = data.sessions
    .map((s) => ({ s, t: Date.parse(s.started) / 1000 }))
    .filter((r) => Number.isFinite(r.t))
    .sort((a, b) => a.t - b.t);
  info.textContent = rows.length
    ? `${rows.length} finished session${rows.length > 1 ? "s" : ""}, ${when(rows[0].s.started)} to ${when(rows[rows.length - 1].s.started)}.`
    : "No finished sessions yet.";
  ctx.progress = { patientId: id, sessions: rows.map((r) => r.s.id) };
  const figs = h("div", { class: "figures" });
  el.append(figs);
  if (rows.length) {
    const x = Float64Array.from(rows.map((r) => r.t));
    const col = (fn) => rows.map((r) => { const v = fn(r.s); return v === undefined || v === null || !Number.isFinite(v) ? null : v; });
    const rom = (joint, k) => col((s) => { const r = romDeg(s, joint); return r ? r[k] : null; });
    // x: seconds since 1970, on uPlot's time axis (dates); one point per session.
    const common = { x, xLabel: "session start", points: true, timeAxis: true, w: 640, h: 220 };
    const errorPlot = timePlot(figs, {
      ...common, title: "Tracking error", caption: "RMS error of the run phase per session, degrees", yLabel: "RMS error [deg]",
      series: [{ label: "hip RMS", values: col((s) => rmsDeg(s, "hip")), stroke: "#1565c0" },
        { label: "knee RMS", values: col((s) => rmsDeg(s, "knee")), stroke: "#ef6c00", dash: [6, 4] }],
    });
    const romPlot = timePlot(figs, {
      ...common, title: "Range of motion reached", caption: "least and greatest measured flexion of the run phase, degrees",
      yLabel: "flexion [deg]",
      series: [{ label: "hip max flexion", values: rom("hip", 1), stroke: "#1565c0" },
        { label: "hip min flexion", values: rom("hip", 0), stroke: "#1565c0", dash: [2, 3] },
        { label: "knee max flexion", values: rom("knee", 1), stroke: "#ef6c00" },
        { label: "knee min flexion", values: rom("knee", 0), stroke: "#ef6c00", dash: [2, 3] }],
    });
    const settingsPlot = timePlot(figs, {
      ...common, title: "Assistance settings", caption: "base force (N, left axis) and trajectory frequency (Hz, right axis); the controller is in the table",
      yLabel: "base force [N]", y2Label: "frequency [Hz]",
      series: [{ label: "base force [N]", values: col((s) => s.base_force_n), stroke: "#2e7d32" },
        { label: "frequency [Hz]", values: col((s) => s.frequency_hz), stroke: "#6a1b9a", dash: [6, 4], scale: "y2" }],
    });
    register(ctx, "progress_error", errorPlot);
    register(ctx, "progress_rom", romPlot);
    register(ctx, "progress_settings", settingsPlot);
  }
  const tbody = h("tbody", {}, ...rows.map(({ s }) => h("tr", { dataset: { sessionId: s.id } },
    h("td", { dataset: { col: "started" }, text: when(s.started) }),
    h("td", { dataset: { col: "status" } }, statusBadge(s.status)),
    h("td", { dataset: { col: "trajectory" }, text: trajectoryText(s) }),
    h("td", { dataset: { col: "controller" }, text: controllerText(s) }),
    numCell("base_force_n", s.base_force_n, 0),
    numCell("frequency_hz", s.frequency_hz, 2),
    numCell("run_s", s.run_s, 1),
    numCell("rms_hip_deg", rmsDeg(s, "hip"), 2),
    numCell("rms_knee_deg", rmsDeg(s, "knee"), 2),
    h("td", { class: "num", dataset: { col: "rom_hip_deg" }, text: romText(romDeg(s, "hip")) }),
    h("td", { class: "num", dataset: { col: "rom_knee_deg" }, text: romText(romDeg(s, "knee")) }),
    numCell("ankle_dev_mm", s.ankle_path_deviation_m === null ? null : s.ankle_path_deviation_m * 1000, 1),
    h("td", {}, h("a", { href: `#/sessions/${s.id}`, text: "Session page" })))));
  el.append(h("table", { id: "progress-table", class: "progress" },
    h("caption", { text: "One row per finished session, oldest first (clinical flexion degrees)." }),
    h("thead", {}, h("tr", {}, ...["Started", "Status", "Trajectory", "Controller, base force", "Base force [N]",
      "Frequency [Hz]", "Run [s]", "Hip RMS [deg]", "Knee RMS [deg]", "Hip ROM reached [deg]", "Knee ROM reached [deg]",
      "Ankle path deviation [mm]", "Open"].map((t) => h("th", { scope: "col", text: t })))),
    tbody));
  el.append(h("p", {}, h("a", { href: "#/history", text: "History" })));
  el.dataset.loaded = "true";
  return () => unregister(ctx, PLOTS);
}
