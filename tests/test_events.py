"""Session events (controller/runtime/events.py, docs/formats.md "Session events"): one JSON object
a line, appended and synced as it happens; survives kill -9 of its writer up to the last line
written; read back tolerantly (a cut last line, damage, unknown keys)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from controller.runtime.events import (EVENTS_NAME, EventError, EventWriter, append_event, event_record,
                                       read_events, scan_events)


def test_events_are_lines_of_json_in_the_order_written(tmp_path):
    path = tmp_path / EVENTS_NAME
    with EventWriter(path) as writer:
        writer.append("adjust", 3.25, "token", field="period_s", old=2.0, new=2.5, ramp_s=0.8)
        writer.append("alarm", 4.0, "system", priority="high", code="link_lost", text="the rig's link is lost")
    append_event(path, "note", 5.5, "ann", text="patient tired")
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and all(json.loads(line) for line in lines)
    events = read_events(tmp_path)  # the session folder, or the file
    assert [e["kind"] for e in events] == ["adjust", "alarm", "note"]
    assert events[0] == {"time_s": 3.25, "kind": "adjust", "user": "token", "field": "period_s", "old": 2.0,
                         "new": 2.5, "ramp_s": 0.8}
    assert read_events(path, "alarm")[0]["priority"] == "high"
    assert read_events(tmp_path / "nothing-here") == []


@pytest.mark.parametrize("args, kwargs, field", [
    (("jump", 1.0, "token"), {}, "kind"),
    (("adjust", math.nan, "token"), {}, "time_s"),
    (("adjust", True, "token"), {}, "time_s"),
    (("adjust", 1.0, ""), {}, "user"),
    (("alarm", 1.0, "system"), {"priority": "urgent"}, "priority"),
    (("note", 1.0, "ann"), {"text": object()}, "note"),
])
def test_a_bad_event_is_refused_naming_what(args, kwargs, field):
    with pytest.raises(EventError) as info:
        event_record(*args, **kwargs)
    assert field in str(info.value)


def test_non_finite_values_are_written_as_null(tmp_path):
    record = append_event(tmp_path / EVENTS_NAME, "adjust", 1.0, "token", field="x", old=math.inf, new=[1.0, math.nan])
    assert record["old"] is None and record["new"] == [1.0, None]
    assert json.loads((tmp_path / EVENTS_NAME).read_text()) == record


def test_the_reader_skips_a_cut_last_line_and_damage_and_keeps_unknown_keys(tmp_path):
    path = tmp_path / EVENTS_NAME
    path.write_bytes(b'{"time_s": 1.0, "kind": "adjust", "user": "token", "future_key": {"a": 1}}\n'
                     b'not json at all\n'
                     b'[1, 2]\n'
                     b'{"kind": "note"}\n'
                     b'\n'
                     b'{"time_s": 2.0, "kind": "note", "user": "ann"}\n'
                     b'{"time_s": 3.0, "kind": "al')  # a writer killed mid-line
    events, skipped = scan_events(path)
    assert [e["time_s"] for e in events] == [1.0, 2.0] and events[0]["future_key"] == {"a": 1}
    assert skipped == ["line 2: not JSON", "line 3: not a JSON object", "line 4: no kind or time_s",
                       "line 7: cut short (the writer stopped mid-line)"]


def test_writers_in_threads_never_interleave_within_a_line(tmp_path):
    path = tmp_path / EVENTS_NAME
    writer = EventWriter(path, sync=False)

    def write(user):
        for k in range(200):
            writer.append("note", float(k), user, text="x" * 500)

    threads = [threading.Thread(target=write, args=(f"user{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    writer.close()
    events, skipped = scan_events(path)
    assert len(events) == 800 and skipped == []


_WRITER = """
import sys
from controller.runtime.events import EventWriter
w = EventWriter(sys.argv[1])
k = 0
while True:
    w.append("note", float(k), "token", text="line %d" % k)
    print(k, flush=True)
    k += 1
"""


def test_every_event_written_survives_a_kill_9_of_its_writer(tmp_path):
    path = tmp_path / EVENTS_NAME
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        confirmed = -1
        for line in proc.stdout:  # each number is printed after its append returned
            confirmed = int(line)
            if confirmed >= 30:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    events, skipped = scan_events(path)
    assert len(events) >= confirmed + 1
    assert [e["time_s"] for e in events] == [float(k) for k in range(len(events))]
    assert len(skipped) <= 1  # at most the line being written at the kill
