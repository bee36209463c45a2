// Form helpers for the views: labelled fields with a hint and an error beside them, and angles in
// the therapist's units (clinical flexion degrees) or the engineer's (the model's radians).
import { DEG } from "./units.js";

// ---------------------------------------------------------------------------- angle units
// kind: "hip" (a hip angle: flexion = pi/2 - hip_rad), "knee" (knee flexion = knee_rad),
// "amp" (an amplitude or other difference: the factor alone).
export const units = { mode: localStorage.getItem("airgait.units") === "rad" ? "rad" : "deg" };

export function setUnits(mode) {
  units.mode = mode === "rad" ? "rad" : "deg";
  localStorage.setItem("airgait.units", units.mode);
}

export function toDisplay(kind, rad) {
  if (rad === null || rad === undefined) return null;
  if (units.mode === "rad") return rad;
  return kind === "hip" ? (Math.PI / 2 - rad) * DEG : rad * DEG;
}

export function fromDisplay(kind, value) {
  if (value === null || value === undefined || value === "" || !Number.isFinite(Number(value))) return null;
  const v = Number(value);
  if (units.mode === "rad") return v;
  return kind === "hip" ? Math.PI / 2 - v / DEG : v / DEG;
}

// A [low, high] range in radians as the displayed [low, high] (sorted: hip flexion runs the other way).
export function rangeToDisplay(kind, rangeRad) {
  const a = toDisplay(kind, rangeRad[0]);
  const b = toDisplay(kind, rangeRad[1]);
  return [Math.min(a, b), Math.max(a, b)];
}

export function rangeFromDisplay(kind, lo, hi) {
  const a = fromDisplay(kind, lo);
  const b = fromDisplay(kind, hi);
  if (a === null || b === null) return null;
  return [Math.min(a, b), Math.max(a, b)];
}

export function unitText() { return units.mode === "rad" ? "rad" : "°"; }

export function angleLabel(joint) {
  return units.mode === "rad" ? `${joint}_rad (model angle)` : `${joint} flexion`;
}

export function show(value, digits) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "";
  const d = digits ?? (units.mode === "rad" ? 3 : 1);
  return String(Number(value.toFixed(d)));
}

// ---------------------------------------------------------------------------------- fields
let counter = 0;

// A labelled control: {wrap, input, hint, error}. `options`: [[value, text], ...] makes a select.
export function field({ id, label, type = "number", step = "any", options = null, value = "", hint = "",
  rows = 0, name = null } = {}) {
  id = id || `f-${++counter}`;
  const wrap = document.createElement("div");
  wrap.className = "field";
  const lab = document.createElement("label");
  lab.htmlFor = id;
  lab.textContent = label;
  let input;
  if (options) {
    input = document.createElement("select");
    for (const [v, text] of options) {
      const o = document.createElement("option");
      o.value = v;
      o.textContent = text;
      input.append(o);
    }
  } else if (rows) {
    input = document.createElement("textarea");
    input.rows = rows;
  } else {
    input = document.createElement("input");
    input.type = type;
    if (type === "number") input.step = step;
  }
  input.id = id;
  if (name) input.dataset.field = name;
  if (type === "checkbox") input.checked = Boolean(value);
  else if (!options || (value !== "" && value !== null && value !== undefined)) input.value = value ?? "";
  const hintEl = document.createElement("span");
  hintEl.className = "range-hint";
  hintEl.id = `${id}-hint`;
  hintEl.textContent = hint;
  const error = document.createElement("span");
  error.className = "field-error";
  error.id = `${id}-error`;
  error.hidden = true;
  input.setAttribute("aria-describedby", `${hintEl.id} ${error.id}`);
  if (type === "checkbox") wrap.append(input, lab, hintEl, error);
  else wrap.append(lab, input, hintEl, error);
  return { wrap, input, hint: hintEl, error };
}

export function markError(input, message) {
  input.setAttribute("aria-invalid", "true");
  const error = document.getElementById(`${input.id}-error`);
  if (error) {
    error.textContent = message;
    error.hidden = false;
  }
}

export function clearErrors(root) {
  for (const el of root.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
  for (const el of root.querySelectorAll(".field-error")) { el.textContent = ""; el.hidden = true; }
}

// Server errors (ApiError.fields: {"trajectory.hip_amplitude_rad": msg}) marked at their fields;
// `map`: field name -> input (or inputs). What maps to no field goes to `general`.
export function showFieldErrors(fields, map, general) {
  const rest = [];
  for (const [name, message] of Object.entries(fields || {})) {
    const target = map[name];
    if (!target) { rest.push(message); continue; }
    for (const input of Array.isArray(target) ? target : [target]) markError(input, message);
  }
  if (general) {
    general.textContent = rest.join(" ");
    general.hidden = rest.length === 0;
  }
  return rest;
}

export function num(input) {
  const v = input.value.trim();
  if (v === "") return null;
  const n = Number(v);
  return Number.isFinite(n) ? n : NaN;
}

export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (v !== null && v !== undefined && v !== false) e.setAttribute(k, v === true ? "" : v);
  }
  e.append(...children);
  return e;
}
