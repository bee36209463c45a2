// The 3D view (viser), embedded from the app's own origin: its client page and its websocket are
// relayed through authenticated app routes (/viewer/ and /viewer/ws), never viser's own port.
// The scene's state as data: GET /api/viewer/state (api.js); docs/dashboard.md "The 3D view".

// A side view of the sagittal plane: the camera looks along viser's +y (lateral), x (walking
// direction) to the right, z up; the hip at the origin, the ankle path about 0.5-0.8 m below.
// The server sets the same initial camera (app/server/viewer.py CAMERA_*).
export const CAMERA = {
  initialCameraPosition: [0.05, -1.9, -0.3],
  initialCameraLookAt: [0.05, 0.0, -0.42],
  initialCameraUp: [0.0, 0.0, 1.0],
};

export function viewerUrl({ camera = CAMERA } = {}) {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const params = [`websocket=${encodeURIComponent(`${scheme}://${location.host}/viewer/ws`)}`];
  for (const [key, value] of Object.entries(camera || {})) {
    params.push(`${key}=${value.join(",")}`);
  }
  params.push("hideViserLogo");
  return `/viewer/?${params.join("&")}`;
}

export function viewerFrame({ title = "3D view of the orthosis and its ankle path", height = "420px" } = {}) {
  const frame = document.createElement("iframe");
  frame.id = "viewer-frame";
  frame.title = title;
  frame.src = viewerUrl();
  frame.style.width = "100%";
  frame.style.height = height;
  frame.style.border = "1px solid #ccc";
  frame.setAttribute("loading", "eager");
  return frame;
}
