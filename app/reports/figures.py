"""The report's figures, drawn from log.csv in the paper's style (as controller/analysis/validation.py).

- ``angles``: hip th1 and knee th2 against time, the reference red dashed, the measured angle blue,
  a clinical-flexion axis on the right; the approach and retreat shaded; each live adjustment a
  dotted line labelled ``A<n>`` (the number of the report's adjustments table), each alarm a
  dash-dot line labelled ``!<n>``.
- ``pressures``: the six commanded pressures [MPa] (the safety layer's 0..0.5 MPa band drawn), with
  the same marks.
- ``ankle``: the ankle's path in the sagittal plane (x forward, y up, hip at the origin) in the run
  phase, reference red dashed, measured blue, on equal axes.

Drawn with matplotlib's object API (``Figure``, no pyplot): no global state, so server threads may
draw at once. Long logs are decimated for drawing (at most :data:`MAX_POINTS` points a line, the
first and last kept); the numbers of the report never come from the decimated rows.
"""

from __future__ import annotations

import io
import json
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

MAX_POINTS = 4000
DPI = 160
MUSCLE_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
ALARM_COLOURS = {"high": "#c00000", "medium": "#b07000", "low": "#555555"}
FIGURES = ("angles", "pressures", "ankle")
CAPTIONS = {
    "angles": "Joint angles: reference (red, dashed) and measured (blue); orthosis angles in rad on the left, "
              "clinical flexion in degrees on the right. A<n>: live adjustments; !<n>: alarms; grey: approach "
              "and retreat.",
    "pressures": "Commanded muscle pressures; the safety layer keeps every command within 0..0.5 MPa.",
    "ankle": "Ankle path in the sagittal plane (metres from the hip joint, x forward, y up) during the run phase: "
             "reference (red, dashed) and measured (blue).",
}


def _keep(n: int) -> np.ndarray:
    if n <= MAX_POINTS:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, MAX_POINTS)).astype(int))


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=DPI, metadata={"Software": None})
    return buffer.getvalue()


def _phase_spans(t: np.ndarray, phase: np.ndarray | None) -> list[tuple[float, float, str]]:
    """(start, end, phase) of each stretch of rows outside the run phase."""
    if phase is None or len(t) == 0:
        return []
    starts = np.concatenate(([0], np.flatnonzero(phase[1:] != phase[:-1]) + 1))
    ends = np.concatenate((starts[1:] - 1, [len(t) - 1]))
    return [(float(t[a]), float(t[b]), str(phase[a])) for a, b in zip(starts, ends) if phase[a] != "run"]


def _marks(ax, data: dict, label: bool) -> None:
    """Adjustments and alarms on a time axis; labels on the top axis only."""
    seen: set[int] = set()
    for adj in data.get("adjustments") or []:
        if adj["mark"] in seen:
            continue
        seen.add(adj["mark"])
        ax.axvline(adj["time_s"], color="black", ls=":", lw=1.0)
        if label:
            ax.annotate(f"A{adj['mark']}", (adj["time_s"], 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, 2), textcoords="offset points", fontsize=7, va="bottom")
    for n, alarm in enumerate(data.get("alarms") or [], start=1):
        colour = ALARM_COLOURS.get(alarm.get("priority") or "", "#555555")
        ax.axvline(alarm["time_s"], color=colour, ls="-.", lw=1.0)
        if label:
            ax.annotate(f"!{n}", (alarm["time_s"], 1.0), xycoords=("data", "axes fraction"), xytext=(2, 2),
                        textcoords="offset points", fontsize=7, va="bottom", color=colour)


def _shade(ax, spans) -> None:
    for start, end, _name in spans:
        ax.axvspan(start, end, color="0.9", lw=0)


def _angles(log, data: dict, keep: np.ndarray, spans):
    from matplotlib.figure import Figure

    from controller.model.facts import HANGING_HIP_RAD

    fig = Figure(figsize=(7.2, 5.0))
    axes = fig.subplots(2, 1, sharex=True)
    t = log.time_s[keep]
    for ax, joint in zip(axes, ("hip", "knee")):
        _shade(ax, spans)
        ax.plot(t, log[f"{joint}_ref_rad"][keep], "r--", lw=1.2, label="reference")
        ax.plot(t, log[f"{joint}_rad"][keep], "b-", lw=0.9, label="measured")
        _marks(ax, data, label=joint == "hip")
        ax.set_ylabel("th1 [rad]" if joint == "hip" else "th2 [rad]")
        if joint == "hip":  # clinical hip flexion = pi/2 - th1 (docs/conventions.md)
            sec = ax.secondary_yaxis("right", functions=(lambda r: np.degrees(HANGING_HIP_RAD - r),
                                                         lambda d: HANGING_HIP_RAD - np.radians(d)))
            sec.set_ylabel("hip flexion [deg]")
        else:
            sec = ax.secondary_yaxis("right", functions=(np.degrees, np.radians))
            sec.set_ylabel("knee flexion [deg]")
        ax.text(0.01, 0.96, joint, transform=ax.transAxes, va="top", fontsize=8, fontweight="bold")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("session time [s]")
    fig.subplots_adjust(left=0.1, right=0.88, bottom=0.1, top=0.94, hspace=0.12)
    return fig


def _pressures(log, data: dict, keep: np.ndarray, spans):
    from matplotlib.figure import Figure

    from controller.model.facts import MUSCLE_NAMES

    fig = Figure(figsize=(7.2, 3.4))
    ax = fig.subplots()
    _shade(ax, spans)
    t = log.time_s[keep]
    for name, colour in zip(MUSCLE_NAMES, MUSCLE_COLOURS):
        ax.plot(t, log[f"p_cmd_{name}_mpa"][keep], color=colour, lw=0.9, label=name.replace("_", " "))
    ax.axhline(0.5, color="0.4", ls="--", lw=0.8)
    _marks(ax, data, label=True)
    ax.set_ylim(-0.02, 0.55)
    ax.set_xlabel("session time [s]")
    ax.set_ylabel("commanded pressure [MPa]")
    ax.legend(loc="upper right", fontsize=6.5, ncol=3)
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.1, right=0.97, bottom=0.15, top=0.92)
    return fig


def _ankle(log, links, run: np.ndarray):
    from matplotlib.figure import Figure

    from controller.model.kinematics import ankle_path_m

    rows = np.flatnonzero(run) if np.any(run) else np.arange(len(log))
    rows = rows[_keep(len(rows))]
    ref = ankle_path_m(links, log["hip_ref_rad"][rows], log["knee_ref_rad"][rows])
    meas = ankle_path_m(links, log["hip_rad"][rows], log["knee_rad"][rows])
    fig = Figure(figsize=(7.2, 3.6))
    ax = fig.subplots()
    ax.plot(ref[:, 0], ref[:, 1], "r--", lw=1.2, label="reference")
    ax.plot(meas[:, 0], meas[:, 1], "b-", lw=0.9, label="measured")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (forward) [m]")
    ax.set_ylabel("y (up) [m]")
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    fig.subplots_adjust(left=0.12, right=0.97, bottom=0.14, top=0.95)
    return fig


_CACHE: "OrderedDict[str, dict[str, bytes]]" = OrderedDict()
_CACHE_SIZE = 8
_CACHE_LOCK = threading.Lock()


def _cache_key(data: dict, fallback_links) -> str | None:
    """What the figures depend on: the log's and meta.json's contents (by their SHA-256), the marks
    and the fallback links. None when the data names no log hash (nothing is cached)."""
    sources = data.get("sources") or {}
    if "log.csv" not in sources:
        return None
    marks = [(a["time_s"], a["mark"]) for a in data.get("adjustments") or []]
    marks += [(a["time_s"], a.get("priority")) for a in data.get("alarms") or []]
    links = fallback_links.model_dump_json() if fallback_links is not None else ""
    return json.dumps([sources.get("log.csv"), sources.get("meta.json"), marks, links, DPI, MAX_POINTS])


def draw_figures(session_dir: str | Path, data: dict, fallback_links=None) -> dict[str, bytes]:
    """PNG bytes of each figure (:data:`FIGURES`), drawn from the session's log.csv; ``data`` is
    the report's data (its adjustments and alarms are marked on the time axes). The last few
    sessions' figures are kept in memory, keyed by the files' hashes (a page then its PDF draw once)."""
    key = _cache_key(data, fallback_links)
    with _CACHE_LOCK:
        if key is not None and key in _CACHE:
            _CACHE.move_to_end(key)
            return dict(_CACHE[key])
    out = _draw(Path(session_dir), data, fallback_links)
    if key is not None:
        with _CACHE_LOCK:
            _CACHE[key] = dict(out)
            while len(_CACHE) > _CACHE_SIZE:
                _CACHE.popitem(last=False)
    return out


def _draw(folder: Path, data: dict, fallback_links) -> dict[str, bytes]:
    from app.server.progress import LogUnreadable, read_session_log, run_rows, session_links

    from .data import ReportError, read_json_object

    try:
        log = read_session_log(folder)
    except LogUnreadable as error:
        raise ReportError(f"{folder / 'log.csv'}: {error}") from None
    if fallback_links is None:
        from controller.model.params import default_params

        fallback_links = default_params().links
    links = session_links(read_json_object(folder / "meta.json", []) or {}, fallback_links)
    keep = _keep(len(log))
    spans = _phase_spans(log.time_s, log.phase)
    out = {}
    for name, fig in (("angles", _angles(log, data, keep, spans)), ("pressures", _pressures(log, data, keep, spans)),
                      ("ankle", _ankle(log, links, run_rows(log)))):
        out[name] = _png(fig)
    return out


__all__ = ["CAPTIONS", "FIGURES", "draw_figures"]
