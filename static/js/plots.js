// uPlot helpers shared by the views: the paper's styling (reference red dashed, measured blue).
import uPlot from "/static/vendor/uplot/uPlot.esm.js";

export const REF = { stroke: "#c62828", dash: [8, 5], width: 2 };
export const MEAS = { stroke: "#1565c0", width: 2 };
export const MUSCLE_COLOURS = ["#1b5e20", "#66bb6a", "#4a148c", "#ba68c8", "#e65100", "#ffb74d"];
export const MUSCLE_DASH = [[], [6, 3], [], [6, 3], [], [6, 3]];

export function widthOf(container, fallback = 640) {
  const w = container.clientWidth || (container.parentElement && container.parentElement.clientWidth) || fallback;
  return Math.max(320, Math.min(w - 10, 1100));
}

// A time plot: series [{label, ...style}], data [x, y1, y2, ...].
// `live`: redrawn many times a second: no cursor, a legend without values (less work per frame).
export function timePlot(container, { title, yLabel, series, data, height = 220, xLabel = "time (s)", yRange = null,
  live = false }) {
  const opts = {
    title, width: widthOf(container), height,
    scales: { x: { time: false }, y: yRange ? { range: yRange } : { auto: true } },
    axes: [{ label: xLabel }, { label: yLabel }],
    series: [{ label: "t (s)" }, ...series.map((s) => ({ spanGaps: false, points: { show: false }, ...s }))],
    cursor: live ? { show: false } : { drag: { x: false, y: false } },
    legend: live ? { live: false } : {},
  };
  return new uPlot(opts, data, container);
}

// An x-y path (mode 2): paths [{label, ...style}], data [null, [xs, ys], [xs, ys], ...].
export function pathPlot(container, { title, xLabel, yLabel, series, data, height = 320 }) {
  const opts = {
    mode: 2, title, width: Math.min(widthOf(container), 480), height,
    scales: { x: { time: false, auto: true }, y: { auto: true } },
    axes: [{ label: xLabel }, { label: yLabel }],
    series: [{}, ...series.map((s) => ({ points: { show: false }, facets: [{ scale: "x", auto: true }, { scale: "y", auto: true }], ...s }))],
    legend: { show: true, live: false },
    cursor: { show: false },
  };
  return new uPlot(opts, data, container);
}

export { uPlot };
