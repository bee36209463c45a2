// A small reader of a session's log.csv (docs/formats.md): header first, comma-separated, "."
// decimal point, columns taken by name (never by order). Numeric columns become Float64Arrays;
// the `phase` column (text: approach, run, retreat) stays text. A last line cut short (a log
// read while it is written, or after a crash) is dropped; any other damage is a one-line error.

export const REQUIRED = ["time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad"];
const TEXT_COLUMNS = new Set(["phase"]);

export class LogFormatError extends Error {}

export function parseLog(text) {
  const lines = text.split(/\r?\n/);
  if (!lines.length || !lines[0].trim()) throw new LogFormatError("the log is empty");
  const header = lines[0].split(",").map((h) => h.trim());
  const missing = REQUIRED.filter((c) => !header.includes(c));
  if (missing.length) throw new LogFormatError(`the log lacks column(s) ${missing.join(", ")}`);
  const body = [];
  for (let i = 1; i < lines.length; i++) if (lines[i].trim()) body.push(i);
  const n = body.length;
  const columns = {};
  const text_ = {};
  header.forEach((name) => { if (TEXT_COLUMNS.has(name)) text_[name] = new Array(n); else columns[name] = new Float64Array(n); });
  let rows = 0;
  for (let k = 0; k < n; k++) {
    const last = k === n - 1;
    const cells = lines[body[k]].split(",");
    if (cells.length < header.length) {
      if (last) break; // cut short while written
      throw new LogFormatError(`log line ${body[k] + 1}: ${cells.length} cells, the header has ${header.length}`);
    }
    let whole = true;
    for (let j = 0; j < header.length; j++) {
      const name = header[j];
      const cell = cells[j].trim();
      if (name in text_) { text_[name][rows] = cell; continue; }
      const value = cell === "" ? NaN : Number(cell);
      if (Number.isNaN(value) && REQUIRED.includes(name)) {
        if (last) { whole = false; break; } // a number cut short on the last line
        throw new LogFormatError(`log line ${body[k] + 1}: column ${name} holds '${cell}', not a number`);
      }
      columns[name][rows] = value;
    }
    if (!whole) break;
    rows++;
  }
  if (rows === 0) throw new LogFormatError("the log has a header but no rows");
  for (const name in columns) columns[name] = columns[name].subarray(0, rows);
  for (const name in text_) text_[name] = text_[name].slice(0, rows);
  return { header, rows, columns, text: text_, col: (name) => columns[name] };
}
