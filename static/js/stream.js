// The live stream (websocket /api/live, LiveMessage of app/server/models.py), shared by the stop bar
// and the Live view. Reconnects with backoff (0.25 s doubling to 5 s) when it drops; listeners get
// every message and every change of the link to the server.

const listeners = new Set();

export const stream = {
  connected: false,
  last: null,          // the newest message
  lastStateAt: 0,      // performance.now() of the newest "state" message
  messages: 0,
  reconnects: 0,
  ws: null,
  paused: false,       // tests: keep the link down (dropForTest)
  on(fn) { listeners.add(fn); return () => listeners.delete(fn); },
};

function emit(kind, message) {
  for (const fn of listeners) {
    try { fn(kind, message); } catch (error) { console.error(error); }
  }
}

let backoffMs = 250;
let timer = null;

function url() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  return `${scheme}://${location.host}/api/live`;
}

export function connect() {
  if (stream.paused) { schedule(); return; }
  if (stream.ws && (stream.ws.readyState === WebSocket.OPEN || stream.ws.readyState === WebSocket.CONNECTING)) return;
  clearTimeout(timer);
  let ws;
  try {
    ws = new WebSocket(url());
  } catch (_) {
    schedule();
    return;
  }
  stream.ws = ws;
  // No message for 2 s (the server sends >= 2 Hz even when idle): treat the link as dropped.
  let watchdog = null;
  const feed = () => {
    clearTimeout(watchdog);
    watchdog = setTimeout(() => { try { ws.close(); } catch (_) { /* closed */ } }, 2000);
  };
  ws.onopen = () => {
    backoffMs = 250;
    stream.connected = true;
    feed();
    emit("open", null);
  };
  ws.onmessage = (event) => {
    feed();
    let message;
    try { message = JSON.parse(event.data); } catch (_) { return; }
    stream.last = message;
    stream.messages += 1;
    if (message.type === "state") stream.lastStateAt = performance.now();
    emit("message", message);
  };
  ws.onclose = () => {
    clearTimeout(watchdog);
    if (stream.ws !== ws) return;
    const was = stream.connected;
    stream.connected = false;
    stream.ws = null;
    emit("close", { was });
    schedule();
  };
  ws.onerror = () => { /* onclose follows */ };
}

function schedule() {
  clearTimeout(timer);
  stream.reconnects += 1;
  timer = setTimeout(connect, backoffMs);
  backoffMs = Math.min(5000, backoffMs * 2);
}

// For tests and engineers: drop the link on purpose and keep it down for ``holdMs`` (then it
// reconnects by itself, with the same backoff as after a real drop).
export function dropForTest(holdMs = 0) {
  stream.paused = holdMs > 0;
  if (holdMs > 0) setTimeout(() => { stream.paused = false; }, holdMs);
  if (stream.ws) stream.ws.close();
}
