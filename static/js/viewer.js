// The 3D view (viser), embedded from the app's own origin: its client page and its websocket are
// relayed through authenticated app routes (/viewer/ and /viewer/ws), never viser's own port.

export function viewerUrl() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  return `/viewer/?websocket=${encodeURIComponent(`${scheme}://${location.host}/viewer/ws`)}`;
}

export function viewerFrame({ title = "3D view of the orthosis and its ankle path" } = {}) {
  const frame = document.createElement("iframe");
  frame.id = "viewer-frame";
  frame.title = title;
  frame.src = viewerUrl();
  frame.style.width = "100%";
  frame.style.height = "420px";
  frame.style.border = "1px solid #ccc";
  return frame;
}
