// History (#/history): the sessions of the chosen patient (or of all, with a patient filter),
// newest first, with status (symbol and text), settings, key metrics (tracking RMS error and
// range of motion reached, clinical degrees), download links and a link to each session page.
// Paged with limit/offset. The numbers come from GET /api/sessions/{id}/summary.
import { DEG, flexionRangeDeg, fmt } from "../units.js";
import { linkStyles } from "../figures.js";

const PAGE = 20;
const STATUS = {
  completed: ["ok", "✔", "completed"], stopped: ["warn", "■", "stopped"], aborted: ["bad", "✖", "aborted"],
  interrupted: ["bad", "⚠", "interrupted"], pending: ["", "…", "pending"], approaching: ["", "▶", "approaching"],
  running: ["", "▶", "running"], retreating: ["", "▶", "retreating"],
};
export const FINISHED = new Set(["completed", "stopped", "aborted", "interrupted"]);

export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "dataset") Object.assign(el.dataset, v);
    else if (k === "text") el.textContent = v;
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  el.append(...children.filter((c) => c !== null && c !== undefined));
  return el;
}

// A status as symbol and word (never colour alone); the badge's border colour is a third cue.
export function statusBadge(status) {
  const [kind, symbol, word] = STATUS[status] || ["", "?", status];
  return h("span", { class: `badge hist-status hist-${kind || "neutral"}`, dataset: { status } },
    h("span", { "aria-hidden": "true", text: `${symbol} ` }), word);
}

export function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toLocaleString(undefined, { dateStyle: "medium", timeStyle: "medium" });
}

export function rmsDeg(summary, joint) {
  const v = summary && summary.rmse_rad ? summary.rmse_rad[joint] : null;
  return v === null || v === undefined ? null : v * DEG;
}

// The range of motion reached, as a clinical flexion range [low, high] in degrees.
export function romDeg(summary, joint, key = "rom_rad") {
  const r = summary && summary[key] ? summary[key][joint] : null;
  return r ? flexionRangeDeg(joint, r) : null;
}

export function romText(range) {
  return range ? `${fmt(range[0])} to ${fmt(range[1])}` : "–";
}

export function trajectoryText(s) {
  if (!s || !s.trajectory_kind) return "–";
  if (s.frequency_hz) return `${s.trajectory_kind} ${fmt(s.frequency_hz, 2)} Hz`;
  if (s.period_s) return `${s.trajectory_kind}, ${fmt(s.period_s, 2)} s cycle`;
  return s.trajectory_kind;
}

export function controllerText(s) {
  if (!s || !s.controller) return "–";
  return s.base_force_n !== null && s.base_force_n !== undefined ? `${s.controller}, ${fmt(s.base_force_n, 0)} N` : s.controller;
}

export function downloads(links, id) {
  return h("span", { class: "downloads" },
    h("a", { href: links.log, download: `${id}-log.csv`, class: "download-log", text: "log.csv" }), " ",
    h("a", { href: links.meta, download: `${id}-meta.json`, class: "download-meta", text: "meta.json" }));
}

function cell(col, text, value) {
  return h("td", { dataset: value === null || value === undefined ? { col } : { col, value: String(value) }, text });
}

function row(item, summary) {
  const s = summary || {};
  const hipRom = romDeg(s, "hip"), kneeRom = romDeg(s, "knee");
  const hipRms = rmsDeg(s, "hip"), kneeRms = rmsDeg(s, "knee");
  const tr = h("tr", { dataset: { sessionId: item.id, status: item.status } },
    h("td", { dataset: { col: "status" } }, statusBadge(item.status),
      item.reason ? h("div", { class: "reason", text: item.reason }) : null),
    cell("started", when(s.started || item.created)),
    cell("patient", item.patient_id || "–"),
    cell("trajectory", trajectoryText(s.trajectory_kind ? s : { trajectory_kind: item.trajectory_kind })),
    cell("controller", controllerText(s.controller ? s : { controller: item.controller })),
    cell("run_s", fmt(s.run_s, 1), s.run_s),
    cell("rms_hip_deg", fmt(hipRms, 2), hipRms),
    cell("rms_knee_deg", fmt(kneeRms, 2), kneeRms),
    cell("rom_hip_deg", romText(hipRom), hipRom ? hipRom.join(",") : null),
    cell("rom_knee_deg", romText(kneeRom), kneeRom ? kneeRom.join(",") : null),
    h("td", { dataset: { col: "files" } }, downloads(item.links, item.id)),
    h("td", { dataset: { col: "open" } },
      h("a", { href: `#/sessions/${item.id}`, class: "open-session", text: "Session page" }),
      item.patient_id ? h("span", {}, " · ",
        h("a", { href: `#/patients/${item.patient_id}/progress`, class: "open-progress", text: "Progress" })) : null));
  if (s.problem) tr.title = s.problem;
  return tr;
}

export async function mount(el, ctx) {
  linkStyles();
  const state = { patient: ctx.patientId || "", status: "", offset: 0 };
  const patientSel = h("select", { id: "history-patient" }, h("option", { value: "", text: "All patients" }));
  const statusSel = h("select", { id: "history-status" }, h("option", { value: "", text: "Any status" }),
    ...Object.keys(STATUS).map((s) => h("option", { value: s, text: s })));
  const info = h("p", { id: "history-info", role: "status", "aria-live": "polite" });
  const prev = h("button", { type: "button", id: "history-prev", text: "◀ Newer" });
  const next = h("button", { type: "button", id: "history-next", text: "Older ▶" });
  const tbody = h("tbody");
  const table = h("table", { id: "history-table", class: "history" },
    h("caption", { text: "Sessions, newest first. RMS: tracking error of the run phase; ROM: flexion range reached (degrees)." }),
    h("thead", {}, h("tr", {}, ...["Status", "Started", "Patient", "Trajectory", "Controller, base force", "Run [s]",
      "Hip RMS [deg]", "Knee RMS [deg]", "Hip ROM reached [deg]", "Knee ROM reached [deg]", "Files", "Open"]
      .map((t) => h("th", { scope: "col", text: t })))),
    tbody);
  el.append(h("h1", { text: "History" }),
    h("div", { class: "history-filters" },
      h("label", { for: "history-patient" }, "Patient "), patientSel,
      h("label", { for: "history-status" }, "Status "), statusSel),
    info, table, h("nav", { class: "pager", "aria-label": "Pages of sessions" }, prev, " ", next));

  let alive = true;
  try {
    const patients = await ctx.api.get("/api/patients");
    for (const p of patients) {
      patientSel.append(h("option", { value: p.id, text: p.display_name ? `${p.id} (${p.display_name})` : p.id }));
    }
  } catch (error) {
    ctx.alarm(`Patients could not be loaded: ${error.message}`);
  }
  if (state.patient && ![...patientSel.options].some((o) => o.value === state.patient)) {
    patientSel.append(h("option", { value: state.patient, text: state.patient }));
  }
  patientSel.value = state.patient;

  async function load() {
    const q = new URLSearchParams({ limit: String(PAGE), offset: String(state.offset) });
    if (state.patient) q.set("patient_id", state.patient);
    if (state.status) q.set("status", state.status);
    info.textContent = "Loading…";
    el.dataset.loaded = "false";
    let list;
    try {
      list = await ctx.api.get(`/api/sessions?${q}`);
    } catch (error) {
      info.textContent = `Sessions could not be loaded: ${error.message}`;
      return;
    }
    const summaries = await Promise.all(list.items.map((item) => ctx.api.get(`/api/sessions/${item.id}/summary`, { timeoutMs: 60000 })
      .catch(() => null)));
    if (!alive) return;
    tbody.replaceChildren(...list.items.map((item, i) => row(item, summaries[i])));
    const first = list.total ? list.offset + 1 : 0;
    const last = list.offset + list.items.length;
    info.textContent = list.total
      ? `Sessions ${first}–${last} of ${list.total}${state.patient ? ` for patient ${state.patient}` : ""}`
      : `No sessions${state.patient ? ` for patient ${state.patient}` : ""} yet.`;
    prev.disabled = list.offset <= 0;
    next.disabled = last >= list.total;
    el.dataset.total = String(list.total);
    el.dataset.loaded = "true";
  }

  patientSel.addEventListener("change", () => { state.patient = patientSel.value; state.offset = 0; load(); });
  statusSel.addEventListener("change", () => { state.status = statusSel.value; state.offset = 0; load(); });
  prev.addEventListener("click", () => { state.offset = Math.max(0, state.offset - PAGE); load(); });
  next.addEventListener("click", () => { state.offset += PAGE; load(); });
  await load();
  return () => { alive = false; };
}
