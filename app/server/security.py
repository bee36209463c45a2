"""Access: a token (Bearer header or the cookie it is traded for), and the server's own Host/Origin.

A pure ASGI middleware, so it guards HTTP and websockets alike and runs before any route:

* a Host header whose name is not the server's own (loopback names, or the host it was started
  on) -> 400: a DNS-rebinding page cannot talk to us under its own name;
* an Origin header that is not the server's own origin -> 403 (cross-site requests and
  cross-site websocket hijacking);
* every ``/api`` path except ``GET /api/health``, and every ``/viewer`` path (the 3D view's page
  and its websocket relay: viser itself has no authentication), needs ``Authorization: Bearer
  TOKEN`` or the session cookie -> else 401 (a websocket: closed before the handshake completes).
  Comparisons are constant-time (hmac.compare_digest).

The cookie's value is derived from the token (HMAC), so it carries no token and outlives a
restart with the same token; it is HttpOnly and SameSite=Strict.
"""

from __future__ import annotations

import hashlib
import hmac
import json
from http.cookies import SimpleCookie
from urllib.parse import urlsplit

COOKIE_NAME = "airgait_session"
LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})
PUBLIC = frozenset({("GET", "/api/health")})
GUARDED_PREFIXES = ("/api", "/viewer")


def needs_token(method: str, path: str) -> bool:
    """Whether this request needs the token: /api (but its public routes) and /viewer."""
    guarded = any(path == p or path.startswith(p + "/") for p in GUARDED_PREFIXES)
    return guarded and (method, path) not in PUBLIC


VIEWER_TICKET_S = 12 * 3600.0  # a therapist's day at the page


def viewer_ticket(token: str, now_s: float | None = None) -> str:
    """A ticket for the 3D view's frame: ``<expiry>.<HMAC(token, expiry)>``.

    The dashboard embeds the 3D view in a sandboxed iframe (no ``allow-same-origin``): Chromium
    runs such a frame in a renderer process of its own, so viser's WebGL and React work do not
    share the page's main thread with the live plots (measured here, headless chromium with
    SwiftShader on 2 cores: the plots fell from 50 to 9.5 redraws/s with a same-origin frame).
    An opaque-origin frame sends no cookie and ``Origin: null``, so it carries this ticket in its
    page URL and its websocket URL instead; only an authorized page gets one
    (GET /api/viewer/ticket), it opens nothing but /viewer paths, and it expires."""
    import time

    expiry = int((time.time() if now_s is None else now_s) + VIEWER_TICKET_S)
    mac = hmac.new(token.encode(), f"airgait-viewer-ticket/1:{expiry}".encode(), hashlib.sha256).hexdigest()
    return f"{expiry}.{mac}"


def viewer_ticket_ok(token: bytes, ticket: str, now_s: float | None = None) -> bool:
    import time

    expiry, _, mac = ticket.partition(".")
    if not expiry.isdigit() or len(expiry) > 12 or not mac:
        return False
    want = hmac.new(token, f"airgait-viewer-ticket/1:{expiry}".encode(), hashlib.sha256).hexdigest()
    return hmac.compare_digest(mac.encode(), want.encode()) and int(expiry) >= (time.time() if now_s is None else now_s)


def _query_ticket(scope) -> str | None:
    from urllib.parse import parse_qs

    raw = scope.get("query_string") or b""
    if b"ticket=" not in raw:
        return None
    values = parse_qs(raw.decode("latin-1")).get("ticket")
    return values[0] if values else None


def cookie_value(token: str) -> str:
    return hmac.new(token.encode(), b"airgait-session-cookie/1", hashlib.sha256).hexdigest()


def _host_name(value: str) -> str:
    value = value.strip().lower()
    if value.startswith("["):
        return value[: value.find("]") + 1] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class Guard:
    def __init__(self, app, token: str, hosts: frozenset[str], port: int | None) -> None:
        self.app = app
        self._token = token.encode()
        self._cookie = cookie_value(token).encode()
        self.hosts = frozenset(h.lower() for h in hosts)
        self.port = port

    def token_ok(self, candidate: str) -> bool:
        return hmac.compare_digest(candidate.encode(), self._token)

    def _authorized(self, headers: dict[str, str]) -> bool:
        auth = headers.get("authorization", "")
        if auth[:7].lower() == "bearer " and hmac.compare_digest(auth[7:].strip().encode(), self._token):
            return True
        raw = headers.get("cookie")
        if raw:
            try:
                cookie = SimpleCookie()
                cookie.load(raw)
            except Exception:
                return False
            morsel = cookie.get(COOKIE_NAME)
            if morsel is not None and hmac.compare_digest(morsel.value.encode(), self._cookie):
                return True
        return False

    def _origin_ok(self, origin: str) -> bool:
        try:
            parts = urlsplit(origin)
            port = parts.port
        except ValueError:
            return False
        if parts.scheme not in ("http", "https") or (parts.hostname or "") not in {h.strip("[]") for h in self.hosts}:
            return False
        if self.port is not None:
            return (port or (443 if parts.scheme == "https" else 80)) == self.port
        return True

    async def __call__(self, scope, receive, send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers: dict[str, str] = {}
        hosts_sent = []
        for key, value in scope.get("headers") or ():
            name = key.decode("latin-1").lower()
            if name == "host":
                hosts_sent.append(value.decode("latin-1"))
            headers.setdefault(name, value.decode("latin-1"))
        status, message = None, None
        path = scope.get("path", "")
        # The 3D view's sandboxed frame: an opaque origin ("null"), authorized by its ticket.
        ticketed = ((path == "/viewer" or path.startswith("/viewer/")) and
                    (ticket := _query_ticket(scope)) is not None and viewer_ticket_ok(self._token, ticket))
        if not hosts_sent or any(_host_name(h) not in self.hosts for h in hosts_sent):
            status, message = 400, "Host header is not this server's (DNS rebinding refused)"
        elif "origin" in headers and not (ticketed and headers["origin"] == "null") \
                and not self._origin_ok(headers["origin"]):
            status, message = 403, "Origin is not this server's (cross-site request refused)"
        else:
            method = scope.get("method", "GET") if kind == "http" else "GET"
            if needs_token(method, path) and not ticketed:
                if not self._authorized(headers):
                    status, message = 401, "missing or wrong token (Authorization: Bearer TOKEN, or the session cookie)"
        if status is None:
            return await self.app(scope, receive, send)
        if kind == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": message})
            return
        body = json.dumps({"detail": message}).encode()
        extra = [(b"www-authenticate", b"Bearer")] if status == 401 else []
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()), *extra]})
        await send({"type": "http.response.body", "body": body})
