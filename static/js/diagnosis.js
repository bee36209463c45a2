// The diagnosis panel of a finished session: what the simulation gets wrong on its log, the
// cause, how much the extended model gains, and "use this model for the patient".
// REST: POST/GET /api/sessions/{id}/diagnosis, POST /api/patients/{id}/model (docs/server.md).
import { api } from "./api.js";

const VERDICTS = {
  no_discrepancy: ["ok", "The model matches this session: nothing to add."],
  explained: ["ok", "Explained: the extended model accounts for what the model missed."],
  partly_explained: ["warn", "Partly explained: the extended model accounts for some of it."],
  unexplained: ["bad", "Unexplained: the differences match none of the known causes."],
};

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") node.textContent = v; else node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

function mrad(x) { return x === null || x === undefined ? "–" : (1000 * x).toFixed(1); }

function render(box, result, session, ctx) {
  const out = box.querySelector(".diagnosis-result");
  out.replaceChildren();
  if (result.state === "running") {
    out.append(el("p", { class: "badge warn", role: "status", text: "Diagnosing… (a few seconds)" }));
    return;
  }
  if (result.state === "failed") {
    out.append(el("p", { class: "badge bad", role: "status", text: `Could not diagnose: ${result.error}` }));
    return;
  }
  const [kind, words] = VERDICTS[result.verdict] || ["warn", result.verdict];
  out.append(el("p", { class: `badge ${kind}`, role: "status", "data-verdict": result.verdict, text: words }));
  if (result.summary) out.append(el("p", { class: "diagnosis-summary", text: result.summary }));
  if (result.findings.length) {
    const table = el("table", { class: "diagnosis-findings" },
      el("caption", { text: "Findings (held-out gain: how much closer the extended model comes)" }),
      el("thead", {}, el("tr", {}, ...["Cause", "Where", "Estimate", "Held-out gain"].map((h) => el("th", { scope: "col", text: h })))));
    const body = el("tbody");
    for (const f of result.findings) {
      const [key, value] = Object.entries(f.estimate)[0];
      body.append(el("tr", {}, el("td", { text: f.cause.replaceAll("_", " ") }), el("td", { text: f.where }),
        el("td", { text: `${key} = ${Number(value).toPrecision(3)}` }), el("td", { text: `${f.gain_percent.toFixed(0)} %` })));
    }
    table.append(body);
    out.append(table);
  }
  const n = result.rmse_nominal_rad || {}, x = result.rmse_extended_rad || {};
  out.append(el("p", { class: "diagnosis-rmse",
    text: `Held-out tracking of the model [mrad], hip / knee: as it was ${mrad(n.hip)} / ${mrad(n.knee)}, ` +
          `extended ${mrad(x.hip)} / ${mrad(x.knee)}.` }));
  out.append(el("p", {}, el("a", { href: result.links.json, download: "", text: "Download diagnosis.json" })));
  if (result.findings.length && session.patient_id) {
    const adopt = el("button", { type: "button", id: "btn-adopt-model",
      text: `Use the extended model for patient ${session.patient_id}` });
    const note = el("span", { role: "status", class: "adopt-status" });
    adopt.addEventListener("click", async () => {
      adopt.disabled = true;
      try {
        const patient = await api.post(`/api/patients/${encodeURIComponent(session.patient_id)}/model`,
          { session_id: session.id });
        note.textContent = ` ✔ Patient ${patient.id}'s sessions now run on ${patient.settings.params_file}.`;
      } catch (error) {
        note.textContent = ` ✖ ${error.message}`;
        adopt.disabled = false;
      }
    });
    out.append(el("p", {}, adopt, note));
  }
}

// A panel for the session page: `session` is a SessionOut (GET /api/sessions/{id}).
export function diagnosisPanel(ctx, session) {
  const box = el("section", { class: "diagnosis", "aria-labelledby": "diagnosis-title" },
    el("h2", { id: "diagnosis-title", text: "Diagnosis: where the model and this session differ" }));
  const running = ["pending", "approaching", "running", "retreating"].includes(session.status);
  const start = el("button", { type: "button", id: "btn-diagnose", text: "Diagnose this session" });
  start.disabled = running;
  box.append(el("p", {}, start, running ? el("span", { text: " (when the session has ended)" }) : ""));
  box.append(el("div", { class: "diagnosis-result", "aria-live": "polite" }));
  let timer = null;
  let alive = true;
  const base = `/api/sessions/${encodeURIComponent(session.id)}/diagnosis`;

  async function poll() {
    if (!alive) return;
    try {
      const result = await api.get(base);
      render(box, result, session, ctx);
      if (result.state === "running") timer = setTimeout(poll, 500);
      else start.disabled = false;
    } catch (error) {
      render(box, { state: "failed", error: error.message }, session, ctx);
      start.disabled = false;
    }
  }

  start.addEventListener("click", async () => {
    start.disabled = true;
    try {
      const result = await api.post(base);
      render(box, result, session, ctx);
      if (result.state === "running") timer = setTimeout(poll, 500); else start.disabled = false;
    } catch (error) {
      render(box, { state: "failed", error: error.message }, session, ctx);
      start.disabled = false;
    }
  });
  // A diagnosis done before (or running) shows at once.
  api.get(base).then((result) => {
    render(box, result, session, ctx);
    if (result.state === "running") timer = setTimeout(poll, 500);
  }).catch(() => { /* 404: not diagnosed yet */ });
  box.dispose = () => { alive = false; if (timer) clearTimeout(timer); };
  return box;
}
