"""What a report says, in order, independent of the medium: sections of blocks the HTML and the
PDF renderers draw. Every number is formatted here (:mod:`app.reports.fmt`), once, so the page and
the PDF cannot say different things.

Blocks (plain tuples, so a renderer is a ``match`` over four shapes):

- ``("para", text)`` a paragraph; ``("text", text)`` preformatted text (a note, an addendum);
- ``("kv", [(label, value), ...])`` a two-column table of facts;
- ``("table", header, rows)`` a table, every cell text;
- ``("figure", name, caption)`` one of :data:`app.reports.figures.FIGURES`.

A section with ``page_break`` starts on a new page when printed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from . import fmt
from .data import ADJUST_FIELDS, JOINTS

VERDICT_WORDS = {
    "no_discrepancy": "no discrepancy: the model explains the session to the sensor noise",
    "explained": "explained: the findings below account for what the model got wrong",
    "partly_explained": "partly explained: the findings account for part of what the model got wrong",
    "unexplained": "unexplained: a discrepancy none of the catalogue's causes accounts for",
}
MEANING_WORDS = {
    "reviewed": "reviewed: I have reviewed this report",
    "approved": "approved: I approve this report",
    "author": "author of this addendum",
}


@dataclass
class Section:
    title: str
    blocks: list[tuple] = field(default_factory=list)
    page_break: bool = False


def is_hash(text) -> bool:
    """A SHA-256 in hex (printed in a monospaced face, broken anywhere)."""
    text = str(text)
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)


def title_line(data: dict) -> str:
    patient = f", patient {data['patient_id']}" if data.get("patient_id") else ""
    return f"Session report {data['session_id']}{patient}"


def status_line(entries: list[dict]) -> str:
    """DRAFT, or who signed (and how many addenda)."""
    signatures = [e for e in entries if e["kind"] == "signature"]
    if not signatures:
        return "DRAFT: not signed"
    first = signatures[0]
    addenda = sum(1 for e in entries if e["kind"] == "addendum")
    more = f"; {addenda} addend{'um' if addenda == 1 else 'a'}" if addenda else ""
    return (f"SIGNED ({first['meaning']}) by {first['display_name']} on {fmt.clock(first['time_utc'])}{more}")


def _session(data: dict) -> Section:
    s, st = data["session"], data["settings"]
    status = s["status"] + (f" ({s['reason']})" if s.get("reason") else "")
    device = st["device"]
    device_text = device.get("kind") or fmt.DASH
    if device.get("address"):
        device_text += f" at {device['address']}"
    if device.get("seed") is not None and device.get("kind") == "simulator":
        device_text += f", seed {device['seed']}"
    if device.get("effects"):
        device_text += f", effects {' '.join(device['effects'])}"
    return Section("Session", [("kv", [
        ("Patient (pseudonymous id)", data.get("patient_id") or "not recorded (a session outside the server)"),
        ("Session", data["session_id"]),
        ("Started", fmt.clock(s.get("start_time"))),
        ("Ended", fmt.clock(s.get("end_time"))),
        ("How it ended", status),
        ("Session time (approach, run, retreat)", fmt.seconds(s.get("session_time_s"))),
        ("Run phase", fmt.seconds(s.get("run_s"))),
        ("Device", device_text),
        ("Software", f"airgait {st.get('software') or fmt.DASH}"),
    ])])


def _trajectory_rows(st: dict) -> list[tuple[str, str]]:
    traj = st["trajectory"]
    rows = [("Trajectory", traj.get("kind") or fmt.DASH)]
    if traj.get("frequency_hz") is not None:
        cycle = fmt.seconds(traj.get("period_s"))
        rows.append(("Frequency", f"{fmt.number(traj['frequency_hz'], 'Hz')} (cycle {cycle})"))
    elif traj.get("period_s") is not None:
        rows.append(("Cycle period", fmt.seconds(traj["period_s"])))
    for key in ("file", "recording_id"):
        if traj.get(key):
            rows.append(("Recording" if key == "recording_id" else "Recorded file", traj[key]))
    for joint in JOINTS:
        mean, amp = traj.get(f"{joint}_mean_rad"), traj.get(f"{joint}_amplitude_rad")
        if mean is not None:
            rows.append((f"{joint.capitalize()} mean", fmt.angle(joint, mean)))
        if amp is not None:
            rows.append((f"{joint.capitalize()} amplitude", fmt.angle_error(amp)))
    if traj.get("transition_s") is not None:
        rows.append(("Transition", fmt.seconds(traj["transition_s"])))
    return rows


def _settings(data: dict) -> Section:
    st = data["settings"]
    ctrl = st["controller"]
    lag = {True: " with lag compensation", False: ""}.get(ctrl.get("lag_compensation"), "")
    params = st["params"]
    return Section("Settings", [("kv", _trajectory_rows(st) + [
        ("Controller", f"{ctrl.get('name') or fmt.DASH}{lag}"),
        ("Base (co-contraction) force", fmt.number(ctrl.get("base_force_n"), "N")),
        ("Planned duration", fmt.seconds(st.get("planned_duration_s"))),
        ("Control rate", fmt.number(st.get("rate_hz"), "Hz")),
        ("Parameter file", params.get("file") or fmt.DASH),
        ("Parameter hash", params.get("hash") or fmt.DASH),
    ])])


def adjustment_value(field_name: str, value) -> str:
    if fmt.finite(value) is not None:
        return fmt.quantity(field_name, value)
    return fmt.DASH if value is None else str(value)


def _adjustments(data: dict) -> Section:
    rows = data.get("adjustments") or []
    if not rows:
        return Section("Live adjustments", [("para", "None: the session ran on its settings throughout.")])
    table = [[f"A{r['mark']}", fmt.seconds(r["time_s"]), r.get("user") or fmt.DASH,
              ADJUST_FIELDS.get(r["field"], r["field"]),
              f"{adjustment_value(r['field'], r['old'])} \u2192 {adjustment_value(r['field'], r['new'])}",
              fmt.seconds(r.get("ramp_s"))] for r in rows]
    return Section("Live adjustments", [
        ("para", "Each change ramped in from the time given (session time, as on the figures' time axis)."),
        ("table", ["", "Time", "By", "Setting", "Old \u2192 new", "Ramp"], table)])


def _tracking(data: dict) -> Section:
    m = data.get("metrics")
    if not m:
        return Section("Tracking", [("para", "No tracking metrics: the run phase has fewer than 4 samples.")])
    rows = [[joint, fmt.angle_error(m["rmse_rad"][joint]), fmt.angle_error(m["max_error_rad"][joint]),
             fmt.milliseconds(m["delay_s"][joint])] for joint in JOINTS]
    source = ("recorded by the session (meta.json)" if m["source"] == "meta.json"
              else "computed from the log (meta.json has none)")
    return Section("Tracking", [
        ("table", ["Joint", "RMSE", "Largest error", "Delay"], rows),
        ("kv", [("Ankle error (RMSE)", fmt.millimetres(m.get("ankle_rmse_m"))),
                ("Ankle error (largest)", fmt.millimetres(m.get("ankle_max_m"))),
                ("Ankle path deviation from the reference path", fmt.millimetres(m.get("ankle_path_deviation_m"))),
                ("Time a muscle could not deliver its force",
                 f"{fmt.seconds(m.get('saturation_s'))} ({fmt.percent(m.get('saturation_fraction'))})"),
                ("Samples", str(m.get("samples")) if m.get("samples") is not None else fmt.DASH)]),
        ("para", f"Over the run phase after settling; {source}. Delay: the lag of the measured angle behind "
                 f"the reference (cross-correlation).")])


def _rom(data: dict) -> Section:
    rom = data.get("rom")
    if not rom:
        return Section("Range of motion reached", [("para", "No run phase in the log.")])
    rows = [[joint, fmt.angle_range(joint, rom[joint]["reached_rad"]),
             fmt.angle_range(joint, rom[joint]["reference_rad"]),
             f"{fmt.angle_error(rom[joint]['excursion_rad'])}, {fmt.percent(rom[joint]['excursion_fraction'], 0)}"]
            for joint in JOINTS]
    return Section("Range of motion reached", [
        ("table", ["Joint", "Measured range", "Reference range", "Excursion (of the reference's)"], rows),
        ("para", "Least and greatest measured angle of the run phase; clinical flexion in degrees.")])


def _alarms(data: dict) -> Section:
    blocks: list[tuple] = []
    alarms = data.get("alarms") or []
    if alarms:
        rows = []
        for n, a in enumerate(alarms, start=1):
            ack = a.get("ack")
            acked = f"{ack.get('user') or fmt.DASH} at {fmt.seconds(ack['time_s'])}" if ack else "not acknowledged"
            rows.append([f"!{n}", fmt.seconds(a["time_s"]), a.get("priority") or fmt.DASH, a.get("code") or fmt.DASH,
                         a.get("text") or fmt.DASH, acked])
        blocks.append(("table", ["", "Time", "Priority", "Code", "Alarm", "Acknowledged"], rows))
    else:
        blocks.append(("para", "No alarm was raised."))
    events = data.get("events") or []
    if events:
        blocks.append(("table", ["Time", "Event", "By", "Detail"],
                       [[fmt.seconds(e["time_s"]), e["kind"].replace("_", " "), e.get("user") or fmt.DASH,
                         e.get("text") or ""] for e in events]))
    return Section("Alarms and events", blocks)


def _finding_rows(diag: dict) -> list[list[str]]:
    rows = []
    for f in diag["findings"]:
        estimate = "; ".join(f"{fmt.quantity_name(k)} {fmt.quantity(k, v)}" for k, v in f["estimate"].items())
        interval = "; ".join(f"{fmt.quantity(k, lo)} .. {fmt.quantity(k, hi)}" for k, (lo, hi) in f["interval"].items())
        rows.append([f.get("cause") or fmt.DASH, f.get("where") or fmt.DASH, estimate or fmt.DASH,
                     interval or "not estimated", fmt.number(f.get("gain_percent"), "%")])
    return rows


def _diagnosis(data: dict) -> Section:
    diag = data.get("diagnosis")
    if not diag:
        return Section("Diagnosis", [("para", "Not run for this session.")])
    blocks: list[tuple] = [("kv", [("Verdict", VERDICT_WORDS.get(diag["verdict"], diag["verdict"]))])]
    if diag.get("summary"):
        blocks.append(("para", diag["summary"]))
    if diag["findings"]:
        blocks.append(("table", ["Cause", "Where", "Estimate", "Interval", "Held-out gain"], _finding_rows(diag)))
    nominal, extended = diag.get("rmse_nominal_rad"), diag.get("rmse_extended_rad")
    if nominal and extended:
        blocks.append(("table", ["Joint", "Held-out RMSE, nominal model", "With the findings"],
                       [[j, fmt.angle_error(nominal.get(j)), fmt.angle_error(extended.get(j))] for j in JOINTS]))
    for note in diag.get("notes") or []:
        blocks.append(("para", note))
    return Section("Diagnosis", blocks)


def _figures(_data: dict) -> list[Section]:
    from .figures import CAPTIONS

    return [Section("Joint angles", [("figure", "angles", CAPTIONS["angles"])], page_break=True),
            Section("Muscle pressures", [("figure", "pressures", CAPTIONS["pressures"])]),
            Section("Ankle path", [("figure", "ankle", CAPTIONS["ankle"])])]


def _note(data: dict) -> Section:
    note = data.get("note")
    if not note or not note.get("text"):
        return Section("Therapist's note", [("para", "No note.")])
    by = note.get("display_name") or note.get("user")
    blocks: list[tuple] = [("text", note["text"])]
    if by:
        blocks.append(("para", f"Written by {by} on {fmt.clock(note.get('updated_utc'))}."))
    return Section("Therapist's note", blocks)


def signature_text(entry: dict) -> str:
    meaning = MEANING_WORDS.get(entry.get("meaning") or "author", entry.get("meaning"))
    return (f"Signed by {entry['display_name']} (user {entry['user']}) on {fmt.clock(entry['time_utc'])}; "
            f"meaning: {meaning}.")


def _signatures(entries: list[dict]) -> list[Section]:
    signatures = [e for e in entries if e["kind"] == "signature"]
    addenda = [e for e in entries if e["kind"] == "addendum"]
    out = [Section("Signature", [("para", signature_text(e)) for e in signatures]
                   or [("para", "Not signed: this is a draft. A signed report is locked; changes are then "
                                "dated addenda, each signed.")])]
    if addenda:
        blocks: list[tuple] = []
        for n, e in enumerate(addenda, start=1):
            blocks += [("para", f"Addendum {n}, {fmt.clock(e['time_utc'])}:"), ("text", e["text"]),
                       ("para", signature_text(e))]
        out.append(Section("Addenda", blocks))
    return out


def _files(data: dict) -> Section:
    blocks: list[tuple] = [("table", ["File", "SHA-256"], [[k, v] for k, v in data.get("sources", {}).items()]),
                           ("kv", [("Content fingerprint (SHA-256)", data.get("content_sha256") or fmt.DASH)])]
    for problem in data.get("problems") or []:
        blocks.append(("para", f"Note on the files: {problem}"))
    return Section("Made from", blocks)


def document(data: dict, entries: list[dict] | None = None) -> list[Section]:
    """The report's sections, in order. ``entries``: the signature record's entries that belong in
    this rendering (signatures and addenda up to its version), oldest first."""
    entries = entries or []
    return [_session(data), _settings(data), _adjustments(data), _tracking(data), _rom(data), _alarms(data),
            _diagnosis(data), *_figures(data), _note(data), *_signatures(entries), _files(data)]
