"""The session server: FastAPI app factory (``create_app``), run by ``airgait serve`` on uvicorn.

The app's lifespan opens the index (rebuilding it from the folders when missing, marking
unfinished sessions ``interrupted``) and, on shutdown, stops a running session (vents) and ends
the loop process. The loop process itself is started at start-up only with ``eager_loop=True``
(``airgait serve``); otherwise on the first session, so that a lifespan (schemathesis runs one
per app) stays cheap. docs/server.md describes the API; the OpenAPI schema is /openapi.json.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import hmac
import io
import json
import os
import secrets
from pathlib import Path
from typing import Annotated, Literal

from fastapi import Body, FastAPI, Path as PathParam, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.staticfiles import StaticFiles
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response, StreamingResponse
from pydantic import BaseModel

from controller import __version__

from .manager import ApiError, SessionManager, _field_loc
from .models import (MAX_DURATION_S, MAX_FREQUENCY_HZ, MIN_FREQUENCY_HZ, STATUSES, AdjustOut, AdjustRequest,
                     AnklePathsOut, DeviceOut, HealthOut, LiveMessage, OrthosisOut, PatientCreate, PatientOut,
                     PatientPatch, PatientSettings, PreviewOut, ProgressOut, RecordingOut, SessionEventsOut,
                     SessionList, SessionOut, SessionRequest, SessionSummary, StopOut, ViewerShow, ViewerState)
from .relay import register_viewer_routes
from .security import COOKIE_NAME, LOOPBACK_NAMES, Guard, cookie_value
from .store import ID_PATTERN, UNFINISHED, Store, StoreError, json_safe, now_iso

MAX_RECORDING_BYTES = 2 * 1024 * 1024
LIVE_RATE_HZ = 50.0
IDLE_RATE_HZ = 2.0
CHUNK = 64 * 1024


class ErrorOut(BaseModel):
    detail: str


def _err(description: str) -> dict:
    return {"model": ErrorOut, "description": description}


GUARDED = {400: _err("Host header not this server's"), 401: _err("missing or wrong token"),
           403: _err("Origin not this server's")}
NOT_FOUND = {404: _err("no such id")}
SessionId = Annotated[str, PathParam(pattern=ID_PATTERN, max_length=96, description="a session id")]
PatientId = Annotated[str, PathParam(pattern=ID_PATTERN, max_length=96, description="a patient id")]


def _error_response(error: ApiError) -> JSONResponse:
    if error.status == 422:
        return JSONResponse({"detail": [{"loc": _field_loc(error.field), "msg": error.message, "type": error.kind}]},
                            status_code=422)
    return JSONResponse({"detail": error.message}, status_code=error.status)


STATIC_DIR = Path(__file__).resolve().parents[2] / "static"


def _sign_in_page() -> str:
    """What a browser without the token sees: no data, no 3D view, only how to sign in."""
    return ("<!doctype html><html lang='en'><head><meta charset='utf-8'><title>AIRGAIT: sign in</title></head>"
            "<body><h1>AIRGAIT control studio</h1><p id='sign-in'>Not signed in. Open the link that "
            "<code>airgait serve</code> printed (it ends in <code>?token=...</code>).</p></body></html>")


def create_app(sessions_dir: str | Path = "sessions", token: str | None = None, params_file: str | None = None,
               device: str = "simulator", host: str = "127.0.0.1", port: int | None = None,
               device_options: dict | None = None,
               allowed_hosts: tuple[str, ...] = (), eager_loop: bool = False, secure_cookie: bool = False,
               viewer: bool = True) -> FastAPI:
    """The app. ``token`` defaults to AIRGAIT_TOKEN or a fresh random one (``app.state.token``).

    ``viewer``: run the 3D view (viser on loopback, relayed at /viewer/; app/server/viewer.py)."""
    from controller.runtime.files import load_params

    token = token or os.environ.get("AIRGAIT_TOKEN") or secrets.token_urlsafe(32)
    params = load_params(params_file)
    holder: dict = {}

    def manager() -> SessionManager:
        return holder["manager"]

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI):
        store = Store(sessions_dir)
        mgr = SessionManager(store, params, params_file, device, eager_loop, device_options)
        mgr.start()
        holder["manager"] = mgr
        app.state.manager = mgr
        view = None
        if viewer:
            from .viewer import ViewerService

            view = ViewerService(mgr, params)
            try:
                await asyncio.to_thread(view.start)
            except Exception as error:  # the sessions do not depend on the view: serve without it
                import sys

                print(f"airgait serve: the 3D view did not start ({type(error).__name__}: {error}); serving "
                      "without it", file=sys.stderr, flush=True)
                await asyncio.to_thread(view.close)
                view = None
        holder["viewer"] = view
        app.state.viewer = view
        try:
            yield
        finally:
            runner = getattr(app.state, "diagnosis", None)
            if runner is not None:
                runner.close()
            if view is not None:
                await asyncio.to_thread(view.close)
            await asyncio.to_thread(mgr.close)
            store.close()

    app = FastAPI(title="AIRGAIT session server", version=__version__, lifespan=lifespan, redirect_slashes=False,
                  description="Sessions on the AIRGAIT orthosis (simulator or rig). Every /api route but "
                              "GET /api/health needs `Authorization: Bearer TOKEN` or the session cookie. "
                              "The websocket /api/live streams LiveMessage (components.schemas).")
    app.state.token = token
    hosts = set(LOOPBACK_NAMES) | {host.lower()} | {h.lower() for h in allowed_hosts}

    @app.exception_handler(ApiError)
    async def _api_error(request: Request, error: ApiError):
        return _error_response(error)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, error: RequestValidationError):
        detail = []
        for item in error.errors():
            loc = [str(p) if not isinstance(p, int) else p for p in item.get("loc", ())]
            field = ".".join(str(p) for p in loc[1:]) or str(loc[0] if loc else "body")
            msg = str(item.get("msg", "invalid")).removeprefix("Value error, ")
            if item.get("type") == "extra_forbidden":
                msg = "unknown field"
            detail.append({"loc": loc, "msg": f"{field}: {msg}", "type": str(item.get("type", "value_error"))})
        return JSONResponse({"detail": detail}, status_code=422)

    # ------------------------------------------------------------------------- the page
    @app.get("/", include_in_schema=False)
    async def index(request: Request, token_param: Annotated[str | None, Query(alias="token")] = None):
        if token_param is not None:
            if not hmac.compare_digest(token_param.encode(), token.encode()):
                return HTMLResponse(_sign_in_page(), status_code=401)
            response = RedirectResponse("/", status_code=303)  # drops the token from the address bar
            response.set_cookie(COOKIE_NAME, cookie_value(token), httponly=True, samesite="strict",
                                secure=secure_cookie, path="/")
            return response
        authorized = hmac.compare_digest((request.cookies.get(COOKIE_NAME) or "").encode(),
                                         cookie_value(token).encode())
        if not authorized:
            return HTMLResponse(_sign_in_page(), status_code=401)
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    # --------------------------------------------------------------------------- system
    @app.get("/api/health", response_model=HealthOut, responses={400: GUARDED[400], 403: GUARDED[403]},
             tags=["system"])
    async def health():
        return {"status": "ok", "version": __version__}

    @app.get("/api/orthosis", response_model=OrthosisOut, responses=GUARDED, tags=["system"])
    async def orthosis():
        from controller.model.facts import (CONTROLLER_NAMES, DEFAULT_FREQUENCY_HZ, JOINT_NAMES, MUSCLE_NAMES,
                                            PAPER_SINE_RAD)

        j = params.joints
        return {
            "name": params.name, "muscles": list(MUSCLE_NAMES), "joints": list(JOINT_NAMES),
            "rom_rad": {"hip": j.hip_rom_rad, "knee": j.knee_rom_rad},
            "end_stops_rad": {"hip": j.hip_end_stops_rad, "knee": j.knee_end_stops_rad},
            "pressure_range_mpa": (params.pneumatics.pressure_min_mpa, params.pneumatics.pressure_max_mpa),
            "frequency_range_hz": (MIN_FREQUENCY_HZ, MAX_FREQUENCY_HZ), "max_duration_s": MAX_DURATION_S,
            "rate_hz": params.control.rate_hz, "base_force_n": params.control.base_force_n,
            "controllers": list(CONTROLLER_NAMES), "trajectory_kinds": ["sine", "square", "recorded"],
            "devices": [device],
            "defaults": {**PAPER_SINE_RAD, "frequency_hz": DEFAULT_FREQUENCY_HZ, "duration_s": 60.0,
                         "controller": "paper", "transition_s": 0.5},
        }

    probe_lock = asyncio.Lock()

    @app.get("/api/device", response_model=DeviceOut, responses=GUARDED, tags=["system"],
             summary="The device: kind, address; its link in a session, whether it answers between sessions")
    async def get_device():
        mgr = manager()
        if mgr.device == "hardware" and mgr.current is None and mgr.probe_due():
            async with probe_lock:  # one status query at a time, off the event loop; reused for 1 s
                if mgr.current is None and mgr.probe_due():
                    await asyncio.to_thread(mgr.probe)
        return mgr.device_out()

    # ------------------------------------------------------------------------- sessions
    @app.post("/api/trajectories/preview", response_model=PreviewOut, responses=GUARDED, tags=["sessions"])
    def preview(req: SessionRequest):
        import numpy as np

        from controller.model.kinematics import ankle_path_m

        mgr = manager()
        _, prm, traj, model, report, _ = mgr.build(req)
        span = min(req.duration_s, traj.period_s)
        n = int(min(2001, max(2, span * 100 + 1)))
        t = np.linspace(0.0, span, n)
        ref = traj.sample_array(t)
        ankle = ankle_path_m(prm.links, ref.hip_rad, ref.knee_rad)
        field = mgr.feasibility_field(report, req.trajectory.kind)
        margin = report.worst_capacity_margin
        return json_safe({
            "time_s": t.tolist(), "hip_ref_rad": ref.hip_rad.tolist(), "knee_ref_rad": ref.knee_rad.tolist(),
            "ankle_x_m": ankle[:, 0].tolist(), "ankle_y_m": ankle[:, 1].tolist(), "period_s": traj.period_s,
            "trajectory": traj.describe(),
            "feasibility": {"ok": report.ok, "message": report.first_message(), "field": field,
                            "limit": report.problems[0].limit if report.problems else None,
                            "worst_capacity_margin": margin},
        })

    @app.post("/api/sessions", response_model=SessionOut, status_code=201, tags=["sessions"],
              responses={**GUARDED, 409: _err("the device is busy with another session"),
                         503: _err("the loop process is not available")})
    def create_session(req: SessionRequest, response: Response):
        out = manager().create(req)
        response.headers["Location"] = out["links"]["self"]
        return out

    @app.get("/api/sessions", response_model=SessionList, responses=GUARDED, tags=["sessions"])
    async def list_sessions(patient_id: Annotated[str | None, Query(pattern=ID_PATTERN, max_length=96)] = None,
                      status: Literal[STATUSES] | None = None,
                      limit: Annotated[int, Query(ge=1, le=200)] = 50,
                      offset: Annotated[int, Query(ge=0, le=10**9)] = 0):
        mgr = manager()
        rows, total = mgr.store.list_sessions(patient_id, status, limit, offset)
        return {"items": [mgr.session_out(r["id"], r, detail=False) for r in rows], "total": total, "limit": limit,
                "offset": offset}

    @app.get("/api/sessions/{session_id}", response_model=SessionOut, responses={**GUARDED, **NOT_FOUND},
             tags=["sessions"])
    async def get_session(session_id: SessionId):
        return manager().session_out(session_id)

    @app.post("/api/sessions/{session_id}/stop", response_model=StopOut, responses={**GUARDED, **NOT_FOUND},
              tags=["sessions"], summary="Soft stop: back to rest (at most 2 s), then vent")
    async def stop_session(session_id: SessionId):
        return manager().soft_stop(session_id)

    @app.post("/api/sessions/{session_id}/adjust", response_model=AdjustOut, tags=["sessions"],
              responses={**GUARDED, **NOT_FOUND, 409: _err("the session is not running, or not in its run phase"),
                         503: _err("the loop could not take the change in time")},
              summary="Live adjustment: amplitude per joint, speed, base force, guidance; checked, then ramped in")
    def adjust_session(session_id: SessionId, req: AdjustRequest):
        # The one shared token has no user name: the accounts work passes the signed-in user here.
        return manager().adjust(session_id, req, user="token")

    @app.get("/api/sessions/{session_id}/events", response_model=SessionEventsOut,
             responses={**GUARDED, **NOT_FOUND}, tags=["sessions"], summary="The session's events.jsonl")
    def session_events(session_id: SessionId):
        return manager().session_events(session_id)

    @app.post("/api/stop", response_model=StopOut, responses=GUARDED, tags=["sessions"],
              summary="Emergency stop: vent every muscle at once, whatever runs")
    async def emergency_stop():
        # async and lock-free: never queued behind the thread pool or a busy route.
        return manager().emergency_stop()

    def _session_file(session_id: str, name: str) -> tuple[Path | None, dict]:
        """The file (None when the session has not written it: pending, a rig's wait for rest,
        or a session stopped before it moved) and the session as clients see it; 404 for no such
        session."""
        mgr = manager()
        try:
            folder = mgr.store.session_dir(session_id)
        except StoreError as error:
            raise ApiError(404, str(error), None, "not_found") from None
        row = mgr.store.get_session(session_id)
        if row is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        if (folder / name).is_file():
            return folder / name, row
        return None, dict(row, status=mgr.session_out(session_id, row, detail=False)["status"])

    def _header_only(session_id: str, status: str) -> Response:
        """A log with no rows yet (or none ever: stopped before it moved): its header alone."""
        from controller.runtime.logs import log_header

        return Response(log_header(phase=True), media_type="text/csv",
                        headers={"Content-Disposition": f'attachment; filename="{session_id}-log.csv"',
                                 "X-Log-State": "pending" if status in UNFINISHED else "empty"})

    @app.get("/api/sessions/{session_id}/log.csv", tags=["sessions"],
             responses={**GUARDED, **NOT_FOUND, 200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                                                      "description": "the log so far: whole lines (before the "
                                                                     "session's first row, its header alone)"}})
    def get_log(session_id: SessionId):
        path, row = _session_file(session_id, "log.csv")
        disposition = {"Content-Disposition": f'attachment; filename="{session_id}-log.csv"'}
        if path is None:  # created, not (yet) moving: the header the log will have, and no rows
            return _header_only(session_id, row["status"])
        handle = open(path, "rb")
        size = os.fstat(handle.fileno()).st_size
        # Whole lines only: cut after the last newline within the size at request time.
        tail_start = max(0, size - CHUNK)
        handle.seek(tail_start)
        tail = handle.read(size - tail_start)
        cut = tail.rfind(b"\n")
        length = tail_start + cut + 1 if cut >= 0 else 0
        if length == 0:  # the loop has opened it and not yet written its header line
            handle.close()
            return _header_only(session_id, manager().session_out(session_id, row, detail=False)["status"])
        handle.seek(0)

        def chunks():
            left = length
            try:
                while left > 0:
                    data = handle.read(min(CHUNK, left))
                    if not data:
                        break
                    left -= len(data)
                    yield data
            finally:
                handle.close()

        return StreamingResponse(chunks(), media_type="text/csv",
                                 headers={"Content-Length": str(length), **disposition})

    @app.get("/api/sessions/{session_id}/meta.json", tags=["sessions"],
             responses={**GUARDED, **NOT_FOUND, 200: {"content": {"application/json": {"schema": {"type": "object"}}},
                                                      "description": "meta.json (docs/formats.md)"}})
    async def get_meta(session_id: SessionId):
        path, row = _session_file(session_id, "meta.json")
        if path is None and row["status"] not in UNFINISHED:
            raise ApiError(404, f"session '{session_id}' ended ({row['status']}) without a meta.json", None,
                           "not_found")
        if path is None:  # the loop writes meta.json when the session starts moving
            return JSONResponse(json_safe({"format": "airgait-session-meta/pending", "session_id": session_id,
                                           "ended": row["status"], "start_time": None,
                                           "created": row.get("created"), "patient_id": row.get("patient_id"),
                                           "detail": "the session has not started moving yet; meta.json is "
                                                     "written when it does"}))

        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise ApiError(404, f"session '{session_id}' has no readable meta.json", None, "not_found") from None
        return JSONResponse(json_safe(data))

    # ------------------------------------------- summaries, ankle paths, progress (the history)
    def _current_id() -> str | None:
        cur = manager().current
        return cur["id"] if cur else None

    @app.get("/api/sessions/{session_id}/summary", response_model=SessionSummary, responses={**GUARDED, **NOT_FOUND},
             tags=["history"], summary="Settings, tracking errors and range of motion reached of one session")
    def session_summary(session_id: SessionId):
        from .progress import summarize

        mgr = manager()
        row = mgr.store.get_session(session_id)
        if row is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        return summarize(mgr.store, row, mgr.params.links, _current_id())

    @app.get("/api/sessions/{session_id}/ankle", response_model=AnklePathsOut, responses={**GUARDED, **NOT_FOUND},
             tags=["history"], summary="Measured and reference ankle paths of a session's log")
    def session_ankle(session_id: SessionId,
                      max_points: Annotated[int, Query(ge=2, le=20000, description="rows returned at most")] = 2000,
                      phase: Annotated[Literal["run", "all"],
                                       Query(description="the run phase, or every row")] = "run"):
        from .progress import LogUnreadable, ankle_paths

        mgr = manager()
        if mgr.store.get_session(session_id) is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        try:
            return ankle_paths(mgr.store.session_dir(session_id), mgr.params.links, max_points, phase)
        except LogUnreadable as error:
            raise ApiError(404, f"session '{session_id}': {error}", None, "not_found") from None

    @app.get("/api/patients/{patient_id}/progress", response_model=ProgressOut, responses={**GUARDED, **NOT_FOUND},
             tags=["history"], summary="A patient's finished sessions over time: tracking error, range of motion "
                                       "reached, assistance settings")
    def patient_progress(patient_id: PatientId):
        from .progress import FINISHED, summarize

        mgr = manager()
        if mgr.store.get_patient(patient_id) is None:
            raise ApiError(404, f"no patient '{patient_id}'", None, "not_found")
        current = _current_id()
        rows = [r for r in mgr.store.patient_sessions(patient_id, FINISHED) if r["id"] != current]
        return {"patient_id": patient_id, "sessions": [summarize(mgr.store, r, mgr.params.links, current)
                                                       for r in rows]}

    # ------------------------------------------------------------------------ recordings
    @app.post("/api/recordings", response_model=RecordingOut, status_code=201, tags=["recordings"],
              responses={**GUARDED, 413: _err("recording larger than the limit")},
              openapi_extra={"requestBody": {"required": True, "content": {"text/csv": {"schema": {
                  "type": "string", "description": "time_s and hip/knee_flexion_deg (or _rad) columns"}}}}})
    async def upload_recording(request: Request,
                               name: Annotated[str, Query(pattern=ID_PATTERN, max_length=96)] = "recording"):
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > MAX_RECORDING_BYTES:
            raise ApiError(413, f"recording: {declared} bytes is over the limit of {MAX_RECORDING_BYTES}", None,
                           "too_large")
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_RECORDING_BYTES:
                raise ApiError(413, f"recording: over the limit of {MAX_RECORDING_BYTES} bytes", None, "too_large")
        return await asyncio.to_thread(_store_recording, bytes(body), name)

    def _store_recording(body: bytes, name: str) -> dict:
        from controller.control.recorded import RecordedTrajectory, parse_recording
        from controller.control.trajectories import TrajectoryError

        try:
            text = body.decode("utf-8-sig")
        except UnicodeDecodeError as error:
            raise ApiError(422, f"body: recording {name} is not UTF-8 text ({error.reason})", "body") from None
        try:
            rec = parse_recording(csv.reader(io.StringIO(text, newline="")), name)
            traj = RecordedTrajectory.from_recording(rec)
        except (TrajectoryError, csv.Error, ValueError) as error:
            raise ApiError(422, f"body: {error}", "body") from None
        recording_id = f"rec-{secrets.token_hex(6)}"
        info = {"id": recording_id, "name": name, "created": now_iso(), "samples": rec.n_samples,
                "duration_s": rec.duration_s, "period_s": traj.period_s, "bytes": len(body)}
        manager().store.put_recording(recording_id, text, info)
        return info

    @app.get("/api/recordings", response_model=list[RecordingOut], responses=GUARDED, tags=["recordings"])
    async def list_recordings():
        return manager().store.list_recordings()

    # -------------------------------------------------------------------------- patients
    @app.get("/api/patients", response_model=list[PatientOut], responses=GUARDED, tags=["patients"])
    async def list_patients():
        return manager().store.list_patients()

    @app.post("/api/patients", response_model=PatientOut, status_code=201, tags=["patients"],
              responses={**GUARDED, 409: _err("a patient with this id exists")})
    def create_patient(body: PatientCreate):
        mgr = manager()
        if mgr.store.get_patient(body.id) is not None:
            raise ApiError(409, f"patient '{body.id}' exists; change it with PATCH /api/patients/{body.id}", None,
                           "exists")
        mgr.check_settings(body.settings)
        data = {**body.model_dump(mode="json"), "created": now_iso(), "updated": None}
        mgr.store.put_patient(data)
        return data

    @app.get("/api/patients/{patient_id}", response_model=PatientOut, responses={**GUARDED, **NOT_FOUND},
             tags=["patients"])
    async def get_patient(patient_id: PatientId):
        data = manager().store.get_patient(patient_id)
        if data is None:
            raise ApiError(404, f"no patient '{patient_id}'", None, "not_found")
        return data

    @app.patch("/api/patients/{patient_id}", response_model=PatientOut, responses={**GUARDED, **NOT_FOUND},
               tags=["patients"])
    def patch_patient(patient_id: PatientId, body: PatientPatch):
        mgr = manager()
        data = mgr.store.get_patient(patient_id)
        if data is None:
            raise ApiError(404, f"no patient '{patient_id}'", None, "not_found")
        changes = body.model_dump(mode="json", exclude_unset=True)
        if "settings" in changes:
            settings = PatientSettings.model_validate({**data.get("settings", {}), **(changes["settings"] or {})})
            mgr.check_settings(settings)
            changes["settings"] = settings.model_dump(mode="json")
        data = {**data, **{k: v for k, v in changes.items() if v is not None}, "updated": now_iso()}
        mgr.store.put_patient(data)
        return data

    # --------------------------------------------------------------------------- live
    @app.websocket("/api/live")
    async def live(ws: WebSocket):
        await ws.accept()
        mgr = manager()
        last_seq = None
        last_idle = 0.0
        loop = asyncio.get_running_loop()
        period = 1.0 / LIVE_RATE_HZ
        next_at = loop.time()
        try:
            while True:
                rec = mgr.live()
                cur = mgr.current
                running = cur is not None and rec is not None and rec["session_id"] == cur["id"]
                if running and rec["seq"] != last_seq:
                    last_seq = rec["seq"]
                    await ws.send_text(_encoded(rec, mgr.shown_status(cur, rec)))
                elif not running and loop.time() - last_idle >= 1.0 / IDLE_RATE_HZ:
                    last_idle = loop.time()
                    await ws.send_json(_live_message(rec, "idle", cur["status"] if cur else "idle"))
                # A fixed schedule (not a pause after each send): the rate holds under load; a
                # client that fell behind skips to now and gets the newest state, never a backlog.
                next_at = max(next_at + period, loop.time())
                await asyncio.sleep(next_at - loop.time())
        except (WebSocketDisconnect, RuntimeError, OSError):
            return

    # ------------------------------------------------------------------------ 3D view
    register_viewer_routes(app, holder, GUARDED, NOT_FOUND, _err)

    def custom_openapi():
        if app.openapi_schema:
            return app.openapi_schema
        from fastapi.openapi.utils import get_openapi

        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        schema.setdefault("components", {}).setdefault("schemas", {})["LiveMessage"] = \
            LiveMessage.model_json_schema(ref_template="#/components/schemas/{model}")
        schema["x-websockets"] = {"/api/live": {"message": {"$ref": "#/components/schemas/LiveMessage"},
                                                "rate_hz": LIVE_RATE_HZ},
                                  "/viewer/ws": {"description": "viser's websocket, relayed (binary msgpack, "
                                                                "subprotocol viser-v<version>)"}}
        app.openapi_schema = schema
        return schema

    app.openapi = custom_openapi
    from .diagnosis import router as diagnosis_router

    app.include_router(diagnosis_router({"guarded": GUARDED, "not_found": NOT_FOUND, "err": _err}))
    # The page's code (no data in it: every datum comes from /api, behind the token).
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    app.add_middleware(Guard, token=token, hosts=frozenset(hosts), port=port)
    return app


_ENCODED: dict = {"key": None, "text": ""}


def _encoded(rec: dict, status: str) -> str:
    """The state message as JSON text, encoded once per loop state for every client."""
    key = (rec["seq"], rec["session_no"], status)
    if _ENCODED["key"] != key:
        _ENCODED["text"] = json.dumps(_live_message(rec, "state", status), allow_nan=False)
        _ENCODED["key"] = key
    return _ENCODED["text"]


def _live_message(rec: dict | None, kind: str, status: str) -> dict:
    from controller.model.facts import MUSCLE_NAMES

    if rec is None:
        rec = {}
    return json_safe({
        "type": kind, "session_id": rec.get("session_id") if kind == "state" else None, "status": status,
        "phase": rec.get("phase") if kind == "state" else None, "seq": int(rec.get("seq", 0)),
        "time_s": rec.get("time_s", 0.0), "hip_ref_rad": rec.get("hip_ref_rad", 0.0),
        "knee_ref_rad": rec.get("knee_ref_rad", 0.0), "hip_rad": rec.get("hip_rad", 0.0),
        "knee_rad": rec.get("knee_rad", 0.0),
        "pressure_mpa": [rec.get(f"p_{m}_mpa", 0.0) for m in MUSCLE_NAMES],
        "lateness_s": rec.get("lateness_s", 0.0), "periods": int(rec.get("periods", 0)),
        "link": rec.get("link"),
    })
