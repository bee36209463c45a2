// Set-up: trajectory, rhythm, per-joint mean and amplitude (with the allowed range beside each),
// duration or cycles, controller, force, device, notes. Preview (POST /api/trajectories/preview)
// draws the reference and the ankle path and says whether the orthosis can follow it; Start
// (POST /api/sessions) goes to Live. Every refusal is marked at its field with the server's words.
import {
  clearErrors, el, field, fromDisplay, markError, num, rangeToDisplay, setUnits, show, showFieldErrors, toDisplay,
  units, unitText,
} from "../forms.js";
import { MEAS, REF, pathPlot, timePlot } from "../plots.js";

const JOINTS = ["hip", "knee"];

export async function mount(root, ctx) {
  const o = ctx.orthosis;
  const d = o.defaults;
  let patient = null;
  if (ctx.patientId) {
    try { patient = await ctx.api.get(`/api/patients/${encodeURIComponent(ctx.patientId)}`); } catch (_) { patient = null; }
  }
  const ps = (patient && patient.settings) || {};
  let recordings = [];
  try { recordings = await ctx.api.get("/api/recordings"); } catch (_) { recordings = []; }

  // The allowed range per joint: the orthosis's, narrowed by the patient's (model radians).
  const allowed = {};
  for (const j of JOINTS) {
    const [lo, hi] = o.rom_rad[j];
    const p = ps[`${j}_rom_rad`];
    allowed[j] = p ? [Math.max(lo, p[0]), Math.min(hi, p[1])] : [lo, hi];
  }

  const who = el("p", { id: "setup-patient" });
  who.textContent = patient
    ? `Patient ${patient.id}${patient.display_name ? ` (${patient.display_name})` : ""}: the range of motion is narrowed to the patient's.`
    : (ctx.patientId ? `Patient ${ctx.patientId} could not be loaded; the orthosis's range applies.`
      : "No patient chosen (Patients view): the orthosis's range of motion applies.");

  const f = {};
  f.units = field({ id: "s-units-rad", label: "Angles in radians (model angles, for engineers)", type: "checkbox",
    value: units.mode === "rad" });
  f.kind = field({ id: "s-kind", label: "Trajectory", name: "trajectory.kind",
    options: [["sine", "sine"], ["square", "square (smoothed steps)"], ["recorded", "recorded walk"]] });
  f.kind.input.value = ps.trajectory_kind || "sine";
  f.recording = field({ id: "s-recording", label: "Recording", name: "trajectory.recording_id",
    options: [["", "built-in walk"], ...recordings.map((r) => [r.id, `${r.name} (${r.id}, ${r.period_s.toFixed(2)} s cycle)`])] });
  f.file = field({ id: "s-recording-file", label: "Upload a recording (CSV: time_s, hip/knee_flexion_deg)", type: "file" });
  f.file.input.accept = ".csv,text/csv";
  const uploadBtn = el("button", { type: "button", id: "btn-upload", text: "Upload" });
  f.frequency = field({ id: "s-frequency", label: "Frequency (Hz)", name: "trajectory.frequency_hz",
    value: ps.frequency_hz ?? d.frequency_hz, hint: "" });
  f.period = field({ id: "s-period", label: "or cycle period (s)", name: "trajectory.period_s", hint: "" });
  f.transition = field({ id: "s-transition", label: "Step transition time (s)", name: "trajectory.transition_s",
    value: d.transition_s, hint: "square: 0.001 to 10 s" });
  const angleVal = (key, kind) => show(toDisplay(kind, ps[`${key}_rad`] ?? d[`${key}_rad`]));
  for (const j of JOINTS) {
    f[`${j}Mean`] = field({ id: `s-${j}-mean`, label: "", name: `trajectory.${j}_mean_rad`, value: angleVal(`${j}_mean`, j) });
    f[`${j}Amp`] = field({ id: `s-${j}-amplitude`, label: "", name: `trajectory.${j}_amplitude_rad`,
      value: angleVal(`${j}_amplitude`, "amp") });
  }
  f.duration = field({ id: "s-duration", label: "Duration of the run (s)", name: "duration_s",
    value: ps.duration_s ?? d.duration_s, hint: `up to ${o.max_duration_s} s; approach and retreat come on top` });
  f.cycles = field({ id: "s-cycles", label: "or number of cycles", step: "1" });
  f.controller = field({ id: "s-controller", label: "Controller", name: "controller",
    options: o.controllers.map((c) => [c, c]) });
  f.controller.input.value = ps.controller || d.controller;
  f.force = field({ id: "s-base-force", label: "Base force (N)", name: "base_force_n",
    value: ps.base_force_n ?? o.base_force_n, hint: "0 to 1000 N" });
  f.lag = field({ id: "s-lag", label: "Lag compensation", type: "checkbox" });
  f.device = field({ id: "s-device", label: "Device", name: "device", options: o.devices.map((v) => [v, v]) });
  f.notes = field({ id: "s-notes", label: "Notes", rows: 2, name: "notes" });

  const general = el("p", { class: "field-error", id: "setup-error", role: "alert", hidden: true });
  const previewBtn = el("button", { type: "button", id: "btn-preview", text: "Preview" });
  const startBtn = el("button", { type: "button", id: "btn-start", class: "start", text: "Start session" });
  const verdict = el("p", { id: "verdict", role: "status", "aria-live": "polite", text: "No preview yet." });
  const anglesBox = el("div", { id: "plot-preview-angles", class: "plot" });
  const ankleBox = el("div", { id: "plot-preview-ankle", class: "plot" });

  const jointSet = (j) => el("fieldset", { id: `s-${j}-set` }, el("legend", { text: `${j[0].toUpperCase()}${j.slice(1)}` }),
    f[`${j}Mean`].wrap, f[`${j}Amp`].wrap);
  const form = el("form", { id: "setup-form", novalidate: true },
    el("fieldset", {}, el("legend", { text: "Trajectory" }), f.units.wrap, f.kind.wrap,
      el("div", { id: "s-recorded-set" }, f.recording.wrap, f.file.wrap, uploadBtn),
      f.frequency.wrap, f.period.wrap, f.transition.wrap),
    el("div", { class: "joints" }, jointSet("hip"), jointSet("knee")),
    el("fieldset", {}, el("legend", { text: "Session" }), f.duration.wrap, f.cycles.wrap, f.controller.wrap,
      f.force.wrap, f.lag.wrap, f.device.wrap, f.notes.wrap),
    general, el("div", { class: "actions" }, previewBtn, startBtn));
  root.append(el("h1", { text: "Set up a session" }), who, el("div", { class: "setup-grid" }, form,
    el("section", { id: "preview", "aria-label": "Preview" }, el("h2", { text: "Preview (nothing moves)" }), verdict,
      anglesBox, ankleBox)));

  const map = {
    "trajectory.kind": f.kind.input, "trajectory.recording_id": f.recording.input,
    "trajectory.frequency_hz": f.frequency.input, "trajectory.period_s": f.period.input,
    "trajectory.transition_s": f.transition.input, duration_s: [f.duration.input, f.cycles.input],
    controller: f.controller.input, base_force_n: f.force.input, lag_compensation: f.lag.input,
    device: f.device.input, notes: f.notes.input, trajectory: f.kind.input,
  };
  for (const j of JOINTS) {
    map[`trajectory.${j}_mean_rad`] = f[`${j}Mean`].input;
    map[`trajectory.${j}_amplitude_rad`] = f[`${j}Amp`].input;
  }

  // ------------------------------------------------------------------ labels, hints, kinds
  function labels() {
    const u = unitText();
    for (const j of JOINTS) {
      const mean = f[`${j}Mean`], amp = f[`${j}Amp`];
      root.querySelector(`label[for="${mean.input.id}"]`).textContent =
        units.mode === "rad" ? `${j}_mean_rad (model angle, rad)` : `Mean ${j} flexion (${u})`;
      root.querySelector(`label[for="${amp.input.id}"]`).textContent =
        units.mode === "rad" ? `${j}_amplitude_rad (rad)` : `${j[0].toUpperCase()}${j.slice(1)} amplitude (${u})`;
    }
  }

  function hints() {
    const u = unitText();
    for (const j of JOINTS) {
      const [lo, hi] = allowed[j];
      const [dlo, dhi] = rangeToDisplay(j, allowed[j]);
      f[`${j}Mean`].hint.textContent = `allowed ${show(dlo)} to ${show(dhi)} ${u}`;
      const mean = fromDisplay(j, f[`${j}Mean`].input.value);
      const maxAmp = mean === null ? null : Math.max(0, Math.min(mean - lo, hi - mean));
      f[`${j}Amp`].hint.textContent = maxAmp === null
        ? `mean ± amplitude within ${show(dlo)} to ${show(dhi)} ${u}`
        : `allowed 0 to ${show(toDisplay("amp", maxAmp))} ${u} at this mean (within ${show(dlo)} to ${show(dhi)} ${u})`;
    }
    const fr = num(f.frequency.input);
    f.frequency.hint.textContent = `${o.frequency_range_hz[0]} to ${o.frequency_range_hz[1]} Hz (what the muscles follow: the preview says)`;
    f.period.hint.textContent = kind() === "recorded" ? "empty = the recording's own cycle" : (fr > 0 ? `= ${show(1 / fr, 3)} s` : "");
  }

  const kind = () => f.kind.input.value;
  function kindChanged() {
    const k = kind();
    root.querySelector("#s-recorded-set").hidden = k !== "recorded";
    f.frequency.wrap.hidden = k === "recorded";
    f.transition.wrap.hidden = k !== "square";
    for (const j of JOINTS) root.querySelector(`#s-${j}-set`).disabled = k === "recorded";
    if (k === "recorded") f.period.input.value = "";
    else syncPeriodFromFrequency();
    hints();
  }

  function syncPeriodFromFrequency() {
    const fr = num(f.frequency.input);
    if (fr > 0) f.period.input.value = show(1 / fr, 4);
  }

  // The cycle period the request implies (s), or null when only the server knows (a recording's own).
  async function periodS() {
    const k = kind();
    if (k !== "recorded") { const fr = num(f.frequency.input); return fr > 0 ? 1 / fr : null; }
    const p = num(f.period.input);
    if (p > 0) return p;
    const rec = recordings.find((r) => r.id === f.recording.input.value);
    if (rec) return rec.period_s;
    try {
      const out = await ctx.api.post("/api/trajectories/preview", { trajectory: { kind: "recorded" }, duration_s: 1 });
      return out.period_s;
    } catch (_) { return null; }
  }

  let lengthBy = "duration"; // which of duration and cycles the therapist typed last
  async function syncLength() {
    const period = await periodS();
    if (!period) return;
    if (lengthBy === "cycles") {
      const c = num(f.cycles.input);
      if (c > 0) f.duration.input.value = show(c * period, 3);
    } else {
      const dur = num(f.duration.input);
      if (dur > 0) f.cycles.input.value = show(dur / period, 2);
    }
  }

  // ------------------------------------------------------------------------ the request
  async function request() {
    const k = kind();
    const t = { kind: k };
    if (k === "recorded") {
      if (f.recording.input.value) t.recording_id = f.recording.input.value;
      const p = num(f.period.input);
      if (p !== null) t.period_s = p;
    } else {
      t.frequency_hz = num(f.frequency.input);
      for (const j of JOINTS) {
        t[`${j}_mean_rad`] = fromDisplay(j, f[`${j}Mean`].input.value);
        t[`${j}_amplitude_rad`] = fromDisplay("amp", f[`${j}Amp`].input.value);
      }
      if (k === "square") t.transition_s = num(f.transition.input);
    }
    await syncLength();
    const req = {
      trajectory: t, duration_s: num(f.duration.input), device: f.device.input.value,
      controller: f.controller.input.value, lag_compensation: f.lag.input.checked,
      base_force_n: num(f.force.input), notes: f.notes.input.value,
    };
    if (ctx.patientId && patient) req.patient_id = ctx.patientId;
    // Empty or unreadable numbers: said at the field here (the server would name them too).
    const missing = {};
    const check = (value, name, what) => { if (value === null || Number.isNaN(value)) missing[name] = `${name}: ${what}`; };
    check(req.duration_s, "duration_s", "give the run's duration (s) or a number of cycles");
    if (k !== "recorded") {
      check(t.frequency_hz, "trajectory.frequency_hz", "give a frequency (Hz) or a cycle period");
      for (const j of JOINTS) {
        check(t[`${j}_mean_rad`], `trajectory.${j}_mean_rad`, "a number is needed");
        check(t[`${j}_amplitude_rad`], `trajectory.${j}_amplitude_rad`, "a number is needed");
      }
    }
    if (req.base_force_n === null) delete req.base_force_n;
    return { req, missing };
  }

  function showError(error) {
    const fields = Object.keys(error.fields || {}).length ? error.fields : { body: error.message };
    showFieldErrors(fields, map, general);
  }

  // --------------------------------------------------------------------------- preview
  let lastPreview = null;
  async function preview() {
    clearErrors(root);
    general.hidden = true;
    const { req, missing } = await request();
    if (Object.keys(missing).length) { showFieldErrors(missing, map, general); verdict.textContent = "✖ Fix the marked fields first."; return null; }
    verdict.textContent = "Previewing…";
    let out;
    try {
      out = await ctx.api.post("/api/trajectories/preview", req);
    } catch (error) {
      showError(error);
      verdict.textContent = `✖ Not accepted: ${error.message}`;
      verdict.className = "verdict bad";
      return null;
    }
    lastPreview = out;
    draw(out);
    const fz = out.feasibility;
    if (fz.ok) {
      const margin = fz.worst_capacity_margin;
      verdict.textContent = `✔ Feasible: the orthosis can follow this trajectory${margin !== null && margin !== undefined
        ? ` (the muscles keep ${Math.round(margin * 100)} % of their capacity in reserve at the hardest moment)` : ""}. Cycle ${out.period_s.toFixed(2)} s.`;
      verdict.className = "verdict ok";
    } else {
      const plain = clinicalWords(fz);
      verdict.textContent = `✖ Not feasible: ${plain ? `${plain} ` : ""}(${fz.message})`;
      verdict.className = "verdict bad";
      if (fz.field && map[fz.field]) {
        showFieldErrors({ [fz.field]: `${plain ? `${plain} ` : ""}${fz.field}: ${fz.message}` }, map, general);
      }
      else showFieldErrors({ body: fz.message }, map, general);
    }
    return out;
  }

  // A range-of-motion refusal in the therapist's terms (the server speaks the model's angles).
  function clinicalWords(fz) {
    const m = /^trajectory\.(hip|knee)_(mean|amplitude)_rad$/.exec(fz.field || "");
    if (!m || fz.limit !== "range_of_motion") return "";
    const j = m[1];
    const mean = fromDisplay(j, f[`${j}Mean`].input.value);
    const amp = fromDisplay("amp", f[`${j}Amp`].input.value);
    if (mean === null || amp === null) return "";
    const [a, b] = rangeToDisplay(j, [mean - amp, mean + amp]);
    const [lo, hi] = rangeToDisplay(j, allowed[j]);
    const u = unitText();
    return `The ${j} would swing from ${show(a)} to ${show(b)} ${u}, beyond the allowed ${show(lo)} to ${show(hi)} ${u}.`;
  }

  function draw(out) {
    const hip = out.hip_ref_rad.map((v) => toDisplay("hip", v));
    const knee = out.knee_ref_rad.map((v) => toDisplay("knee", v));
    const u = unitText();
    const yLabel = units.mode === "rad" ? "model angle (rad)" : "flexion (°)";
    ctx.plots.previewAngles?.destroy();
    ctx.plots.previewAnkle?.destroy();
    anglesBox.replaceChildren();
    ankleBox.replaceChildren();
    ctx.plots.previewAngles = timePlot(anglesBox, {
      title: "Reference angles over one cycle", yLabel,
      series: [{ label: `hip reference (${u})`, ...REF }, { label: `knee reference (${u})`, ...REF, stroke: "#6a1b9a", dash: [2, 4] }],
      data: [out.time_s, hip, knee],
    });
    ctx.plots.previewAnkle = pathPlot(ankleBox, {
      title: "Ankle path (reference)", xLabel: "ankle x (m)", yLabel: "ankle y (m)",
      series: [{ label: "reference ankle path", ...REF }],
      data: [null, [out.ankle_x_m, out.ankle_y_m]],
    });
  }

  // ----------------------------------------------------------------------------- start
  async function start() {
    startBtn.disabled = true;
    try {
      clearErrors(root);
      general.hidden = true;
      const { req, missing } = await request();
      if (Object.keys(missing).length) { showFieldErrors(missing, map, general); return; }
      let out;
      try {
        out = await ctx.api.post("/api/sessions", req);
      } catch (error) {
        showError(error);
        if (!Object.keys(error.fields || {}).length) general.textContent = `Not started: ${error.message}`;
        return;
      }
      ctx.rememberDuration(out.id, req.duration_s);
      ctx.navigate("#/live");
    } finally {
      startBtn.disabled = false;
    }
  }

  // -------------------------------------------------------------------------- wiring
  f.kind.input.addEventListener("change", kindChanged);
  f.frequency.input.addEventListener("input", () => { syncPeriodFromFrequency(); hints(); syncLength(); });
  f.period.input.addEventListener("input", () => {
    const p = num(f.period.input);
    if (kind() !== "recorded" && p > 0) f.frequency.input.value = show(1 / p, 4);
    hints();
    syncLength();
  });
  f.duration.input.addEventListener("input", () => { lengthBy = "duration"; syncLength(); });
  f.cycles.input.addEventListener("input", () => { lengthBy = "cycles"; syncLength(); });
  f.recording.input.addEventListener("change", syncLength);
  for (const j of JOINTS) f[`${j}Mean`].input.addEventListener("input", hints);
  f.units.input.addEventListener("change", () => {
    const rad = {};
    for (const j of JOINTS) {
      rad[`${j}Mean`] = fromDisplay(j, f[`${j}Mean`].input.value);
      rad[`${j}Amp`] = fromDisplay("amp", f[`${j}Amp`].input.value);
    }
    setUnits(f.units.input.checked ? "rad" : "deg");
    for (const j of JOINTS) {
      f[`${j}Mean`].input.value = show(toDisplay(j, rad[`${j}Mean`]));
      f[`${j}Amp`].input.value = show(toDisplay("amp", rad[`${j}Amp`]));
    }
    labels();
    hints();
    if (lastPreview) draw(lastPreview);
  });
  uploadBtn.addEventListener("click", async () => {
    clearErrors(root);
    const file = f.file.input.files[0];
    if (!file) { markError(f.file.input, "choose a CSV file first"); return; }
    const name = file.name.replace(/\.[^.]*$/, "").replace(/[^A-Za-z0-9_.-]/g, "_").replace(/^[^A-Za-z0-9]+/, "") || "recording";
    try {
      const rec = await ctx.api.post(`/api/recordings?name=${encodeURIComponent(name.slice(0, 90))}`, await file.text());
      recordings.push(rec);
      const option = el("option", { value: rec.id, text: `${rec.name} (${rec.id}, ${rec.period_s.toFixed(2)} s cycle)` });
      f.recording.input.append(option);
      f.recording.input.value = rec.id;
      syncLength();
    } catch (error) {
      markError(f.file.input, error.message);
    }
  });
  previewBtn.addEventListener("click", preview);
  startBtn.addEventListener("click", start);
  form.addEventListener("submit", (event) => { event.preventDefault(); preview(); });

  labels();
  kindChanged();
  syncLength();
}
