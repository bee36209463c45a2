"""The 3D view's routes: viser's client page under /viewer/, its websocket relayed at /viewer/ws,
and the view's REST routes (/api/viewer/state, /api/viewer/show).

viser has no authentication, so the browser never talks to it: viser listens on 127.0.0.1 only,
and every /viewer path sits behind security.Guard exactly like /api (token or cookie, Host and
Origin). The relay is a pump in each direction over one websocket client connection to viser per
browser (the ``websockets`` library): each direction awaits its send before it reads the next
message, so what waits is bounded by the client's queue (:data:`RELAY_QUEUE` messages) and TCP;
when either side closes, both are closed.
"""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Annotated

from fastapi import FastAPI, Query, Request, WebSocket
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response

from .models import ViewerShow, ViewerState, ViewerTicket
from .store import json_safe

RELAY_QUEUE = 32  # messages from viser waiting for the browser, at most (websockets' max_queue)
MAX_MESSAGE_BYTES = 50 * 1024 * 1024  # viser's own limit
CLOSE_TIMEOUT_S = 1.0


def viser_client_dir() -> Path:
    """viser's built client (one self-contained index.html in viser 1.1)."""
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


# The dashboard's frame is sandboxed (an opaque origin, a process of its own: static/js/viewer.js),
# where history.replaceState with a URL throws a SecurityError; viser's client calls it to show its
# websocket address in the address bar, and the exception would stop it before it connects. The
# page it is served in gets this shim first: replaceState that cannot run does nothing. And the
# client (re)connects only while its document has the focus, which a frame in the dashboard's
# page rarely has (the therapist works in the page): it is a display, so it always may.
# In a frame narrower than 576 px viser shows its control panel as a bottom sheet, open, over the
# leg (the desktop panel is minimized by the server); the scene registers no controls, so the
# sheet only hides the view: it is not shown.
_SHIM = (b"<script>(function(){var h=window.history,r=h.replaceState.bind(h);"
         b"h.replaceState=function(){try{return r.apply(null,arguments);}catch(e){}};"
         b"document.hasFocus=function(){return true;};})();</script>"
         b"<style>.mantine-Paper-root[style*='position: fixed'][style*='bottom: 0px'][style*='width: 20em']"
         b"{display:none !important}</style>")
_PAGE: dict = {}


def _client_page() -> bytes:
    path = viser_client_dir() / "index.html"
    key = (str(path), path.stat().st_mtime_ns)
    if _PAGE.get("key") != key:
        html = path.read_bytes()
        at = html.find(b"<head>")
        _PAGE["html"] = html[:at + 6] + _SHIM + html[at + 6:] if at >= 0 else _SHIM + html
        _PAGE["key"] = key
    return _PAGE["html"]


def register_viewer_routes(app: FastAPI, holder: dict, guarded: dict, not_found: dict, err) -> None:
    from .viewer import ViewerError, disabled_state

    def view():
        return holder.get("viewer")

    off = {503: err("the 3D view is off (airgait serve --no-viewer)")}

    @app.get("/api/viewer/ticket", response_model=ViewerTicket, responses=guarded, tags=["viewer"],
             summary="A ticket for the 3D view's sandboxed frame (its page and websocket URLs carry it)")
    def viewer_ticket_route(request: Request):
        from .security import VIEWER_TICKET_S, viewer_ticket

        return {"ticket": viewer_ticket(request.app.state.token), "valid_s": VIEWER_TICKET_S}

    @app.get("/api/viewer/state", response_model=ViewerState, responses=guarded, tags=["viewer"],
             summary="What the 3D view shows: session, mode, pose, muscle colours, paths, update count")
    def viewer_state(points: Annotated[bool, Query(description="include the path points")] = False):
        v = view()
        return json_safe(v.state(points=points) if v is not None else disabled_state())

    @app.post("/api/viewer/show", response_model=ViewerState, tags=["viewer"],
              responses={**guarded, **not_found, **off},
              summary="Show a session in the 3D view: a finished one whole (from its log), the running one live",
              description="422 (validation error): the body is not a session id, or its log.csv cannot be read.")
    def viewer_show(body: ViewerShow):
        v = view()
        if v is None:
            return JSONResponse({"detail": "the 3D view is off (airgait serve --no-viewer)"}, status_code=503)
        try:
            return json_safe(v.show_session(body.session_id))
        except ViewerError as error:
            if error.status == 422:
                return JSONResponse({"detail": [{"loc": ["body", "session_id"], "msg": error.message,
                                                 "type": "value_error"}]}, status_code=422)
            return JSONResponse({"detail": error.message}, status_code=error.status)

    # ---------------------------------------------------------------- viser's client page
    @app.get("/viewer", include_in_schema=False)
    async def viewer_root(request: Request):
        query = request.url.query
        return RedirectResponse("/viewer/" + (f"?{query}" if query else ""), status_code=307)

    @app.get("/viewer/", include_in_schema=False)
    async def viewer_page():
        if view() is None:
            return JSONResponse({"detail": "the 3D view is off (airgait serve --no-viewer)"}, status_code=503)
        return HTMLResponse(_client_page(), headers={"Cache-Control": "no-store"})

    @app.get("/viewer/{name:path}", include_in_schema=False)
    async def viewer_asset(name: str):
        root = viser_client_dir()
        path = (root / name).resolve()
        if view() is None or root not in path.parents or not path.is_file():
            return Response(status_code=404)
        return FileResponse(path)

    # ------------------------------------------------------------------------- the relay
    @app.websocket("/viewer/ws")
    async def viewer_ws(ws: WebSocket):
        v = view()
        if v is None or v.port is None:
            await ws.close(code=1013, reason="the 3D view is off")
            return
        import websockets

        offered = ws.scope.get("subprotocols") or []
        protocol = next((p for p in offered if p.startswith("viser-v")), None)
        options = dict(subprotocols=[protocol] if protocol else None, max_size=MAX_MESSAGE_BYTES,
                       max_queue=RELAY_QUEUE, compression=None, open_timeout=5.0, close_timeout=CLOSE_TIMEOUT_S)
        try:
            try:  # never through a proxy from the environment (websockets >= 15 would use one)
                upstream = await websockets.connect(f"ws://127.0.0.1:{v.port}", proxy=None, **options)
            except TypeError:  # websockets < 15: no proxy support, nor the need
                upstream = await websockets.connect(f"ws://127.0.0.1:{v.port}", **options)
        except (OSError, asyncio.TimeoutError, websockets.exceptions.WebSocketException):
            await ws.close(code=1011, reason="the 3D view is not reachable")
            return
        await ws.accept(subprotocol=upstream.subprotocol)
        stats = v.relay
        stats["connections"] += 1
        stats["open"] += 1

        async def to_browser() -> None:
            async for message in upstream:
                if isinstance(message, bytes):
                    await ws.send_bytes(message)
                else:
                    await ws.send_text(message)
                stats["to_browser_messages"] += 1
                stats["to_browser_bytes"] += len(message)

        async def to_viser() -> None:
            while True:
                message = await ws.receive()
                if message["type"] == "websocket.disconnect":
                    return
                data = message.get("bytes")
                if data is None:
                    data = message.get("text")
                if data is not None:
                    await upstream.send(data)
                    stats["from_browser_messages"] += 1

        tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viser())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            with contextlib.suppress(Exception):
                await upstream.close()
            with contextlib.suppress(Exception):
                await ws.close()
            stats["open"] -= 1
