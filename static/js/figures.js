// Paper-style figures of a finished session, drawn with uPlot (vendored): hip and knee flexion
// against time (reference red dashed, measured blue, clinical degrees), the six pressures against
// time, and the ankle path (measured blue, reference red dashed, metres). Long logs are thinned for
// drawing by min/max buckets: every point drawn is a logged row, and each bucket keeps the least
// and greatest value of every series, so peaks (the range of motion) survive the thinning.
import uPlot from "../vendor/uplot/uPlot.esm.js";
import { hipFlexionDeg, kneeFlexionDeg } from "./units.js";

export const REF_STYLE = { stroke: "#d32f2f", dash: [8, 5], width: 2 };
export const MEAS_STYLE = { stroke: "#1565c0", width: 2 };
const MUSCLE_STYLES = [
  { stroke: "#1565c0" }, { stroke: "#ef6c00", dash: [6, 4] },
  { stroke: "#2e7d32" }, { stroke: "#6a1b9a", dash: [6, 4] },
  { stroke: "#00838f" }, { stroke: "#c62828", dash: [2, 3] },
];

// Indices of the rows to draw: all when n <= maxPoints; else per bucket the first row and the
// rows of each series' least and greatest value, plus the last row. As many buckets as fit in
// maxPoints (the series often share their extremes' rows, so first try a bucket per 3 points).
export function decimateIndices(n, series, maxPoints) {
  if (n <= maxPoints) return Int32Array.from({ length: n }, (_, i) => i);
  let buckets = Math.max(1, Math.floor((maxPoints - 1) / 3));
  for (;;) {
    const idx = bucketIndices(n, series, buckets);
    if (idx.length <= maxPoints || buckets === 1) return idx;
    buckets = Math.max(1, Math.min(buckets - 1, Math.floor(buckets * 0.97 * maxPoints / idx.length)));
  }
}

function bucketIndices(n, series, buckets) {
  const size = n / buckets;
  const keep = new Uint8Array(n);
  keep[n - 1] = 1;
  for (let b = 0; b < buckets; b++) {
    const lo = Math.floor(b * size), hi = Math.min(n, Math.floor((b + 1) * size));
    if (hi <= lo) continue;
    keep[lo] = 1;
    for (const s of series) {
      let iMin = lo, iMax = lo;
      for (let i = lo + 1; i < hi; i++) {
        if (s[i] < s[iMin]) iMin = i;
        if (s[i] > s[iMax]) iMax = i;
      }
      keep[iMin] = 1;
      keep[iMax] = 1;
    }
  }
  let count = 0;
  for (let i = 0; i < n; i++) count += keep[i];
  const out = new Int32Array(count);
  for (let i = 0, k = 0; i < n; i++) if (keep[i]) out[k++] = i;
  return out;
}

function pick(values, idx) {
  const out = new Float64Array(idx.length);
  for (let k = 0; k < idx.length; k++) out[k] = values[idx[k]];
  return out;
}

function mapped(values, fn) {
  const out = new Float64Array(values.length);
  for (let i = 0; i < values.length; i++) out[i] = fn(values[i]);
  return out;
}

function figureBox(container, title, caption) {
  const fig = document.createElement("figure");
  fig.className = "airgait-figure";
  const cap = document.createElement("figcaption");
  cap.textContent = caption ? `${title}. ${caption}` : title;
  fig.append(cap);
  container.append(fig);
  return fig;
}

function width(container, wanted) {
  return Math.max(320, Math.min(wanted, (container.clientWidth || wanted) - 16));
}

// A time plot: x and series [{label, values, stroke, dash, width, scale}] (arrays of the same
// length); a series with scale "y2" is read on a right-hand axis labelled y2Label.
export function timePlot(container, { title, caption = "", x, series, xLabel = "time [s]", yLabel, y2Label = "",
  w = 720, h = 240, points = false, timeAxis = false }) {
  const fig = figureBox(container, title, caption);
  const axes = [{ label: xLabel }, { label: yLabel, scale: "y" }];
  const scales = { x: { time: timeAxis } };
  if (series.some((s) => s.scale === "y2")) {
    axes.push({ label: y2Label, scale: "y2", side: 1, grid: { show: false } });
    scales.y2 = { auto: true };
  }
  const opts = {
    width: width(container, w), height: h, scales, axes,
    series: [{ label: xLabel }, ...series.map((s) => ({
      label: s.label, stroke: s.stroke, dash: s.dash, width: s.width ?? 1.5, scale: s.scale || "y",
      points: { show: points, size: 6 }, spanGaps: true,
    }))],
  };
  const plot = new uPlot(opts, [x, ...series.map((s) => s.values)], fig);
  fig.setAttribute("aria-label", `${title}: ${series.map((s) => s.label).join(", ")} against ${xLabel}`);
  return plot;
}

// Hip and knee flexion [deg] against time: two plots (the paper's figure), one thinning for both.
export function angleFigures(container, log, { maxPoints = 2000 } = {}) {
  const c = log.columns;
  const hipRef = mapped(c.hip_ref_rad, hipFlexionDeg), hip = mapped(c.hip_rad, hipFlexionDeg);
  const kneeRef = mapped(c.knee_ref_rad, kneeFlexionDeg), knee = mapped(c.knee_rad, kneeFlexionDeg);
  const idx = decimateIndices(log.rows, [hipRef, hip, kneeRef, knee], maxPoints);
  const t = pick(c.time_s, idx);
  const plots = {};
  for (const [joint, ref, meas] of [["hip", hipRef, hip], ["knee", kneeRef, knee]]) {
    plots[joint] = timePlot(container, {
      title: `${joint === "hip" ? "Hip" : "Knee"} flexion`,
      caption: "reference red dashed, measured blue, clinical degrees (positive flexion)",
      x: t, yLabel: `${joint} flexion [deg]`,
      series: [{ label: `${joint} reference`, values: pick(ref, idx), ...REF_STYLE },
        { label: `${joint} measured`, values: pick(meas, idx), ...MEAS_STYLE }],
    });
  }
  return { plots, rows: idx };
}

// The six commanded pressures [MPa] against time (muscle order of GET /api/orthosis).
export function pressureFigure(container, log, muscles, { maxPoints = 2400 } = {}) {
  const cols = muscles.map((m) => log.columns[`p_cmd_${m}_mpa`]).filter(Boolean);
  const idx = decimateIndices(log.rows, cols, maxPoints);
  const plot = timePlot(container, {
    title: "Muscle pressures", caption: "commanded, six muscles (flexors solid, extensors dashed)",
    x: pick(log.columns.time_s, idx), yLabel: "pressure [MPa]", h: 260,
    series: muscles.map((m, i) => ({
      label: m.replace(/_/g, " "), values: pick(log.columns[`p_cmd_${m}_mpa`], idx), width: 1.5, ...MUSCLE_STYLES[i % 6],
    })),
  });
  return { plot, rows: idx };
}

// A polyline through the points in their order (uPlot's own line builder assumes x sorted).
function polyline(u, seriesIdx) {
  const [xs, ys] = u.data[seriesIdx];
  const s = u.series[seriesIdx];
  const xKey = s.facets[0].scale, yKey = s.facets[1].scale;
  const stroke = new Path2D();
  for (let i = 0; i < xs.length; i++) {
    const px = u.valToPos(xs[i], xKey, true), py = u.valToPos(ys[i], yKey, true);
    if (i === 0) stroke.moveTo(px, py); else stroke.lineTo(px, py);
  }
  return { stroke, fill: null, clip: null, band: null, gaps: null, flags: 0 };
}

// The ankle path (GET /api/sessions/{id}/ankle): x forward, y up, hip at the origin; equal scales.
export function ankleFigure(container, ankle, { size = 440 } = {}) {
  const fig = figureBox(container, "Ankle path",
    `measured blue, reference red dashed, metres (hip at the origin, x forward, y up; ${ankle.phase === "run" ? "run phase" : "whole session"})`);
  const xs = [...ankle.ankle_x_m, ...ankle.ankle_ref_x_m], ys = [...ankle.ankle_y_m, ...ankle.ankle_ref_y_m];
  const [x0, x1] = [Math.min(...xs), Math.max(...xs)], [y0, y1] = [Math.min(...ys), Math.max(...ys)];
  const half = 0.55 * Math.max(x1 - x0, y1 - y0, 0.02);
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  const side = Math.min(size, width(container, size));
  const opts = {
    mode: 2, width: side, height: side,
    scales: { x: { time: false, auto: false, range: [cx - half, cx + half] }, y: { auto: false, range: [cy - half, cy + half] } },
    axes: [{ label: "x forward [m]" }, { label: "y up [m]" }],
    legend: { live: false },
    cursor: { drag: { x: false, y: false }, points: { show: false } },
    // measured first, the dashed reference drawn over it (visible where they coincide)
    series: [{}, { label: "measured path", ...MEAS_STYLE, width: 2.5, paths: polyline, points: { show: false } },
      { label: "reference path", ...REF_STYLE, paths: polyline, points: { show: false } }],
  };
  const data = [null, [Float64Array.from(ankle.ankle_x_m), Float64Array.from(ankle.ankle_y_m)],
    [Float64Array.from(ankle.ankle_ref_x_m), Float64Array.from(ankle.ankle_ref_y_m)]];
  fig.setAttribute("aria-label", "Ankle path: reference and measured, x against y in metres");
  return new uPlot(opts, data, fig);
}

// Registered for the browser tests and the curious engineer: window.airgait.plots[name].
export function register(ctx, name, plot) {
  ctx.plots = ctx.plots || {};
  if (ctx.plots[name] && ctx.plots[name] !== plot) { try { ctx.plots[name].destroy(); } catch (_) { /* gone */ } }
  ctx.plots[name] = plot;
  return plot;
}

export function unregister(ctx, names) {
  for (const name of names) {
    const plot = ctx.plots && ctx.plots[name];
    if (plot) { try { plot.destroy(); } catch (_) { /* gone */ } delete ctx.plots[name]; }
  }
}

export function linkStyles() {
  if (!document.querySelector('link[data-airgait="history-css"]')) {
    const link = document.createElement("link");
    link.rel = "stylesheet";
    link.href = "/static/css/history.css";
    link.dataset.airgait = "history-css";
    document.head.append(link);
  }
}
