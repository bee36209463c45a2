"""A tolerant reader of a session's ``events.jsonl`` (docs/formats.md, "Session events").

TO BE REPLACED by ``controller.runtime.events.scan_events`` when branch issue17adjust (which
adds the writer and its reader) is merged: same signature and the same tolerance, so the swap is
the import in :mod:`app.reports.data` and deleting this file. tests/test_reports.py compares the
two on one file when both exist.

One JSON object a line, in time order: ``time_s`` (session time, as log.csv's), ``kind`` and
``user``, plus per kind ``field``/``old``/``new`` (adjust), ``priority``/``code``/``text``
(alarm). A reader ignores keys it does not know; a last line cut short by a crash, a line that is
not a JSON object, or one without ``kind`` and a numeric ``time_s`` is skipped and said.
"""

from __future__ import annotations

import json
from pathlib import Path

EVENTS_NAME = "events.jsonl"


def scan_events(path: str | Path) -> tuple[list[dict], list[str]]:
    """(the events in file order; one line per skipped line saying why). ``path`` is the session
    folder or its events file; no file is no events."""
    path = Path(path)
    if path.is_dir():
        path = path / EVENTS_NAME
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return [], []
    events: list[dict] = []
    skipped: list[str] = []
    lines = raw.split(b"\n")
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        last = number == len(lines)  # no newline after it: a write cut short
        try:
            item = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            skipped.append(f"line {number}: {'cut short (the writer stopped mid-line)' if last else 'not JSON'}")
            continue
        if not isinstance(item, dict):
            skipped.append(f"line {number}: not a JSON object")
            continue
        time_s = item.get("time_s")
        if not isinstance(item.get("kind"), str) or isinstance(time_s, bool) or not isinstance(time_s, (int, float)):
            skipped.append(f"line {number}: no kind or time_s")
            continue
        events.append(item)
    return events, skipped
