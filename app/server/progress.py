"""What the dashboard's history, session page and progress view need from a finished session.

A session's *summary* (``SessionSummary``): its settings (trajectory kind, frequency, controller,
base force, from meta.json), its tracking errors (meta.json ``metrics``; when meta.json has none,
as after an interruption, the same :func:`controller.control.metrics.tracking_metrics` over the
log's run phase) and the range of motion it reached (least and greatest measured angle of the
run phase, from log.csv). The numbers from the log are computed once and cached in the index
(``Store.get_summary``), keyed by the log's and meta.json's size and modification time, so a
changed file is read again.

The ankle paths (measured and reference) come from :func:`controller.model.kinematics.ankle_path_m`
with the session's own link lengths (meta.json ``model.parameters``): the kinematics exist once.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from controller.model.params import Links

from .models import STATUSES
from .store import UNFINISHED, json_safe, read_meta

SUMMARY_VERSION = 1
FINISHED = ("completed", "stopped", "aborted", "interrupted")
JOINTS = ("hip", "knee")


class LogUnreadable(ValueError):
    """The session has no log, or one that cannot be read (the one-line reason)."""


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _dict(value: Any) -> dict:
    return value if isinstance(value, dict) else {}


def _str(value: Any) -> str | None:
    return value if isinstance(value, str) else None


def session_links(meta: dict | None, fallback: Links) -> Links:
    """The link lengths the session ran with (meta.json ``model.parameters.links``), else ``fallback``."""
    try:
        return Links.model_validate(meta["model"]["parameters"]["links"])
    except (KeyError, TypeError, ValueError):
        return fallback


def _trajectory_period_s(meta: dict | None) -> float | None:
    traj = _dict(_dict(meta).get("trajectory"))
    frequency = _finite(traj.get("frequency_hz"))
    period = _finite(traj.get("period_s")) or (1.0 / frequency if frequency else None)
    return period if period and period > 0 else None


def _file_key(folder: Path) -> str:
    parts = [str(SUMMARY_VERSION)]
    for name in ("log.csv", "meta.json"):
        try:
            st = (folder / name).stat()
            parts.append(f"{st.st_size}:{st.st_mtime_ns}")
        except OSError:
            parts.append("-")
    return "|".join(parts)


def read_session_log(folder: Path):
    from controller.runtime.logs import LogError, read_log

    if not (folder / "log.csv").is_file():
        raise LogUnreadable("the session has no log.csv")
    try:
        return read_log(folder / "log.csv")
    except LogError as error:
        raise LogUnreadable(str(error).replace(str(folder) + "/", "")) from None


def run_rows(log) -> np.ndarray:
    """The run phase's rows (a log without a phase column is all run, as from the command line)."""
    if log.phase is None:
        return np.ones(len(log), dtype=bool)
    return log.phase == "run"


def _from_log(folder: Path, meta: dict | None, links: Links, need_metrics: bool) -> dict:
    """The numbers read from log.csv (cacheable: they depend on the files only)."""
    out: dict[str, Any] = {"log_rows": None, "session_time_s": None, "run_s": None, "run_rows": 0,
                           "rom_rad": None, "rom_ref_rad": None, "log_metrics": None, "log_problem": None}
    try:
        log = read_session_log(folder)
    except LogUnreadable as error:
        out["log_problem"] = str(error)
        return out
    t = log.time_s
    run = run_rows(log)
    out["log_rows"] = len(log)
    out["session_time_s"] = float(t[-1] - t[0])
    out["run_rows"] = int(np.count_nonzero(run))
    if out["run_rows"]:
        tr = t[run]
        out["run_s"] = float(tr[-1] - tr[0])
        out["rom_rad"] = {j: [float(np.min(log[f"{j}_rad"][run])), float(np.max(log[f"{j}_rad"][run]))]
                          for j in JOINTS}
        out["rom_ref_rad"] = {j: [float(np.min(log[f"{j}_ref_rad"][run])), float(np.max(log[f"{j}_ref_rad"][run]))]
                              for j in JOINTS}
    if need_metrics and out["run_rows"] >= 4:
        from controller.control.metrics import DEFAULT_SETTLE_S, tracking_metrics

        settle = _finite(_dict(_dict(meta).get("request")).get("settle_s"))
        period = _trajectory_period_s(meta)
        rate = _finite(_dict(meta).get("rate_hz"))
        # As the session computes them (runtime/session.py): lags within half a cycle, the
        # reference path's shape from one cycle of samples.
        cycle = int(round(period * rate)) if period and rate and period * rate >= 4 else None
        sat = log.columns.get("saturation_mask")
        m = tracking_metrics(t[run], log["hip_ref_rad"][run], log["knee_ref_rad"][run], log["hip_rad"][run],
                             log["knee_rad"][run], links, saturation_mask=None if sat is None else sat[run],
                             settle_s=DEFAULT_SETTLE_S if settle is None else settle,
                             max_lag_s=0.5 * period if period else None,
                             period_samples=cycle if cycle and cycle < out["run_rows"] else None)
        out["log_metrics"] = json_safe(m.as_dict())
    return out


def summarize(store, row: dict, fallback_links: Links, current_id: str | None = None) -> dict:
    """The SessionSummary of one session of the index (``row``: its index row)."""
    session_id = row["id"]
    folder = store.session_dir(session_id)
    meta = _dict(read_meta(folder))  # a meta.json of any shape: what is not as expected is missing
    status = row["status"] if row["status"] in STATUSES else "interrupted"
    finished = status in FINISHED and session_id != current_id
    metrics = meta.get("metrics") if isinstance(meta.get("metrics"), dict) else None
    have_metrics = metrics is not None and _finite(metrics.get("rmse_hip_rad")) is not None
    links = session_links(meta, fallback_links)
    key = _file_key(folder)
    if not finished:  # its log grows (up to hours): the numbers come when it ends
        logged = {"log_problem": f"the session is {status}: its numbers come when it ends"}
    else:
        logged = store.get_summary(session_id, key)
        if logged is None:
            logged = _from_log(folder, meta, links, need_metrics=not have_metrics)
            store.put_summary(session_id, key, logged)
    if have_metrics:
        source = "meta"
    elif logged.get("log_metrics"):
        metrics, source = logged["log_metrics"], "log"
    else:
        metrics, source = None, None
    traj, ctrl, request = (_dict(meta.get(k)) for k in ("trajectory", "controller", "request"))
    frequency = _finite(traj.get("frequency_hz"))
    period = _trajectory_period_s(meta)
    run_s = logged.get("run_s")
    m = metrics or {}
    return json_safe({
        "id": session_id, "status": status, "reason": row.get("reason"), "patient_id": row.get("patient_id"),
        "started": _str(meta.get("start_time")) or row.get("created"),
        "ended": _str(meta.get("end_time")) or row.get("ended_at"),
        "trajectory_kind": _str(traj.get("kind")) or row.get("trajectory_kind"),
        "frequency_hz": frequency, "period_s": period,
        "hip_mean_rad": _finite(traj.get("hip_mean_rad")), "hip_amplitude_rad": _finite(traj.get("hip_amplitude_rad")),
        "knee_mean_rad": _finite(traj.get("knee_mean_rad")),
        "knee_amplitude_rad": _finite(traj.get("knee_amplitude_rad")),
        "controller": _str(ctrl.get("name")) or row.get("controller"),
        "base_force_n": _finite(ctrl.get("base_force_n")),
        "lag_compensation": request.get("lag_compensation") if isinstance(request.get("lag_compensation"), bool)
        else None,
        "planned_duration_s": _finite(meta.get("duration_s")),
        "session_time_s": logged.get("session_time_s"), "run_s": run_s,
        "periods": meta["periods"] if isinstance(meta.get("periods"), int) and not isinstance(meta["periods"], bool)
        else logged.get("log_rows"),
        "cycles": run_s / period if run_s is not None and period else None,
        "rate_hz": _finite(meta.get("rate_hz")),
        "rmse_rad": {j: _finite(m.get(f"rmse_{j}_rad")) for j in JOINTS} if metrics else None,
        "max_error_rad": {j: _finite(m.get(f"max_error_{j}_rad")) for j in JOINTS} if metrics else None,
        "delay_s": {j: _finite(m.get(f"delay_{j}_s")) for j in JOINTS} if metrics else None,
        "ankle_rmse_m": _finite(m.get("ankle_rmse_m")),
        "ankle_path_deviation_m": _finite(m.get("ankle_path_deviation_m")),
        "saturation_fraction": _finite(m.get("saturation_fraction")),
        "metrics_source": source,
        "rom_rad": logged.get("rom_rad"), "rom_ref_rad": logged.get("rom_ref_rad"),
        "log_rows": logged.get("log_rows"), "run_rows": logged.get("run_rows"),
        "problem": logged.get("log_problem") or (None if metrics or not finished else
                                                  "no tracking metrics (the run phase has fewer than 4 samples)"),
        "links": {"self": f"/api/sessions/{session_id}", "log": f"/api/sessions/{session_id}/log.csv",
                  "meta": f"/api/sessions/{session_id}/meta.json", "stop": f"/api/sessions/{session_id}/stop"},
    })


def _path_length_m(xy: np.ndarray) -> float:
    return float(np.sum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1])))) if len(xy) > 1 else 0.0


def ankle_paths(folder: Path, fallback_links: Links, max_points: int, phase: str) -> dict:
    """Measured and reference ankle paths of a session's log (``phase``: ``run`` or ``all`` rows),
    at most ``max_points`` rows evenly spaced (first and last kept); lengths over every row."""
    from controller.model.kinematics import ankle_path_m

    meta = read_meta(folder)
    links = session_links(meta, fallback_links)
    log = read_session_log(folder)
    rows = np.flatnonzero(run_rows(log)) if phase == "run" else np.arange(len(log))
    if len(rows) == 0:
        rows = np.arange(len(log))
        phase = "all"
    meas = ankle_path_m(links, log["hip_rad"][rows], log["knee_rad"][rows])
    ref = ankle_path_m(links, log["hip_ref_rad"][rows], log["knee_ref_rad"][rows])
    keep = np.unique(np.round(np.linspace(0, len(rows) - 1, min(len(rows), max_points))).astype(int))
    return json_safe({
        "session_id": folder.name, "phase": phase, "rows_total": int(len(rows)),
        "row": rows[keep].tolist(), "time_s": log.time_s[rows[keep]].tolist(),
        "ankle_x_m": meas[keep, 0].tolist(), "ankle_y_m": meas[keep, 1].tolist(),
        "ankle_ref_x_m": ref[keep, 0].tolist(), "ankle_ref_y_m": ref[keep, 1].tolist(),
        "path_length_m": _path_length_m(meas), "ref_path_length_m": _path_length_m(ref),
        "thigh_length_m": links.thigh_length_m, "shank_length_m": links.shank_length_m,
    })


__all__ = ["FINISHED", "UNFINISHED", "LogUnreadable", "ankle_paths", "session_links", "summarize"]
