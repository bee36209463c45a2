// The 3D view (viser), embedded from the app's own server: its client page and its websocket are
// relayed through authenticated app routes (/viewer/ and /viewer/ws), never viser's own port.
// The scene's state as data: GET /api/viewer/state (api.js); docs/dashboard.md "The 3D view".
//
// The frame is loaded from the server's other loopback name (127.0.0.1 <-> localhost): another
// site, so Chromium runs it in a renderer process of its own and viser's WebGL and React work
// never take the page's main thread from the live plots (with a same-site frame they fell from 50
// to 9.5 redraws/s, headless chromium with SwiftShader on 2 cores). A cross-site frame gets no
// SameSite cookie: the page asks for a ticket (GET /api/viewer/ticket) and puts it in the frame's
// URL and its websocket URL (app/server/security.py, viewer_ticket). On any other host name the
// frame stays on the page's own origin (same process; the ticket still works).

const OTHER_LOOPBACK = { "127.0.0.1": "localhost", localhost: "127.0.0.1" };

export function viewerOrigin() {
  const other = OTHER_LOOPBACK[location.hostname];
  return other ? `${location.protocol}//${other}${location.port ? `:${location.port}` : ""}` : location.origin;
}

// A side view of the sagittal plane: the camera looks along viser's +y (lateral), x (walking
// direction) to the right, z up; the hip at the origin, the ankle path about 0.5-0.8 m below.
// The server sets the same initial camera (app/server/viewer.py CAMERA_*).
export const CAMERA = {
  initialCameraPosition: [0.05, -1.45, -0.35],
  initialCameraLookAt: [0.05, 0.0, -0.42],
  initialCameraUp: [0.0, 0.0, 1.0],
};

export function viewerUrl({ camera = CAMERA, ticket = null, origin = null } = {}) {
  const base = origin || location.origin;
  const wsBase = base.replace(/^http/, "ws");
  const t = ticket ? `?ticket=${encodeURIComponent(ticket)}` : "";
  const params = ticket ? [`ticket=${encodeURIComponent(ticket)}`] : [];
  params.push(`websocket=${encodeURIComponent(`${wsBase}/viewer/ws${t}`)}`);
  for (const [key, value] of Object.entries(camera || {})) {
    params.push(`${key}=${value.join(",")}`);
  }
  params.push("hideViserLogo");
  return `${origin ? base : ""}/viewer/?${params.join("&")}`;
}

async function ticket() {
  const r = await fetch("/api/viewer/ticket", { credentials: "same-origin" });
  if (!r.ok) throw new Error(`the 3D view's ticket: ${r.status}`);
  return (await r.json()).ticket;
}

export function viewerFrame({ title = "3D view of the orthosis and its ankle path", height = "420px" } = {}) {
  const frame = document.createElement("iframe");
  frame.id = "viewer-frame";
  frame.title = title;
  frame.style.width = "100%";
  frame.style.height = height;
  frame.style.border = "1px solid #ccc";
  frame.setAttribute("loading", "eager");
  frame.ready = ticket().then((t) => { frame.src = viewerUrl({ ticket: t, origin: viewerOrigin() }); return frame; });
  frame.ready.catch(() => { frame.replaceWith(Object.assign(document.createElement("p"), {
    textContent: "The 3D view is not available (no ticket from the server).", className: "note" })); });
  return frame;
}
