"""Session events: ``events.jsonl`` beside log.csv (docs/formats.md, "Session events").

One JSON object a line, in time order, written as it happens: ``time_s`` (session time, as in
log.csv), ``kind`` (:data:`EVENT_KINDS`), ``user``, and what the kind carries (``adjust``:
``field``, ``old``, ``new``; ``alarm``: ``priority``, ``code``, ``text``; any other key a writer
adds). A reader ignores keys it does not know.

:class:`EventWriter` appends each event as one whole line in a single ``write`` on a file opened
``O_APPEND`` (several writers, threads or processes, never interleave within a line) and, with
``sync`` (the default), syncs it to disk before it returns: an event whose ``append`` returned
survives a ``kill -9`` of the writer and a power cut. It never runs on the control loop's thread
(the loop never waits on the disk): the server writes the events it decides (adjustments), others
from their own threads. :func:`read_events` is tolerant: no file is no events; a last line cut
short by a crash, or a damaged line, is skipped (:func:`scan_events` says which and why).
"""

from __future__ import annotations

import json
import math
import os
import threading
from pathlib import Path
from typing import Any

EVENTS_NAME = "events.jsonl"
EVENT_KINDS: tuple[str, ...] = ("adjust", "alarm", "ack", "silence", "stop", "emergency_stop", "handover", "reset",
                                "note")
ALARM_PRIORITIES: tuple[str, ...] = ("high", "medium", "low")


class EventError(ValueError):
    """An event that cannot be written as asked; the message says what is wrong."""


def _finite(value: Any) -> Any:
    """JSON-ready: non-finite floats become null (the file is always strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def event_record(kind: str, time_s: float, user: str, **fields: Any) -> dict:
    """The event as written: ``time_s``, ``kind``, ``user`` first, then ``fields``. Raises
    EventError for an unknown kind, a time that is not a finite number, an empty user, or a
    field that JSON cannot hold."""
    if kind not in EVENT_KINDS:
        raise EventError(f"kind: '{kind}' is not an event kind ({', '.join(EVENT_KINDS)})")
    if isinstance(time_s, bool) or not isinstance(time_s, (int, float)) or not math.isfinite(time_s):
        raise EventError(f"time_s: {time_s!r} is not a session time (a finite number of seconds)")
    if not isinstance(user, str) or not user:
        raise EventError(f"user: {user!r} is not a user name")
    clash = {"time_s", "kind", "user"} & set(fields)
    if clash:
        raise EventError(f"{', '.join(sorted(clash))}: given twice")
    if kind == "alarm" and fields.get("priority") not in ALARM_PRIORITIES:
        raise EventError(f"priority: an alarm is {', '.join(ALARM_PRIORITIES)}, got {fields.get('priority')!r}")
    record = {"time_s": float(time_s), "kind": kind, "user": user, **_finite(fields)}
    try:
        json.dumps(record, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise EventError(f"event {kind}: {error}") from None
    return record


class EventWriter:
    """Appends events to one session's ``events.jsonl`` (created if missing). Thread-safe."""

    def __init__(self, path: str | Path, sync: bool = True) -> None:
        self.path = Path(path)
        self.sync = bool(sync)
        self._lock = threading.Lock()
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def append(self, kind: str, time_s: float, user: str, **fields: Any) -> dict:
        """Write one event (one line, then a sync to disk with ``sync``); returns the record."""
        record = event_record(kind, time_s, user, **fields)
        line = (json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
        with self._lock:
            if self._fd is None:
                raise EventError(f"{self.path} is closed")
            written = os.write(self._fd, line)
            if written != len(line):  # a full disk: say so, the line is incomplete
                raise OSError(f"writing {self.path}: {written} of {len(line)} bytes written")
            if self.sync:
                os.fsync(self._fd)
        return record

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    def __enter__(self) -> "EventWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def append_event(path: str | Path, kind: str, time_s: float, user: str, sync: bool = True, **fields: Any) -> dict:
    """One event to the file at ``path`` (opened and closed for it)."""
    with EventWriter(path, sync=sync) as writer:
        return writer.append(kind, time_s, user, **fields)


def scan_events(path: str | Path) -> tuple[list[dict], list[str]]:
    """(the events, in file order; what was skipped and why: one line each). A folder is read as
    the session folder holding ``events.jsonl``; no file: no events."""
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
    for no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        last = no == len(lines)  # no newline after it: a write cut short
        try:
            item = json.loads(line.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            skipped.append(f"line {no}: {'cut short (the writer stopped mid-line)' if last else 'not JSON'}")
            continue
        if not isinstance(item, dict):
            skipped.append(f"line {no}: not a JSON object")
            continue
        if not isinstance(item.get("kind"), str) or isinstance(item.get("time_s"), bool) \
                or not isinstance(item.get("time_s"), (int, float)):
            skipped.append(f"line {no}: no kind or time_s")
            continue
        events.append(item)
    return events, skipped


def read_events(path: str | Path, kind: str | None = None) -> list[dict]:
    """The events of a session (its folder or its ``events.jsonl``), of one ``kind`` if given;
    damaged lines skipped (:func:`scan_events`)."""
    events, _ = scan_events(path)
    return events if kind is None else [e for e in events if e["kind"] == kind]
