"""The diagnosis behind the dashboard: a finished session's log against its model, and the
patient's model extended by what it finds.

    POST /api/sessions/{id}/diagnosis      start (202; 200 with the result when it is there)
    GET  /api/sessions/{id}/diagnosis      running / done (the verdict, findings, gains) / failed
    GET  /api/sessions/{id}/diagnosis.json the file (docs/formats.md, as ``airgait diagnose --json``)
    POST /api/patients/{id}/model          adopt a session's extended model as the patient's

The diagnosis (controller/analysis/diagnosis) takes 1-2 s of CPU for a minute of log. It runs in
a process of its own at a lower priority (``nice`` 10), one at a time, so that neither the
server's event loop (an emergency stop is a request like any other) nor the control loop (its
own process, ahead of both) waits on it. The baseline is the model the session ran on (meta.json
``model.parameters``), so a patient whose model was extended once is diagnosed against that.
The result is the session folder's ``diagnosis.json``, written atomically; the server keeps no
other state, so a restart loses nothing but a diagnosis in progress (start it again).
"""

from __future__ import annotations

import asyncio
import json
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Path as PathParam, Request
from fastapi.responses import FileResponse, JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from .models import PatientOut, PatientSettings
from .store import ID_PATTERN, json_safe, now_iso

DIAGNOSIS_FILE = "diagnosis.json"
RUNNING_STATUSES = ("pending", "approaching", "running", "retreating")


# ------------------------------------------------------------------------------ the worker
def diagnose_folder(folder: str, parameters: dict | None) -> dict:
    """In the diagnosis process: diagnose ``folder``'s log against ``parameters`` (meta.json's
    ``model.parameters``; None: the built-in orthosis), write diagnosis.json, return it (or
    ``{"error": one line}`` for a log or model it cannot use)."""
    try:
        os.nice(10)
    except OSError:
        pass
    from controller.analysis.diagnosis import DiagnosisError, check_session_log, diagnose
    from controller.analysis.diagnosis.report import diagnosis_json
    from controller.model.params import ParameterError, default_params, params_from_dict
    from controller.runtime.logs import LogError, read_log

    path = Path(folder)
    try:
        params = params_from_dict(parameters, "the session's model (meta.json)") if parameters else default_params()
        log = read_log(path)
        data = check_session_log(log)
        diag = diagnose(data, params)
    except (DiagnosisError, LogError, ParameterError) as error:
        return {"error": str(error)}
    text = diagnosis_json(diag, f"{path.name}/log.csv")
    tmp = path / (DIAGNOSIS_FILE + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path / DIAGNOSIS_FILE)
    return json.loads(text)


class DiagnosisRunner:
    """One diagnosis process (spawned on first use), one job at a time, states by session."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()
        self.jobs: dict[str, dict] = {}  # session id -> {"state", "started", "error"}

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            import multiprocessing

            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
        return self._pool

    def submit(self, session_id: str, folder: Path, parameters: dict | None) -> dict:
        with self._lock:
            job = self.jobs.get(session_id)
            if job is not None and job["state"] == "running":
                return job
            job = {"state": "running", "started": now_iso(), "error": None}
            self.jobs[session_id] = job
            future = self._executor().submit(diagnose_folder, str(folder), parameters)

        def done(f: Future) -> None:
            try:
                result = f.result()
            except Exception as error:  # the process died (memory, a kill): say so, once
                job.update(state="failed", error=f"the diagnosis process failed: {type(error).__name__}: {error}")
                with self._lock:
                    self._pool = None  # a broken pool is replaced on the next job
                return
            if "error" in result:
                job.update(state="failed", error=result["error"])
            else:
                job.update(state="done")

        future.add_done_callback(done)
        return job

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


# ------------------------------------------------------------------------------ the models
class FindingOut(BaseModel):
    cause: str
    where: str
    estimate: dict[str, float]
    gain_percent: float = Field(description="held-out RMSE gain of this finding")
    effect: str = Field(description="the --effects form: cause:where=value")


class DiagnosisOut(BaseModel):
    session_id: str
    state: Literal["running", "done", "failed"]
    error: str | None = None
    verdict: str | None = Field(default=None, description="no_discrepancy | explained | partly_explained | unexplained")
    summary: str | None = None
    findings: list[FindingOut] = []
    rmse_nominal_rad: dict[str, float | None] | None = None
    rmse_extended_rad: dict[str, float | None] | None = None
    noise_rad: dict[str, float | None] | None = None
    notes: list[str] = []
    links: dict[str, str]


class AdoptModel(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    session_id: str = Field(pattern=ID_PATTERN, max_length=96,
                            description="a diagnosed session of this patient whose extended model to adopt")


def _finding(item: dict) -> dict:
    value = next(iter(item["estimate"].values()))  # one estimate per finding (its cause's key)
    return {**item, "effect": f"{item['cause']}:{item['where']}={value:g}"}


def _out(session_id: str, job: dict | None, data: dict | None) -> dict:
    base = f"/api/sessions/{session_id}"
    links = {"self": f"{base}/diagnosis", "json": f"{base}/{DIAGNOSIS_FILE}"}
    if data is not None and (job is None or job["state"] != "running"):
        return json_safe({
            "session_id": session_id, "state": "done", "verdict": data.get("verdict"),
            "summary": data.get("summary"), "findings": [_finding(f) for f in data.get("findings") or []],
            "rmse_nominal_rad": data.get("rmse_nominal_rad"), "rmse_extended_rad": data.get("rmse_extended_rad"),
            "noise_rad": data.get("noise_rad"), "notes": data.get("notes") or [], "links": links,
        })
    assert job is not None
    return {"session_id": session_id, "state": job["state"], "error": job["error"], "links": links}


# ------------------------------------------------------------------------------ the routes
SessionId = Annotated[str, PathParam(pattern=ID_PATTERN, max_length=96, description="a session id")]
PatientId = Annotated[str, PathParam(pattern=ID_PATTERN, max_length=96, description="a patient id")]


def router(errors: dict) -> APIRouter:
    """The routes; ``errors``: the app's documented error responses (GUARDED, NOT_FOUND)."""
    from .manager import ApiError

    api = APIRouter(tags=["diagnosis"])
    guarded, not_found = errors["guarded"], errors["not_found"]

    def context(request: Request, session_id: str) -> tuple[Any, DiagnosisRunner, Path, dict]:
        mgr = request.app.state.manager
        runner = getattr(request.app.state, "diagnosis", None)
        if runner is None:
            runner = request.app.state.diagnosis = DiagnosisRunner()
        row = mgr.store.get_session(session_id)
        if row is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        return mgr, runner, mgr.store.session_dir(session_id), row

    def read_result(folder: Path) -> dict | None:
        try:
            data = json.loads((folder / DIAGNOSIS_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return data if isinstance(data, dict) else None

    @api.post("/api/sessions/{session_id}/diagnosis", response_model=DiagnosisOut, status_code=202,
              responses={**guarded, **not_found, 200: {"model": DiagnosisOut, "description": "already diagnosed"},
                         409: errors["err"]("the session is still running, or has no log")},
              summary="Diagnose a finished session: what the simulation gets wrong on its log, and why")
    async def start(request: Request, session_id: SessionId, again: bool = False):
        mgr, runner, folder, row = context(request, session_id)
        cur = mgr.current
        if (cur is not None and cur["id"] == session_id) or row["status"] in RUNNING_STATUSES:
            raise ApiError(409, f"session '{session_id}' is still running; diagnose it when it has ended", None,
                           "busy")
        if not (folder / "log.csv").is_file():
            raise ApiError(409, f"session '{session_id}' has no log to diagnose", None, "no_log")
        job = runner.jobs.get(session_id)
        data = read_result(folder)
        if data is not None and not again and (job is None or job["state"] != "running"):
            return JSONResponse(_out(session_id, None, data), status_code=200)
        meta = await asyncio.to_thread(lambda: json.loads((folder / "meta.json").read_text(encoding="utf-8"))
                                       if (folder / "meta.json").is_file() else {})
        parameters = (meta.get("model") or {}).get("parameters") if isinstance(meta, dict) else None
        job = runner.submit(session_id, folder, parameters if isinstance(parameters, dict) else None)
        return JSONResponse(_out(session_id, job, None), status_code=202)

    @api.get("/api/sessions/{session_id}/diagnosis", response_model=DiagnosisOut,
             responses={**guarded, **not_found})
    async def get(request: Request, session_id: SessionId):
        _, runner, folder, _ = context(request, session_id)
        job = runner.jobs.get(session_id)
        data = None if job is not None and job["state"] == "running" else read_result(folder)
        if data is None and job is None:
            raise ApiError(404, f"session '{session_id}' has not been diagnosed (POST to this address starts it)",
                           None, "not_found")
        if data is None and job is not None and job["state"] == "done":
            job = {**job, "state": "failed", "error": "the diagnosis left no readable diagnosis.json"}
        return _out(session_id, job, data)

    @api.get(f"/api/sessions/{{session_id}}/{DIAGNOSIS_FILE}", responses={
        **guarded, **not_found, 200: {"content": {"application/json": {"schema": {"type": "object"}}},
                                      "description": "diagnosis.json (docs/formats.md)"}})
    async def download(request: Request, session_id: SessionId):
        _, _, folder, _ = context(request, session_id)
        if not (folder / DIAGNOSIS_FILE).is_file():
            raise ApiError(404, f"session '{session_id}' has no diagnosis.json", None, "not_found")
        return FileResponse(folder / DIAGNOSIS_FILE, media_type="application/json",
                            filename=f"{session_id}-diagnosis.json")

    @api.post("/api/patients/{patient_id}/model", response_model=PatientOut, responses={**guarded, **not_found,
                                                            409: errors["err"]("nothing to adopt")},
              summary="Make a diagnosed session's extended model the patient's model (settings.params_file)")
    def adopt(request: Request, patient_id: PatientId, body: Annotated[AdoptModel, Body()]):
        from controller.analysis.diagnosis.extend import extended_params, params_to_toml
        from controller.model.params import ParameterError, default_params, params_from_dict
        from controller.sim.effects import EffectError, make_effect

        mgr = request.app.state.manager
        patient = mgr.store.get_patient(patient_id)
        if patient is None:
            raise ApiError(404, f"no patient '{patient_id}'", None, "not_found")
        sid = body.session_id
        row = mgr.store.get_session(sid)
        if row is None:
            raise ApiError(404, f"no session '{sid}'", "session_id", "not_found")
        if row.get("patient_id") != patient_id:
            raise ApiError(409, f"session_id: session '{sid}' is not patient '{patient_id}'s", "session_id",
                           "not_theirs")
        folder = mgr.store.session_dir(sid)
        data = read_result(folder)
        if data is None:
            raise ApiError(409, f"session_id: session '{sid}' has not been diagnosed yet", "session_id",
                           "not_diagnosed")
        findings = data.get("findings") or []
        if not findings:
            raise ApiError(409, f"session_id: the diagnosis of '{sid}' found nothing to add to the model "
                                f"(verdict: {data.get('verdict')})", "session_id", "nothing_found")
        meta = json.loads((folder / "meta.json").read_text(encoding="utf-8")) if (folder / "meta.json").is_file() \
            else {}
        try:
            parameters = (meta.get("model") or {}).get("parameters")
            base = params_from_dict(parameters, "the session's model") if parameters else default_params()
            effects = [make_effect(f["cause"], f["where"], float(next(iter(f["estimate"].values()))))
                       for f in findings]
            extended = extended_params(base, effects)
        except (ParameterError, EffectError, KeyError, StopIteration, TypeError, ValueError) as error:
            raise ApiError(409, f"session_id: the diagnosis of '{sid}' cannot extend its model: {error}",
                           "session_id", "cannot_extend") from None
        name = f"model-{sid}.toml"[:96]
        path = mgr.store.params_path(name)
        found = ", ".join(_finding(f)["effect"] for f in findings)
        header = (f"The model of patient {patient_id}, extended by the diagnosis of session {sid} ({now_iso()}).\n"
                  f"Verdict: {data.get('verdict')}; found: {found}.")
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(params_to_toml(extended, header), encoding="utf-8")
        os.replace(tmp, path)
        settings = PatientSettings.model_validate({**(patient.get("settings") or {}), "params_file": name})
        mgr.check_settings(settings)
        patient = {**patient, "settings": settings.model_dump(mode="json"), "updated": now_iso()}
        mgr.store.put_patient(patient)
        return PatientOut.model_validate(patient)

    return api
