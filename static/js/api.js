// The REST client: same-origin fetch with the session cookie; errors carry the server's message.

export class ApiError extends Error {
  constructor(status, message, fields) {
    super(message);
    this.status = status;
    this.fields = fields; // {"trajectory.hip_amplitude_rad": "message", ...} for a 422
  }
}

function fieldsOf(detail) {
  const fields = {};
  if (Array.isArray(detail)) {
    for (const item of detail) {
      const loc = (item.loc || []).filter((p) => p !== "body").join(".");
      fields[loc || "body"] = item.msg;
    }
  }
  return fields;
}

// ``keepalive``: the request outlives the page (a stop sent as the tab closes still arrives).
export async function request(method, path, body, { timeoutMs = 10000, raw = false, keepalive = false } = {}) {
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), timeoutMs);
  const init = { method, credentials: "same-origin", signal: ctrl.signal, headers: {}, keepalive };
  if (body !== undefined) {
    if (typeof body === "string") {
      init.headers["Content-Type"] = "text/csv";
      init.body = body;
    } else {
      init.headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (error) {
    throw new ApiError(0, `the server did not answer (${error.name === "AbortError" ? "timeout" : error.message})`, {});
  } finally {
    clearTimeout(timer);
  }
  if (!response.ok) {
    let detail = `${response.status} ${response.statusText}`;
    let fields = {};
    try {
      const data = await response.json();
      fields = fieldsOf(data.detail);
      detail = Array.isArray(data.detail) ? data.detail.map((d) => d.msg).join("; ") : String(data.detail);
    } catch (_) { /* not JSON */ }
    throw new ApiError(response.status, detail, fields);
  }
  if (raw) return response;
  const type = response.headers.get("content-type") || "";
  return type.includes("json") ? response.json() : response.text();
}

export const api = {
  get: (path, opts) => request("GET", path, undefined, opts),
  post: (path, body, opts) => request("POST", path, body, opts),
  patch: (path, body, opts) => request("PATCH", path, body, opts),
};
