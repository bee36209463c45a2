// Patients: list, search, create, edit. Pseudonymous ids; the range of motion and the usual session
// settings in clinical flexion degrees (radians for engineers). Choosing a patient sets ctx.patientId.
import {
  clearErrors, el, field, fromDisplay, num, rangeFromDisplay, rangeToDisplay, setUnits, show, showFieldErrors,
  toDisplay, units, unitText,
} from "../forms.js";

function romText(settings) {
  const parts = [];
  for (const joint of ["hip", "knee"]) {
    const rom = settings[`${joint}_rom_rad`];
    if (rom) {
      const [lo, hi] = rangeToDisplay(joint, rom);
      parts.push(`${joint} ${show(lo)} to ${show(hi)} ${unitText()}`);
    }
  }
  return parts.length ? parts.join("; ") : "the orthosis's range";
}

export async function mount(root, ctx) {
  const o = ctx.orthosis;
  const heading = el("h1", { text: "Patients" });
  const search = field({ id: "patient-search", label: "Search patients (id, name or notes)", type: "search" });
  const unitsBox = field({ id: "patients-units-rad", label: "Angles in radians (model angles, for engineers)",
    type: "checkbox", value: units.mode === "rad" });
  const newBtn = el("button", { type: "button", id: "btn-new-patient", text: "New patient" });
  const status = el("p", { id: "patients-status", role: "status" });
  const table = el("table", { id: "patient-table" });
  const formBox = el("section", { id: "patient-editor", "aria-label": "Patient details", hidden: true });
  root.append(heading, el("div", { class: "toolbar" }, search.wrap, unitsBox.wrap, newBtn), status, table, formBox);

  let patients = [];
  let editing = null; // null: new patient; else the patient's id

  function draw() {
    const q = search.input.value.trim().toLowerCase();
    const rows = patients.filter((p) => !q || [p.id, p.display_name, p.notes].some((s) => (s || "").toLowerCase().includes(q)));
    table.replaceChildren(el("caption", { text: `${rows.length} of ${patients.length} patients` }),
      el("thead", {}, el("tr", {}, ...["Id", "Name", "Range of motion", "Actions"].map((h) => el("th", { scope: "col", text: h })))));
    const body = el("tbody");
    for (const p of rows) {
      const chosen = p.id === ctx.patientId;
      const choose = el("button", { type: "button", class: "choose", "aria-label": `Choose patient ${p.id}`,
        "aria-pressed": chosen ? "true" : "false", text: chosen ? "✔ Chosen" : "Choose" });
      choose.addEventListener("click", () => { ctx.setPatient(p.id); draw(); });
      const edit = el("button", { type: "button", class: "edit", "aria-label": `Edit patient ${p.id}`, text: "Edit" });
      edit.addEventListener("click", () => openForm(p));
      const setup = el("button", { type: "button", class: "to-setup", "aria-label": `Set up a session for ${p.id}`,
        text: "Set up a session" });
      setup.addEventListener("click", () => { ctx.setPatient(p.id); ctx.navigate("#/setup"); });
      body.append(el("tr", { "data-patient": p.id }, el("td", { text: p.id }), el("td", { text: p.display_name || "" }),
        el("td", { text: romText(p.settings || {}) }), el("td", {}, choose, edit, setup)));
    }
    table.append(body);
  }

  async function load() {
    try {
      patients = await ctx.api.get("/api/patients");
      status.textContent = "";
    } catch (error) {
      status.textContent = `Patients could not be loaded: ${error.message}`;
    }
    draw();
  }

  function openForm(p) {
    editing = p ? p.id : null;
    const s = (p && p.settings) || {};
    const d = o.defaults;
    clearErrors(formBox);
    formBox.replaceChildren();
    formBox.hidden = false;
    const f = {};
    const hipRom = rangeToDisplay("hip", o.rom_rad.hip);
    const kneeRom = rangeToDisplay("knee", o.rom_rad.knee);
    const u = unitText();
    f.id = field({ id: "p-id", label: "Pseudonymous id (no names)", type: "text", value: p ? p.id : "",
      hint: "letters, digits, . _ -" });
    if (p) f.id.input.readOnly = true;
    f.name = field({ id: "p-name", label: "Display name", type: "text", value: p ? p.display_name : "" });
    f.notes = field({ id: "p-notes", label: "Notes", rows: 3, value: p ? p.notes : "" });
    const romField = (joint, which, range, rom) => {
      const shown = s[`${joint}_rom_rad`] ? rangeToDisplay(joint, s[`${joint}_rom_rad`]) : [null, null];
      return field({ id: `p-${joint}-rom-${which}`, label: `${joint[0].toUpperCase()}${joint.slice(1)} range of motion, ${which === "lo" ? "from" : "to"} (${u})`,
        value: show(shown[which === "lo" ? 0 : 1]),
        hint: `orthosis: ${show(range[0])} to ${show(range[1])} ${u}; must include rest (${show(toDisplay(joint, joint === "hip" ? Math.PI / 2 : 0))} ${u}); empty = the orthosis's` });
    };
    f.hipLo = romField("hip", "lo", hipRom);
    f.hipHi = romField("hip", "hi", hipRom);
    f.kneeLo = romField("knee", "lo", kneeRom);
    f.kneeHi = romField("knee", "hi", kneeRom);
    f.controller = field({ id: "p-controller", label: "Controller", value: s.controller || "",
      options: [["", `(orthosis default: ${d.controller})`], ...o.controllers.map((c) => [c, c])] });
    f.controller.input.value = s.controller || "";
    f.force = field({ id: "p-base-force", label: "Base force (N)", value: s.base_force_n ?? "",
      hint: `empty = the orthosis's ${o.base_force_n} N; 0 to 1000` });
    f.kind = field({ id: "p-kind", label: "Usual trajectory", options: [["", "(sine)"], ...o.trajectory_kinds.map((k) => [k, k])] });
    f.kind.input.value = s.trajectory_kind || "";
    f.freq = field({ id: "p-frequency", label: "Usual frequency (Hz)", value: s.frequency_hz ?? "",
      hint: `empty = ${d.frequency_hz} Hz` });
    f.duration = field({ id: "p-duration", label: "Usual duration (s)", value: s.duration_s ?? "",
      hint: `empty = ${d.duration_s} s` });
    const angle = (key, kind, label) => field({ id: `p-${key.replaceAll("_", "-")}`, label: `${label} (${u})`,
      value: show(toDisplay(kind, s[`${key}_rad`])), hint: "empty = the paper's sine" });
    f.hipMean = angle("hip_mean", "hip", "Usual hip mean");
    f.hipAmp = angle("hip_amplitude", "amp", "Usual hip amplitude");
    f.kneeMean = angle("knee_mean", "knee", "Usual knee mean");
    f.kneeAmp = angle("knee_amplitude", "amp", "Usual knee amplitude");
    const general = el("p", { class: "field-error", id: "patient-form-error", hidden: true });
    const save = el("button", { type: "submit", id: "btn-save-patient", text: p ? "Save changes" : "Create patient" });
    const cancel = el("button", { type: "button", id: "btn-cancel-patient", text: "Cancel" });
    const form = el("form", { id: "patient-form", novalidate: true },
      el("h2", { text: p ? `Edit patient ${p.id}` : "New patient" }),
      el("fieldset", {}, el("legend", { text: "Who" }), f.id.wrap, f.name.wrap, f.notes.wrap),
      el("fieldset", {}, el("legend", { text: "Range of motion (only narrower than the orthosis's)" }),
        f.hipLo.wrap, f.hipHi.wrap, f.kneeLo.wrap, f.kneeHi.wrap),
      el("fieldset", {}, el("legend", { text: "Usual session settings (the set-up starts from them)" }),
        f.controller.wrap, f.force.wrap, f.kind.wrap, f.freq.wrap, f.duration.wrap,
        f.hipMean.wrap, f.hipAmp.wrap, f.kneeMean.wrap, f.kneeAmp.wrap),
      general, save, cancel);
    formBox.append(form);
    cancel.addEventListener("click", () => { formBox.hidden = true; formBox.replaceChildren(); });
    const map = {
      id: f.id.input, display_name: f.name.input, notes: f.notes.input,
      "settings.hip_rom_rad": [f.hipLo.input, f.hipHi.input], "settings.knee_rom_rad": [f.kneeLo.input, f.kneeHi.input],
      "settings.controller": f.controller.input, "settings.base_force_n": f.force.input,
      "settings.trajectory_kind": f.kind.input, "settings.frequency_hz": f.freq.input,
      "settings.duration_s": f.duration.input, "settings.hip_mean_rad": f.hipMean.input,
      "settings.hip_amplitude_rad": f.hipAmp.input, "settings.knee_mean_rad": f.kneeMean.input,
      "settings.knee_amplitude_rad": f.kneeAmp.input,
    };
    form.addEventListener("submit", async (event) => {
      event.preventDefault();
      clearErrors(form);
      const settings = {
        hip_rom_rad: rangeFromDisplay("hip", f.hipLo.input.value, f.hipHi.input.value),
        knee_rom_rad: rangeFromDisplay("knee", f.kneeLo.input.value, f.kneeHi.input.value),
        controller: f.controller.input.value || null,
        base_force_n: num(f.force.input),
        trajectory_kind: f.kind.input.value || null,
        frequency_hz: num(f.freq.input),
        duration_s: num(f.duration.input),
        hip_mean_rad: fromDisplay("hip", f.hipMean.input.value),
        hip_amplitude_rad: fromDisplay("amp", f.hipAmp.input.value),
        knee_mean_rad: fromDisplay("knee", f.kneeMean.input.value),
        knee_amplitude_rad: fromDisplay("amp", f.kneeAmp.input.value),
      };
      // Half a range of motion given: say so here (the server takes the pair or nothing).
      for (const [joint, lo, hi] of [["hip", f.hipLo, f.hipHi], ["knee", f.kneeLo, f.kneeHi]]) {
        if ((lo.input.value === "") !== (hi.input.value === "")) {
          showFieldErrors({ [`settings.${joint}_rom_rad`]: `settings.${joint}_rom_rad: give both ends of the range, or neither` }, map, general);
          return;
        }
      }
      if (settings.hip_rom_rad) settings.hip_rom_rad = settings.hip_rom_rad.map((v) => Number(v.toFixed(6)));
      if (settings.knee_rom_rad) settings.knee_rom_rad = settings.knee_rom_rad.map((v) => Number(v.toFixed(6)));
      for (const k of Object.keys(settings)) {
        if (typeof settings[k] === "number" && Number.isNaN(settings[k])) settings[k] = null;
      }
      const keep = p && p.settings && p.settings.params_file ? { params_file: p.settings.params_file } : {};
      try {
        let saved;
        if (editing) {
          saved = await ctx.api.patch(`/api/patients/${encodeURIComponent(editing)}`,
            { display_name: f.name.input.value, notes: f.notes.input.value, settings: { ...settings, ...keep } });
        } else {
          saved = await ctx.api.post("/api/patients", { id: f.id.input.value.trim(), display_name: f.name.input.value,
            notes: f.notes.input.value, settings });
        }
        status.textContent = `Saved patient ${saved.id}.`;
        ctx.setPatient(saved.id);
        formBox.hidden = true;
        formBox.replaceChildren();
        await load();
      } catch (error) {
        const fields = Object.keys(error.fields || {}).length ? error.fields : { body: error.message };
        showFieldErrors(fields, map, general);
      }
    });
    f.id.input.focus();
  }

  search.input.addEventListener("input", draw);
  newBtn.addEventListener("click", () => openForm(null));
  unitsBox.input.addEventListener("change", () => {
    setUnits(unitsBox.input.checked ? "rad" : "deg");
    const open = !formBox.hidden;
    draw();
    if (open) openForm(editing ? patients.find((p) => p.id === editing) : null);
  });
  await load();
}
