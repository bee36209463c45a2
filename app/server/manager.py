"""The session manager: requests become validated sessions on the loop process, one at a time."""

from __future__ import annotations

import datetime as _dt
import math
import secrets
import threading
import time
from typing import Any

from controller.model.facts import DEFAULT_FREQUENCY_HZ, HANGING_POSTURE_RAD, JOINT_NAMES
from controller.model.params import OrthosisParams, ParameterError

from .models import AdjustRequest, PatientSettings, SessionRequest
from .store import Store, StoreError, json_safe, now_iso, read_meta, write_server_file


class ApiError(Exception):
    """An error for the client: status, the field it concerns (a dotted path) and one line."""

    def __init__(self, status: int, message: str, field: str | None = None, kind: str = "value_error") -> None:
        super().__init__(message)
        self.status, self.message, self.field, self.kind = status, message, field, kind


def _trajectory_field(message: str, kind: str) -> str:
    """The request field a trajectory's refusal names (its message starts with the parameter)."""
    name = message.split(" ", 1)[0]
    if name in ("frequency_hz", "transition_s", "period_s", "hip_mean_rad", "hip_amplitude_rad", "knee_mean_rad",
                "knee_amplitude_rad"):
        return f"trajectory.{name}"
    return "trajectory.recording_id" if kind == "recorded" else "trajectory"


def _field_loc(field: str | None) -> list:
    return ["body", *field.split(".")] if field else ["body"]


class SessionManager:
    def __init__(self, store: Store, params: OrthosisParams, params_file: str | None, device: str = "simulator",
                 eager_loop: bool = False, device_options: dict | None = None) -> None:
        self.store = store
        self.params = params
        self.params_file = params_file
        self.device = device
        self.device_options = dict(device_options or {})  # hardware: address, device parameter file
        self.device_address: str | None = None
        if device == "hardware":
            from controller.devices.device_params import load_device_params, parse_address

            address = self.device_options.get("address") or load_device_params(
                self.device_options.get("device_params")).link.address
            host, port = parse_address(address)
            self.device_address = f"{host}:{port}"
        self._probe: tuple[float, dict] | None = None  # (monotonic, probe_device's answer)
        self.eager_loop = eager_loop
        self._lock = threading.RLock()
        self._loop = None
        self._session_no = 0
        self._ids: dict[int, str] = {}
        self.current: dict | None = None
        self._closing = False
        self._done = threading.Condition(self._lock)
        self._adjust_lock = threading.Lock()  # one live adjustment at a time (the loop has one request slot)
        self._request_no = 0
        self._checker = None

    # ------------------------------------------------------------------------- lifecycle
    @property
    def loop(self):
        if self._loop is None:
            from controller.runtime.worker import LoopProcess

            self._loop = LoopProcess(self._on_message)
        return self._loop

    def start(self) -> None:
        self.store.mark_unfinished_interrupted()
        if self.eager_loop:
            self.loop.start()
            self.checker.start()  # the live adjustments' check process, ready before any session

    def close(self, wait_s: float = 5.0) -> None:
        with self._lock:
            self._closing = True
            running = self.current is not None
            if running and self._loop is not None:
                self._loop.emergency_stop()
                deadline = time.monotonic() + wait_s
                while self.current is not None and time.monotonic() < deadline:
                    self._done.wait(0.1)
        if self._loop is not None:
            self._loop.close()
            self._loop = None
        if self._checker is not None:
            self._checker.close()
        with self._lock:
            if self.current is not None:
                self._finish(self.current["session_no"], "interrupted", "the server stopped during the session")

    # ---------------------------------------------------------------------- from the loop
    def _on_message(self, message: tuple) -> None:
        with self._lock:
            kind = message[0]
            cur = self.current
            if kind == "exited":
                if cur is not None:
                    self._finish(cur["session_no"], "aborted", "the loop process exited during the session")
                return
            session_no = message[1]
            if cur is None or cur["session_no"] != session_no:
                return
            if kind == "started":
                if cur["status"] == "pending":
                    cur["status"] = "running"
                    self.store.update_session(cur["id"], status="running")
            elif kind == "finished":
                info = message[2]
                cur["vented_monotonic_s"] = info.get("vented_monotonic_s")
                self._finish(session_no, info["ended"], info["reason"])
            elif kind == "failed":
                self._finish(session_no, "aborted", message[2])

    def _finish(self, session_no: int, status: str, reason: str | None) -> None:
        cur = self.current
        if cur is None or cur["session_no"] != session_no:
            return
        if self._closing and status == "stopped":
            reason = "the server shut down (SIGINT/SIGTERM) during the session: stopped and vented"
        self.store.update_session(cur["id"], status=status, reason=reason, ended_at=now_iso())
        requested, vented = cur.get("stop_requested_monotonic_s"), cur.get("vented_monotonic_s")
        folder = self.store.session_dir(cur["id"])
        meta = read_meta(folder)
        if meta is not None and (self._closing or (requested and vented) or meta.get("ended") == "running"):
            from controller.runtime.logs import write_meta

            if requested and vented:
                meta["stop"] = dict(meta.get("stop") or {}, requested_monotonic_s=requested,
                                    stop_to_vent_s=vented - requested)
            if meta.get("ended") == "running":  # the loop process died before it could say
                meta["ended"] = status
            if meta.get("ended") == status:
                meta["reason"] = reason
            write_meta(folder / "meta.json", meta)
        self.last = dict(cur, status=status, reason=reason)
        self.current = None
        self._done.notify_all()

    # ----------------------------------------------------------------------- validation
    def patient(self, patient_id: str | None) -> dict | None:
        if patient_id is None:
            return None
        data = self.store.get_patient(patient_id)
        if data is None:
            raise ApiError(422, f"patient_id: no patient '{patient_id}' (create it with POST /api/patients)",
                           "patient_id")
        return data

    def base_params(self, settings: PatientSettings | None) -> tuple[OrthosisParams, str | None]:
        if settings is None or settings.params_file is None:
            return self.params, self.params_file
        from controller.runtime.files import load_params

        try:
            path = self.store.params_path(settings.params_file)
            return load_params(path), str(path)
        except (StoreError, ParameterError) as error:
            raise ApiError(422, f"settings.params_file: {error}", "settings.params_file") from None

    def check_settings(self, settings: PatientSettings) -> None:
        """A patient's settings: parameters file readable, ranges of motion inside the orthosis's, the default
        swing (mean +/- amplitude) inside the patient's range."""
        params, _ = self.base_params(settings)
        for joint, (lo, hi) in zip(JOINT_NAMES, params.joints.rom_rad):
            rom = getattr(settings, f"{joint}_rom_rad")
            if rom is None:
                continue
            if not rom[0] < rom[1]:
                raise ApiError(422, f"settings.{joint}_rom_rad: lower limit {rom[0]} is not below the upper "
                                    f"limit {rom[1]}", f"settings.{joint}_rom_rad")
            if rom[0] < lo - 1e-12 or rom[1] > hi + 1e-12:
                raise ApiError(422, f"settings.{joint}_rom_rad: [{rom[0]}, {rom[1]}] rad reaches beyond the "
                                    f"orthosis's range of motion [{lo}, {hi}] rad (a patient's may only be narrower)",
                               f"settings.{joint}_rom_rad")
            rest = HANGING_POSTURE_RAD[JOINT_NAMES.index(joint)]
            if not rom[0] - 1e-9 <= rest <= rom[1] + 1e-9:
                raise ApiError(422, f"settings.{joint}_rom_rad: [{rom[0]}, {rom[1]}] rad leaves out the rest posture "
                                    f"({joint} {rest:.4f} rad), where every session starts and ends",
                               f"settings.{joint}_rom_rad")
        # The patient's default sine/square swing stays inside their range of motion.
        for joint, (lo, hi) in zip(JOINT_NAMES, params.joints.rom_rad):
            rom = getattr(settings, f"{joint}_rom_rad") or (lo, hi)
            mean, amp = getattr(settings, f"{joint}_mean_rad"), getattr(settings, f"{joint}_amplitude_rad")
            if mean is None:
                continue
            amp = amp or 0.0
            if mean - amp < rom[0] - 1e-12 or mean + amp > rom[1] + 1e-12:
                field = f"settings.{joint}_amplitude_rad" if amp and rom[0] <= mean <= rom[1] \
                    else f"settings.{joint}_mean_rad"
                raise ApiError(422, f"{field}: the default swing {mean:.3f} +/- {amp:.3f} rad leaves the patient's "
                                    f"range of motion [{rom[0]:.3f}, {rom[1]:.3f}] rad", field)

    def narrowed_params(self, patient: dict | None) -> tuple[OrthosisParams, str | None, PatientSettings | None]:
        settings = PatientSettings.model_validate(patient["settings"]) if patient else None
        params, params_file = self.base_params(settings)
        if settings is not None:
            self.check_settings(settings)
            update = {f"{j}_rom_rad": tuple(getattr(settings, f"{j}_rom_rad")) for j in JOINT_NAMES
                      if getattr(settings, f"{j}_rom_rad") is not None}
            if update:
                params = params.model_copy(update={"joints": params.joints.model_copy(update=update)})
        return params, params_file, settings

    def build(self, req: SessionRequest, session_id: str | None = None):
        """SessionConfig, parameters, trajectory, model and the feasibility report; ApiError if refused."""
        from controller.control.controllers import make_controller
        from controller.control.feasibility import check_trajectory
        from controller.control.trajectories import TrajectoryError
        from controller.model.orthosis import OrthosisModel
        from controller.runtime.session import SessionConfig, TrajectorySpec

        if req.device != self.device:
            raise ApiError(422, f"device: '{req.device}' is not available on this server (it runs the {self.device})",
                           "device")
        patient = self.patient(req.patient_id)
        params, params_file, settings = self.narrowed_params(patient)
        t = req.trajectory
        file = None
        if t.kind == "recorded" and t.recording_id is not None:
            if self.store.get_recording(t.recording_id) is None:
                raise ApiError(422, f"trajectory.recording_id: no recording '{t.recording_id}' "
                                    "(upload it with POST /api/recordings)", "trajectory.recording_id")
            file = str(self.store.recording_path(t.recording_id))
        controller = req.controller or (settings.controller if settings else None) or "paper"
        base_force = req.base_force_n if req.base_force_n is not None else (settings.base_force_n if settings else None)
        spec = TrajectorySpec(
            kind=t.kind,
            frequency_hz=(t.frequency_hz or DEFAULT_FREQUENCY_HZ) if t.kind != "recorded" else None,
            hip_mean_rad=t.hip_mean_rad, hip_amplitude_rad=t.hip_amplitude_rad,
            knee_mean_rad=t.knee_mean_rad, knee_amplitude_rad=t.knee_amplitude_rad,
            transition_s=t.transition_s, file=file, period_s=t.period_s)
        config = SessionConfig(trajectory=spec, controller=controller, lag_compensation=req.lag_compensation,
                               base_force_n=base_force, duration_s=req.duration_s, params_file=params_file,
                               name=session_id, device=self.device)
        try:
            trajectory = spec.build()
        except (TrajectoryError, ValueError, ArithmeticError) as error:
            field = _trajectory_field(str(error), t.kind)
            raise ApiError(422, f"{field}: {error}", field) from None
        model = OrthosisModel.from_params(params)
        rate = params.control.rate_hz
        try:
            ctrl = make_controller(controller, model, trajectory, base_force, req.lag_compensation, rate)
            report = check_trajectory(trajectory, model, req.duration_s, rate, ctrl)
        except (TrajectoryError, ValueError) as error:
            raise ApiError(422, f"trajectory: {error}", "trajectory") from None
        except ArithmeticError as error:
            # The request's numbers passed every bound and still overflowed a computation: refused
            # (a 422 naming the request's trajectory), never a 500. Tests fuzz for such numbers.
            raise ApiError(422, f"trajectory: these numbers cannot be checked ({type(error).__name__}: {error})",
                           "trajectory") from None
        return config, params, trajectory, model, report, patient

    @staticmethod
    def feasibility_field(report, kind: str) -> str | None:
        if report.ok:
            return None
        problem = report.problems[0]
        if problem.limit == "range_of_motion":
            return f"trajectory.{problem.joint}_amplitude_rad" if problem.joint in JOINT_NAMES else "trajectory"
        if problem.limit == "muscle_capacity":
            return "trajectory.period_s" if kind == "recorded" else "trajectory.frequency_hz"
        return "controller"

    def refuse_infeasible(self, report, req: SessionRequest, patient: dict | None) -> None:
        if report.ok:
            return
        field = self.feasibility_field(report, req.trajectory.kind)
        message = report.first_message()
        if patient is not None and report.problems[0].limit == "range_of_motion":
            message += f" (the range of motion of patient {patient['id']}, narrower than the orthosis's)"
        raise ApiError(422, f"{field}: the orthosis cannot follow this trajectory: {message}", field, "feasibility")

    # ---------------------------------------------------------------------- operations
    def busy(self) -> bool:
        return self.current is not None

    def create(self, req: SessionRequest) -> dict:
        if self.busy():
            raise ApiError(409, f"the device is busy with session {self.current['id']}; stop it first", None, "busy")
        start = _dt.datetime.now(_dt.timezone.utc)
        kind = req.trajectory.kind
        session_id = f"{start:%Y%m%dT%H%M%S}Z-{kind}-{secrets.token_hex(3)}"
        checked_at = time.monotonic()
        config, params, trajectory, model, report, patient = self.build(req, session_id)
        self.refuse_infeasible(report, req, patient)
        adjust = self._adjust_context(session_id, config, params, trajectory, model, patient,
                                      time.monotonic() - checked_at)
        folder = self.store.session_dir(session_id)
        with self._lock:
            if self.current is not None:
                raise ApiError(409, f"the device is busy with session {self.current['id']}; stop it first", None,
                               "busy")
            self._session_no += 1
            no = self._session_no
            row = {"id": session_id, "patient_id": req.patient_id, "status": "pending", "reason": None,
                   "created": start.isoformat(), "ended_at": None, "trajectory_kind": kind,
                   "controller": config.controller, "notes": req.notes}
            write_server_file(folder, {"format": "airgait-server-session/1", "patient_id": req.patient_id,
                                       "notes": req.notes, "request": req.model_dump(mode="json")})
            self.store.add_session(row)
            self.current = {"id": session_id, "session_no": no, "status": "pending", "adjust": adjust}
            self._ids[no] = session_id
            job = {"session_no": no, "config": config.model_dump(mode="json"),
                   "params": params.model_dump(mode="json"), "out_dir": str(self.store.root),
                   "device_options": self.device_options}
            try:
                self.loop.submit(job)
            except Exception as error:
                self._finish(no, "aborted", f"the loop process could not take the session: {error}")
                raise ApiError(503, "the loop process is not available; try again", None, "unavailable") from None
        return self.session_out(session_id)

    # ---------------------------------------------------------------- live adjustment
    ADJUST_MARGIN_S = 0.012  # beyond the check: the live record's age, the loop's pick-up (a period each)
    ADJUST_TRIES = 3

    @property
    def checker(self):
        """The live adjustments' check process (app/server/checker.py), started with the first session."""
        if self._checker is None:
            from .checker import AdjustChecker

            self._checker = AdjustChecker()
        return self._checker

    def _adjust_context(self, session_id: str, config, params, trajectory, model, patient, check_s: float) -> dict:
        """What a running session's adjustments need: the server's mirror of the loop's
        AdjustableTrajectory, and the session as data for the check process (prepared now, while
        the session starts)."""
        from controller.control.adjust import AdjustableTrajectory, guidance_of
        from controller.control.controllers import make_controller
        from controller.control.feasibility import SETTLE_S

        rate = config.rate_hz or params.control.rate_hz
        first = make_controller(config.controller, model, trajectory, config.base_force_n, config.lag_compensation,
                                rate)
        orthosis = None  # the orthosis's own range, when the patient's is narrower (a refusal says which)
        if patient is not None:
            own, _ = self.base_params(PatientSettings.model_validate(patient["settings"]))
            if own.joints.rom_rad != params.joints.rom_rad:
                orthosis = own.model_dump(mode="json")
        setup = {"config": config.model_dump(mode="json"), "params": params.model_dump(mode="json"),
                 "orthosis": orthosis}
        if self._checker is not None:  # started with the server (airgait serve); else at the first adjustment
            self._checker.prepare(session_id, setup)
        return {"adjustable": AdjustableTrajectory(trajectory, first.base_force_n, guidance_of(first) is not None),
                "guidance": guidance_of(first), "setup": setup, "patient": patient, "check_rates": [],
                # the session's own check simulated about a period and the settling time
                "first_check_rate": check_s / (trajectory.period_s + SETTLE_S), "approach_s": None, "events": []}

    def _approach_s(self, cur: dict) -> float | None:
        ctx = cur["adjust"]
        if ctx["approach_s"] is None:
            meta = read_meta(self.store.session_dir(cur["id"]))
            plan = (meta or {}).get("plan") or {}
            if isinstance(plan.get("approach_s"), (int, float)):
                ctx["approach_s"] = float(plan["approach_s"])
        return ctx["approach_s"]

    def settings_out(self, ctx: dict) -> dict:
        from controller.control.adjust import RAMP_S

        return {**ctx["adjustable"].settings.as_dict(), "guidance": ctx["guidance"], "ramp_s": RAMP_S}

    def adjust(self, session_id: str, req: AdjustRequest, user: str) -> dict:
        """Change a running session's settings (AdjustRequest) for ``user``: checked as a new session
        would be, over the rest of the session from a ramp that begins a little ahead of the loop
        (the check's duration ahead), handed to the loop (shared memory; it never waits), answered
        with the session time the loop began the ramp. Every accepted field is recorded in the
        session's events.jsonl. ApiError: 404 (no such session), 409 (not running, not in its run
        phase, ended meanwhile), 422 (the field and why; nothing changes), 503 (the loop could not
        take it in time)."""
        from controller.control.adjust import FIELD_UNITS, RAMP_S, AdjustmentRefused
        from controller.control.feasibility import SETTLE_S

        arrived = time.monotonic()
        with self._adjust_lock:
            cur = self.current
            if cur is None or cur["id"] != session_id:
                row = self.store.get_session(session_id)
                if row is None:
                    raise ApiError(404, f"no session '{session_id}'", None, "not_found")
                raise ApiError(409, f"session {session_id} is not running (it is {row['status']}): only a running "
                                    "session can be adjusted", None, "not_running")
            ctx = cur["adjust"]
            adjustable = ctx["adjustable"]
            old = adjustable.settings
            new = old.replace(**req.model_dump(exclude_none=True))
            changed = old.changed(new)
            start = check_s = None
            answer: dict | None = None
            tries = 0
            # The check's duration ahead (a check that outlasts the lead is made again: twice the
            # time). What the check simulates (the ramp, a period at the new speed, the settling) [s]; it
            # takes about as long per simulated second as the latest checks did.
            span_s = RAMP_S + new.period_s + max(SETTLE_S, RAMP_S)
            lead = 1.1 * max(ctx["check_rates"][-3:] or [ctx["first_check_rate"]]) * span_s + self.ADJUST_MARGIN_S
            for _ in range(self.ADJUST_TRIES):
                rec = self.live()
                ours = rec is not None and rec.get("session_id") == session_id and rec.get("status") in (
                    "approaching", "running", "retreating")
                phase = rec.get("phase") if ours else None
                if cur["status"] != "running" or phase is None:
                    raise ApiError(409, f"session {session_id} is being prepared (pending): nothing moves yet; adjust "
                                        "it once it runs", None, "not_running")
                if phase != "run":
                    raise ApiError(409, f"session {session_id} is in its {phase} phase: adjustments are taken in the "
                                        "run phase (between the approach and the retreat)", None, "not_running")
                approach_s = self._approach_s(cur)
                if approach_s is None:
                    raise ApiError(409, f"session {session_id} has no plan in its meta.json yet; try again", None,
                                   "not_running")
                start = rec["time_s"] - approach_s + lead
                tries += 1
                t0 = time.monotonic()
                verdict = self.checker.check(session_id, ctx["setup"],
                                             [(c.start_s, c.new.as_dict()) for c in adjustable.changes],
                                             new.as_dict(), start)
                check_s = time.monotonic() - t0
                if not verdict["ok"]:
                    raise self._refusal(AdjustmentRefused(verdict["field"], verdict["message"], verdict["limit"],
                                                          verdict["joint"], verdict["beyond"]), ctx)
                candidate = adjustable.with_change(start, new)
                ctx["check_rates"] = (ctx["check_rates"] + [check_s / span_s])[-10:]
                if not changed:
                    break
                self._request_no += 1
                request_id = self._request_no
                channel = self.loop.adjust
                channel.send(cur["session_no"], request_id, start, new)
                answer = channel.wait_answer(request_id, timeout_s=lead + 1.0, reached=True)
                if answer is None:  # no answer in time: withdraw it, and learn whether the loop took it before
                    self._request_no += 1
                    answer = channel.withdraw(cur["session_no"], request_id, self._request_no)
                    if answer is not None and answer.get("session_start_s") is None:
                        answer = dict(answer, session_start_s=start + approach_s, reached_monotonic_s=None)
                status = answer["status"] if answer is not None else None
                if status == "scheduled":
                    break
                if status == "late":  # the check outlasted the lead: again, further ahead
                    lead = 1.5 * check_s + self.ADJUST_MARGIN_S
                    continue
                raise ApiError(409, f"session {session_id} ended (or left its run phase) before the change could be "
                                    "applied: nothing changed", None, "not_running")
            else:
                raise ApiError(503, f"the loop could not take the change in time (the check took "
                                    f"{1e3 * check_s:.0f} ms): nothing changed; try again", None, "unavailable")
            if not changed:
                return {"session_id": session_id, "accepted": True, "request_id": None, "user": user, "changes": [],
                        "settings": self.settings_out(ctx), "ramp_start_s": None, "ramp_end_s": None,
                        "check_s": check_s, "tries": tries, "latency_s": None, "reached_monotonic_s": None,
                        "detail": "nothing to change: the values asked for are the current ones"}
            ctx["adjustable"] = candidate
            begin = answer["session_start_s"]
            reached = answer.get("reached_monotonic_s")
            if reached is None and self.current is not cur:
                # The loop took it but the session ended before the ramp: it never moved the rig.
                raise ApiError(409, f"session {session_id} ended before the change's ramp began: nothing changed",
                               None, "not_running")
            changes = [{"field": f, "old": getattr(old, f), "new": getattr(new, f), "unit": FIELD_UNITS[f]}
                       for f in changed]
            detail = (f"accepted: {', '.join(changed)} ramp in from {begin:.3f} s to {begin + RAMP_S:.3f} s of "
                      "the session")
            problem = self._record_adjustment(cur, ctx, user, request_id, begin, changes, RAMP_S)
            if problem:
                detail += f"; {problem}"
            return {"session_id": session_id, "accepted": True, "request_id": request_id, "user": user,
                    "changes": changes, "settings": self.settings_out(ctx), "ramp_start_s": begin,
                    "ramp_end_s": begin + RAMP_S, "check_s": check_s, "tries": tries,
                    "latency_s": (reached - arrived) if reached is not None else None,
                    "reached_monotonic_s": reached, "detail": detail}

    def _refusal(self, error, ctx: dict) -> ApiError:
        """An AdjustmentRefused as the client's error: 422 naming the field, 409 when the run ends first."""
        if error.limit == "ended":
            return ApiError(409, error.message, None, "not_running")
        field = error.field or "body"
        message = error.message
        patient = ctx["patient"]
        if error.beyond == "orthosis":
            message += " (beyond the orthosis's own range of motion)"
        elif error.beyond == "narrower" and error.joint in JOINT_NAMES:
            narrowed = (patient.get("settings") or {}).get(f"{error.joint}_rom_rad") or ("?", "?")
            message += (f" (the range of motion of patient {patient['id']}, {narrowed[0]:.3f} to "
                        f"{narrowed[1]:.3f} rad, narrower than the orthosis's)")
        kind = "value_error" if error.limit in ("value", "no_guidance") else "feasibility"
        return ApiError(422, f"{field}: {message}", field, kind)

    def _record_adjustment(self, cur: dict, ctx: dict, user: str, request_id: int, begin_s: float,
                           changes: list[dict], ramp_s: float) -> str | None:
        """One events.jsonl line per field changed (synced before the answer); a failure to write
        (a full disk) is said, not raised: the change is in the rig and the log already."""
        from controller.runtime.events import EVENTS_NAME, EventWriter

        lines = []
        try:
            with EventWriter(self.store.session_dir(cur["id"]) / EVENTS_NAME) as writer:
                for change in changes:
                    lines.append(writer.append("adjust", begin_s, user, **change, ramp_s=ramp_s,
                                               ramp_end_s=begin_s + ramp_s, request_id=request_id,
                                               requested_utc=now_iso()))
        except OSError as error:
            return f"but the events file could not be written ({error.strerror or error})"
        finally:
            ctx["events"].extend(lines)
        return None

    def session_events(self, session_id: str) -> dict:
        """GET /api/sessions/{id}/events: the session's events.jsonl, read tolerantly."""
        from controller.runtime.events import scan_events

        if self.store.get_session(session_id) is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        events, skipped = scan_events(self.store.session_dir(session_id))
        return json_safe({"session_id": session_id, "events": events, "skipped": skipped})

    def emergency_stop(self) -> dict:
        """Vent every muscle at once, whatever runs (a flag the loop reads every period)."""
        loop = self._loop
        if loop is not None:
            loop.emergency_stop()
        cur = self.current
        if cur is None:
            return {"stopped": False, "session_id": None, "status": None,
                    "detail": "no session was running; the stop flag is set for any that starts before it clears"}
        cur["stop_requested_monotonic_s"] = time.monotonic()
        return {"stopped": True, "session_id": cur["id"], "status": cur["status"],
                "detail": "emergency stop: every muscle vents at once"}

    def soft_stop(self, session_id: str) -> dict:
        cur = self.current
        if cur is not None and cur["id"] == session_id:
            self.loop.soft_stop()
            cur["stop_requested_monotonic_s"] = time.monotonic()
            return {"stopped": True, "session_id": session_id, "status": cur["status"],
                    "detail": "stopping: the leg retreats to rest within 2 s, then every muscle vents"}
        row = self.store.get_session(session_id)
        if row is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        return {"stopped": False, "session_id": session_id, "status": row["status"],
                "detail": f"session is not running (it is {row['status']})"}

    def wait_idle(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self.current is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._done.wait(min(left, 0.1))
        return True

    # -------------------------------------------------------------------------- reading
    def live(self) -> dict[str, Any] | None:
        if self._loop is None:
            return None
        from controller.runtime.worker import read_live

        record = read_live(self._loop.live)
        if record is None:
            return None
        record["session_id"] = self._ids.get(int(record["session_no"]))
        return record

    @staticmethod
    def shown_status(cur: dict, rec: dict | None) -> str:
        """The running session's status for clients: ``pending`` while the loop process has it but
        commands nothing yet (a rig's wait for the leg to rest), else the session's own."""
        if rec is not None and rec.get("session_id") == cur["id"] and rec.get("status") == "pending":
            return "pending"
        return cur["status"]

    PROBE_REUSE_S = 1.0  # a status query's answer serves this long (many clients poll)
    PROBE_TIMEOUT_S = 0.1

    def probe_due(self) -> bool:
        return self._probe is None or time.monotonic() - self._probe[0] >= self.PROBE_REUSE_S

    def probe(self) -> dict:
        """Ask the rig whether it answers (a status query; blocks up to PROBE_TIMEOUT_S: call it off
        the event loop). Nothing is sent while a session runs (its link says it all)."""
        from controller.devices.hardware import probe_device

        answer = probe_device(self.device_address, self.PROBE_TIMEOUT_S)
        self._probe = (time.monotonic(), answer)
        return answer

    def device_out(self) -> dict:
        """GET /api/device: the device, its live link in a session, the last probe between sessions."""
        cur = self.current
        rec = self.live()
        link = rec.get("link") if rec is not None else None
        running = cur is not None and rec is not None and rec.get("session_id") == cur["id"]
        out = {"kind": self.device, "address": self.device_address,
               "device_params": (self.device_options.get("device_params") or "built-in device defaults")
               if self.device == "hardware" else None,
               "protocol_version": None, "session_id": cur["id"] if cur is not None else None,
               "reachable": None, "link": link, "probe": None}
        if self.device != "hardware":
            out["detail"] = "the simulator (in real time, in the loop process): no link"
            return json_safe(out)
        from controller.interface.protocol import PROTOCOL_VERSION

        out["protocol_version"] = PROTOCOL_VERSION
        if cur is not None:
            out["reachable"] = bool(link and link["connected"]) if running else None
            out["detail"] = (f"session {cur['id']} runs on it: link "
                             f"{'connected' if out['reachable'] else 'not connected (yet)'}")
            return json_safe(out)
        if self._probe is not None:
            at, answer = self._probe
            out["probe"] = dict(answer, age_s=max(0.0, time.monotonic() - at))
            out["reachable"] = bool(answer["answered"])
            out["detail"] = f"between sessions: {answer['detail']}"
        else:
            out["detail"] = "between sessions: not asked yet"
        return json_safe(out)

    def session_out(self, session_id: str, row: dict | None = None, detail: bool = True) -> dict:
        """A session for the client; ``detail``: with metrics and timing from meta.json."""
        row = row or self.store.get_session(session_id)
        if row is None:
            raise ApiError(404, f"no session '{session_id}'", None, "not_found")
        out = dict(row)
        cur = self.current
        live = None
        if cur is not None and cur["id"] == session_id:
            rec = self.live()
            out["status"] = self.shown_status(cur, rec)
            if rec is not None and rec["session_id"] == session_id:
                live = {k: rec[k] for k in ("time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad",
                                            "lateness_s", "periods", "phase", "link")}
        base = f"/api/sessions/{session_id}"
        out["links"] = {"self": base, "log": f"{base}/log.csv", "meta": f"{base}/meta.json", "stop": f"{base}/stop",
                        "adjust": f"{base}/adjust", "events": f"{base}/events"}
        out["live"] = json_safe(live)
        out["metrics"] = out["timing"] = None
        out["settings"] = out["adjustments"] = None
        if cur is not None and cur["id"] == session_id and cur.get("adjust") is not None:
            out["settings"] = json_safe(self.settings_out(cur["adjust"]))
            out["adjustments"] = json_safe(list(cur["adjust"]["events"]))
        if detail and out["status"] not in ("pending", "running", "approaching", "retreating"):
            folder = self.store.session_dir(session_id)
            meta = read_meta(folder)
            if meta:
                out["metrics"] = json_safe(meta.get("metrics"))
                out["timing"] = json_safe({k: meta.get(k) for k in ("pacer", "lateness", "realtime", "stop",
                                                                    "periods", "rate_hz") if k in meta})
                adjusted = meta.get("adjustments")
                if isinstance(adjusted, dict) and isinstance(adjusted.get("final"), dict) and all(
                        isinstance(adjusted["final"].get(k), (int, float, type(None))) for k in (
                            "hip_amplitude_fraction", "knee_amplitude_fraction", "period_s", "base_force_n",
                            "guidance_fraction")) and isinstance(adjusted.get("ramp_s"), (int, float)):
                    from controller.runtime.events import read_events

                    out["settings"] = json_safe({**adjusted["final"], "guidance": None,
                                                 "ramp_s": adjusted.get("ramp_s")})
                    out["adjustments"] = json_safe(read_events(folder, "adjust"))
        if out["status"] not in ("pending", "approaching", "running", "retreating", "completed", "stopped",
                                 "aborted", "interrupted"):
            out["status"] = "interrupted"
        return out


def stop_to_vent_s(meta: dict | None) -> float | None:
    stop = (meta or {}).get("stop") or {}
    a, b = stop.get("requested_monotonic_s"), stop.get("vented_monotonic_s")
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
        return None
    return b - a

