"""A session report's data: what a report says, from the session folder's files, as a JSON-ready dict.

:func:`build_report` reads ``meta.json`` and ``log.csv`` (required), and when present
``session.json`` (the server's: the patient's pseudonymous id), ``events.jsonl`` (adjustments,
alarms and their acknowledgements, stops) and ``diagnosis.json`` (docs/formats.md). It never reads
the patient's record, so a report cannot carry the patient's display name. The numbers from the
log (tracking metrics when meta.json has none, the range of motion reached) come from
``app/server/progress.py``, the same code as the dashboard's history and progress view, so the
report and the dashboard agree by construction.

A missing or unreadable ``meta.json`` / ``log.csv`` is a :class:`ReportError` naming the file; a
damaged optional file does not stop the report: the report lists it under ``problems``.

The dict (docs/reports.md lists its keys) holds no time of its own making: the same files give the
same dict, and its ``content_sha256`` (SHA-256 of its canonical JSON) names what was reviewed.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any

from .fmt import finite

REPORT_FORMAT = "airgait-report/1"
JOINTS = ("hip", "knee")
SERVER_FILE = "session.json"
DIAGNOSIS_FILE = "diagnosis.json"
EVENTS_FILE = "events.jsonl"
SOURCE_FILES = ("log.csv", "meta.json", SERVER_FILE, EVENTS_FILE, DIAGNOSIS_FILE)
UNFINISHED = ("pending", "approaching", "running", "retreating")

# The adjustable settings (issue 17's live adjustment, docs/formats.md "Session events") in words.
ADJUST_FIELDS = {
    "hip_amplitude_fraction": "hip amplitude (of the set amplitude)",
    "knee_amplitude_fraction": "knee amplitude (of the set amplitude)",
    "period_s": "cycle period",
    "base_force_n": "base (co-contraction) force",
    "guidance_fraction": "guidance (of the tuned feedback gains)",
}


class ReportError(ValueError):
    """A session whose report cannot be made or changed as asked; the message names the file or
    field and the reason (the CLI prints it as one line, exit status 2; a route answers 422)."""


class ReportConflict(ReportError):
    """Refused because of the report's state: signed and locked, or not signed yet (a route: 409)."""


class ReportNotFound(ReportError):
    """No such session folder, or no meta.json / log.csv in it (a route: 404)."""


def _dict(value: Any) -> dict:
    return value if isinstance(value, dict) else {}


def _str(value: Any) -> str | None:
    return value if isinstance(value, str) and value else None


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def canonical_json(value: Any) -> bytes:
    """The one byte form hashes are taken over: sorted keys, no spaces, strict JSON, UTF-8."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


def json_safe(value: Any) -> Any:
    """JSON without NaN or infinity (null instead); numpy scalars as Python numbers."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return value if not isinstance(value, float) or math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and callable(value.item):
        return json_safe(value.item())
    return str(value)


def content_sha256(data: dict) -> str:
    """SHA-256 of the report's content (the dict without its own ``content_sha256``)."""
    return hashlib.sha256(canonical_json({k: v for k, v in data.items() if k != "content_sha256"})).hexdigest()


def read_json_object(path: Path, problems: list[str] | None) -> dict | None:
    """An optional JSON object file: None when absent; when damaged, None and a line in ``problems``
    (or a ReportError when ``problems`` is None: the file is required)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if problems is None:
            raise ReportError(f"{path}: no such file (not a session folder?)") from None
        return None
    except UnicodeDecodeError as error:
        reason = f"not UTF-8 text (byte 0x{error.object[error.start]:02x} at position {error.start})"
    except OSError as error:
        reason = error.strerror or str(error)
    else:
        try:
            data = json.loads(text)
        except ValueError as error:
            reason = f"not JSON ({error})"
        else:
            if isinstance(data, dict):
                return data
            reason = "not a JSON object"
    if problems is None:
        raise ReportError(f"{path}: {reason}")
    problems.append(f"{path.name}: {reason}; left out")
    return None


def session_folder(path: str | Path) -> Path:
    """The session folder ``path`` names (a folder holding meta.json and log.csv), resolved."""
    folder = Path(path)
    if folder.name in ("log.csv", "meta.json") and folder.is_file():
        folder = folder.parent
    if not folder.is_dir():
        raise ReportNotFound(f"{folder}: no such session folder")
    for name in ("meta.json", "log.csv"):
        if not (folder / name).is_file():
            raise ReportNotFound(f"{folder / name}: no such file (not a session folder?)")
    return folder.resolve()


def _settings(meta: dict) -> dict:
    traj, ctrl, request, device, model = (_dict(meta.get(k)) for k in
                                          ("trajectory", "controller", "request", "device", "model"))
    frequency = finite(traj.get("frequency_hz"))
    period = finite(traj.get("period_s")) or (1.0 / frequency if frequency else None)
    trajectory = {"kind": _str(traj.get("kind")), "frequency_hz": frequency, "period_s": period}
    for key in ("hip_mean_rad", "hip_amplitude_rad", "knee_mean_rad", "knee_amplitude_rad", "transition_s"):
        if finite(traj.get(key)) is not None:
            trajectory[key] = finite(traj.get(key))
    for key in ("file", "recording_id", "name"):
        if _str(traj.get(key)):
            trajectory[key] = traj[key]
    base_force = finite(ctrl.get("base_force_n"))
    if base_force is None:
        base_force = finite(request.get("base_force_n"))
    effects = device.get("effects") if isinstance(device.get("effects"), list) else meta.get("effects")
    return {
        "trajectory": trajectory,
        "controller": {"name": _str(ctrl.get("name")) or _str(request.get("controller")),
                       "base_force_n": base_force,
                       "lag_compensation": request.get("lag_compensation")
                       if isinstance(request.get("lag_compensation"), bool) else None},
        "planned_duration_s": finite(meta.get("duration_s")),
        "rate_hz": finite(meta.get("rate_hz")),
        "device": {"kind": _str(device.get("kind")), "address": _str(device.get("address")),
                   "seed": device.get("seed") if isinstance(device.get("seed"), int) else None,
                   "effects": [str(e) for e in effects] if isinstance(effects, list) else []},
        "params": {"file": _str(model.get("file")), "hash": _str(model.get("hash"))},
        "software": _str(_dict(meta.get("software")).get("version")),
    }


def _adjustments(events: list[dict], meta: dict) -> list[dict]:
    """The live adjustments (events.jsonl kind ``adjust``, one per field changed; meta.json's
    ``adjustments.changes`` when the session has no events file), numbered by distinct time."""
    rows = []
    for e in events:
        if e.get("kind") != "adjust" or not isinstance(e.get("field"), str):
            continue
        rows.append({"time_s": float(e["time_s"]), "user": _str(e.get("user")), "field": e["field"],
                     "old": e.get("old"), "new": e.get("new"), "unit": _str(e.get("unit")),
                     "ramp_s": finite(e.get("ramp_s")), "request_id": e.get("request_id")})
    if not rows and not any(e.get("kind") == "adjust" for e in events):
        for change in _dict(meta.get("adjustments")).get("changes") or []:
            change = _dict(change)
            fields = change.get("fields") if isinstance(change.get("fields"), list) else []
            old, new = _dict(change.get("old")), _dict(change.get("new"))
            for field in fields:
                if finite(change.get("time_s")) is not None and isinstance(field, str):
                    rows.append({"time_s": finite(change["time_s"]), "user": None, "field": field,
                                 "old": old.get(field), "new": new.get(field), "unit": None,
                                 "ramp_s": None, "request_id": None})
    rows.sort(key=lambda r: r["time_s"])
    marks: dict[float, int] = {}
    for r in rows:
        r["mark"] = marks.setdefault(r["time_s"], len(marks) + 1)
    return json_safe(rows)


def _alarms(events: list[dict]) -> tuple[list[dict], list[dict]]:
    """(alarms with their acknowledgement, other events): an ``ack`` answers the earliest
    unanswered alarm of its ``code`` (or of any code when it names none) raised before it."""
    alarms, others = [], []
    for e in events:
        kind = e.get("kind")
        if kind == "alarm":
            alarms.append({"time_s": float(e["time_s"]), "priority": _str(e.get("priority")),
                           "code": _str(e.get("code")), "text": _str(e.get("text")), "user": _str(e.get("user")),
                           "ack": None})
        elif kind == "ack":
            code = _str(e.get("code"))
            for alarm in alarms:
                if alarm["ack"] is None and alarm["time_s"] <= e["time_s"] and (code is None or alarm["code"] == code):
                    alarm["ack"] = {"time_s": float(e["time_s"]), "user": _str(e.get("user"))}
                    break
        elif kind != "adjust":
            others.append({"time_s": float(e["time_s"]), "kind": str(kind), "user": _str(e.get("user")),
                           "text": _str(e.get("text")) or _str(e.get("reason")) or _str(e.get("to"))})
    return json_safe(alarms), json_safe(others)


def _interval(value: Any) -> list[float] | None:
    if isinstance(value, dict):
        value = [value.get("low", value.get("lo")), value.get("high", value.get("hi"))]
    if isinstance(value, (list, tuple)) and len(value) == 2 and None not in (finite(value[0]), finite(value[1])):
        return [finite(value[0]), finite(value[1])]
    return None


def _diagnosis(raw: dict | None, problems: list[str]) -> dict | None:
    if raw is None:
        return None
    verdict = _str(raw.get("verdict"))
    if verdict is None:
        problems.append(f"{DIAGNOSIS_FILE}: no verdict; left out")
        return None
    findings = []
    for f in raw.get("findings") or []:
        f = _dict(f)
        estimate = {str(k): finite(v) for k, v in _dict(f.get("estimate")).items() if finite(v) is not None}
        interval = {str(k): _interval(v) for k, v in _dict(f.get("interval")).items() if _interval(v)}
        findings.append({"cause": _str(f.get("cause")), "where": _str(f.get("where")), "estimate": estimate,
                         "interval": interval, "gain_percent": finite(f.get("gain_percent"))})
    pair = lambda v: {j: finite(_dict(v).get(j)) for j in JOINTS} if isinstance(v, dict) else None  # noqa: E731
    return json_safe({"verdict": verdict, "summary": _str(raw.get("summary")), "findings": findings,
                      "rmse_nominal_rad": pair(raw.get("rmse_nominal_rad")),
                      "rmse_extended_rad": pair(raw.get("rmse_extended_rad")),
                      "notes": [str(n) for n in raw.get("notes") or [] if isinstance(n, str)]})


def _log_numbers(folder: Path, meta: dict, fallback_links, need_metrics: bool) -> dict:
    """Range of motion, run time and (when asked) tracking metrics from log.csv: the dashboard's
    own code (app/server/progress.py), reused so that both say the same. (When the server's
    restructuring moves it, this import is the one line to change.)"""
    from app.server.progress import _from_log, session_links

    return _from_log(folder, meta, session_links(meta, fallback_links), need_metrics=need_metrics)


def _metrics(meta: dict, logged: dict) -> dict | None:
    m = meta.get("metrics") if isinstance(meta.get("metrics"), dict) else None
    source = "meta.json"
    if m is None or finite(m.get("rmse_hip_rad")) is None:
        m, source = logged.get("log_metrics"), "log.csv"
    if not m:
        return None
    out = {"source": source}
    for j in JOINTS:
        for key in ("rmse", "max_error"):
            out.setdefault(f"{key}_rad", {})[j] = finite(m.get(f"{key}_{j}_rad"))
        out.setdefault("delay_s", {})[j] = finite(m.get(f"delay_{j}_s"))
    for key in ("ankle_rmse_m", "ankle_max_m", "ankle_path_deviation_m", "saturation_s", "saturation_fraction"):
        out[key] = finite(m.get(key))
    out["samples"] = m.get("samples") if isinstance(m.get("samples"), int) else None
    return out


def _rom(logged: dict) -> dict | None:
    reached, reference = _dict(logged.get("rom_rad")), _dict(logged.get("rom_ref_rad"))
    if not reached:
        return None
    out = {}
    for j in JOINTS:
        lo, hi = reached.get(j) or (None, None)
        rlo, rhi = reference.get(j) or (None, None)
        span, ref_span = (hi - lo if None not in (lo, hi) else None), (rhi - rlo if None not in (rlo, rhi) else None)
        out[j] = {"reached_rad": [lo, hi], "reference_rad": [rlo, rhi], "excursion_rad": span,
                  "reference_excursion_rad": ref_span,
                  "excursion_fraction": span / ref_span if span is not None and ref_span else None}
    return json_safe(out)


def read_events(folder: Path, problems: list[str]) -> list[dict]:
    from controller.runtime.events import scan_events

    try:
        events, skipped = scan_events(folder)
    except OSError as error:
        problems.append(f"{EVENTS_FILE}: {error.strerror or error}; left out")
        return []
    problems.extend(f"{EVENTS_FILE} {line}; skipped" for line in skipped)
    return sorted(events, key=lambda e: float(e["time_s"]))


def build_report(session_dir: str | Path, note: dict | None = None, fallback_links=None) -> dict:
    """The report's data for one session folder.

    ``note``: the therapist's note (``{"text", "user", "display_name", "updated_utc"}``) or None.
    ``fallback_links``: the orthosis's link lengths when meta.json does not record them (default:
    the built-in orthosis). Raises ReportError for a folder without a readable meta.json or log.csv.
    """
    folder = session_folder(session_dir)
    problems: list[str] = []
    meta = read_json_object(folder / "meta.json", None)
    server = read_json_object(folder / SERVER_FILE, problems) or {}
    events = read_events(folder, problems)
    diagnosis = _diagnosis(read_json_object(folder / DIAGNOSIS_FILE, problems), problems)
    if fallback_links is None:
        from controller.model.params import default_params

        fallback_links = default_params().links
    have_metrics = finite(_dict(meta.get("metrics")).get("rmse_hip_rad")) is not None
    logged = _log_numbers(folder, meta, fallback_links, need_metrics=not have_metrics)
    if logged.get("log_problem"):
        raise ReportError(f"{folder / 'log.csv'}: {logged['log_problem']}")
    alarms, others = _alarms(events)
    status = _str(meta.get("ended")) or "interrupted"
    data = json_safe({
        "format": REPORT_FORMAT,
        "session_id": folder.name,
        "patient_id": _str(server.get("patient_id")),
        "session": {"status": status, "reason": _str(meta.get("reason")), "fault": _str(meta.get("fault")),
                    "start_time": _str(meta.get("start_time")), "end_time": _str(meta.get("end_time")),
                    "session_time_s": logged.get("session_time_s"), "run_s": logged.get("run_s"),
                    "log_rows": logged.get("log_rows"), "finished": status not in UNFINISHED},
        "settings": _settings(meta),
        "adjustments": _adjustments(events, meta),
        "metrics": _metrics(meta, logged),
        "rom": _rom(logged),
        "alarms": alarms,
        "events": others,
        "diagnosis": diagnosis,
        "note": note,
        "sources": {name: sha256_file(folder / name) for name in SOURCE_FILES if (folder / name).is_file()},
        "problems": problems,
    })
    data["content_sha256"] = content_sha256(data)
    return data
