"""Live adjustment through the API, against a real ``airgait serve`` process (one for the module,
one short session of a patient whose hip range is narrower than the orthosis's):
POST /api/sessions/{id}/adjust accepted and refused (beyond the orthosis's range, beyond the
patient's, beyond the muscles, the controller's force, a boolean for a number, an unknown field,
guidance the controller has not, not running, no such session); what was accepted reaches the
reference at the time the loop reported and ramps in smoothly (log.csv: bounded jerk, no pressure
step, the phase kept through a speed change); a refused change changes nothing; every accepted
field is in events.jsonl (time, user, old, new) and in GET /api/sessions/{id}; the adjusted log
replays to the sensor noise."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

httpx = pytest.importorskip("httpx")

from tests.serverproc import ServerProcess, wait_run_phase, wait_status  # noqa: E402

from controller.analysis.replay import replay_log, replay_setup  # noqa: E402
from controller.control.adjust import RAMP_S  # noqa: E402
from controller.runtime.logs import read_log  # noqa: E402

F0 = 0.5  # Hz, the paper's amplitudes: hip 1.57 +- 0.4, knee 0.4 +- 0.4 rad
AMP, HIP_MEAN, KNEE_MEAN = 0.4, 1.57, 0.4
PATIENT_HIP_ROM = [1.07, 2.07]  # the orthosis's: pi/2 -/+ 0.6 = [0.971, 2.171]
# Loaded 2-core machine: the check and the hand-over take tens of ms idle (benchmarks/bench_adjust.py);
# the test allows what no load here has come near.
LATENCY_MARGIN_S = 1.5

REFUSALS = {  # name: (body, status, field, words in the message)
    "orthosis_range": ({"hip_amplitude_fraction": 1.6}, 422, "hip_amplitude_fraction",
                       "(beyond the orthosis's own range of motion)"),
    "patient_range": ({"hip_amplitude_fraction": 1.3}, 422, "hip_amplitude_fraction",
                      "(the range of motion of patient p-adj, 1.070 to 2.070 rad, narrower than the orthosis's)"),
    "muscle_capacity": ({"period_s": 0.2}, 422, "period_s", "muscles cannot produce the torque"),
    "controller_force": ({"base_force_n": 400.0}, 422, "base_force_n", "more than it can pull"),
    "boolean": ({"hip_amplitude_fraction": True}, 422, "hip_amplitude_fraction", "valid number"),
    "string": ({"period_s": "2.5"}, 422, "period_s", "valid number"),
    "unknown_field": ({"amplitude": 0.5}, 422, "amplitude", "unknown field"),
    "no_guidance": ({"guidance_fraction": 0.5}, 422, "guidance_fraction", "has no guidance"),
    "nothing": ({}, 422, None, "at least one field"),
}


def _post(client, sid, body):
    t0 = time.monotonic()
    r = client.post(f"/api/sessions/{sid}/adjust", json=body)
    return t0, r


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The session, what was asked of it and answered, and its files at the end."""
    out: dict = {"refused": {}, "accepted": []}
    with ServerProcess(tmp_path_factory.mktemp("adjust-sessions")) as server, \
            httpx.Client(base_url=server.base, headers=server.headers, timeout=20) as client:
        r = client.post("/api/patients", json={"id": "p-adj", "settings": {"hip_rom_rad": PATIENT_HIP_ROM}})
        assert r.status_code == 201, r.text
        r = client.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": F0},
                                               "duration_s": 7.0, "patient_id": "p-adj"})
        assert r.status_code == 201, r.text
        sid = out["sid"] = r.json()["id"]
        out["early"] = client.post(f"/api/sessions/{sid}/adjust", json={"hip_amplitude_fraction": 0.7})
        wait_run_phase(client, sid)
        for name, (body, *_) in REFUSALS.items():
            out["refused"][name] = client.post(f"/api/sessions/{sid}/adjust", json=body)
        out["settings_after_refusals"] = client.get(f"/api/sessions/{sid}").json()["settings"]
        time.sleep(1 / F0)  # a plain cycle in the log before the first change, to compare with
        out["accepted"].append(_post(client, sid, {"hip_amplitude_fraction": 0.7}))
        time.sleep(RAMP_S + 0.3)
        out["accepted"].append(_post(client, sid, {"period_s": 2.5, "base_force_n": 80.0}))
        out["running"] = client.get(f"/api/sessions/{sid}").json()
        out["done"] = wait_status(client, sid, ("completed", "stopped", "aborted", "interrupted"), 40.0)
        out["after"] = client.post(f"/api/sessions/{sid}/adjust", json={"hip_amplitude_fraction": 0.5})
        out["unknown"] = client.post("/api/sessions/no-such-session/adjust", json={"hip_amplitude_fraction": 0.5})
        out["final"] = client.get(f"/api/sessions/{sid}").json()
        out["events"] = client.get(f"/api/sessions/{sid}/events").json()
        out["meta"] = client.get(f"/api/sessions/{sid}/meta.json").json()
        out["schema"] = client.get("/openapi.json").json()
        out["folder"] = server.sessions_dir / sid
        out["log"] = read_log(out["folder"])
    return out


def test_the_session_ran_to_its_end(run):
    assert run["done"]["status"] == "completed", run["done"]


def test_before_the_run_phase_after_the_end_and_unknown_sessions_are_refused(run):
    assert run["early"].status_code == 409 and "run" in run["early"].json()["detail"]
    assert run["after"].status_code == 409 and "not running (it is completed)" in run["after"].json()["detail"]
    assert run["unknown"].status_code == 404


@pytest.mark.parametrize("name", REFUSALS)
def test_a_refused_change_names_the_field_and_the_reason(run, name):
    body, status, field, words = REFUSALS[name]
    r = run["refused"][name]
    assert r.status_code == status, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == (["body", field] if field else ["body"])
    assert detail["msg"].startswith(f"{field or 'body'}: ") and words in detail["msg"], detail["msg"]


def _accepted(run):
    out = []
    for t_send, r in run["accepted"]:
        assert r.status_code == 200, r.text
        out.append((t_send, r.json()))
    return out


def test_an_accepted_change_says_what_when_and_reaches_the_reference_in_time(run):
    (t1, first), (t2, second) = _accepted(run)
    assert first["accepted"] and first["user"] == "token"
    assert first["changes"] == [{"field": "hip_amplitude_fraction", "old": 1.0, "new": 0.7,
                                 "unit": "fraction of the set hip amplitude"}]
    assert [(c["field"], c["old"], c["new"]) for c in second["changes"]] == [("period_s", 2.0, 2.5),
                                                                               ("base_force_n", 60.0, 80.0)]
    assert second["settings"]["hip_amplitude_fraction"] == 0.7 and second["settings"]["period_s"] == 2.5
    for t_send, out in ((t1, first), (t2, second)):
        assert out["ramp_end_s"] - out["ramp_start_s"] == pytest.approx(RAMP_S) and RAMP_S <= 1.0
        # The loop computed the ramp's first sample after the request was sent, within the margin.
        assert 0.0 < out["reached_monotonic_s"] - t_send < LATENCY_MARGIN_S
        assert 0.0 < out["latency_s"] < LATENCY_MARGIN_S and out["check_s"] < out["latency_s"]


def _plain_hip(t, approach_s):
    return HIP_MEAN + AMP * np.sin(2 * np.pi * F0 * (t - approach_s))


def test_refusals_change_nothing_and_the_change_begins_where_the_loop_said(run):
    """Until the first accepted change the logged reference is the session's plain sine (nine
    refusals before it moved nothing), and it departs from it from the ramp's reported start."""
    assert run["settings_after_refusals"] == {"hip_amplitude_fraction": 1.0, "knee_amplitude_fraction": 1.0,
                                              "period_s": 2.0, "base_force_n": 60.0, "guidance_fraction": None,
                                              "guidance": None, "ramp_s": RAMP_S}
    log = run["log"]
    approach_s = run["meta"]["plan"]["approach_s"]
    (_, first), _ = _accepted(run)
    start = first["ramp_start_s"]
    t, hip = log.time_s, log["hip_ref_rad"]
    run_phase = log.phase == "run"
    before = run_phase & (t < start)
    assert np.sum(before) > 100 and np.max(np.abs(hip[before] - _plain_hip(t[before], approach_s))) < 1e-8
    within = run_phase & (t >= start) & (t <= start + 0.05)
    assert np.max(np.abs(hip[within] - _plain_hip(t[within], approach_s))) > 0.0  # moving from there on
    done = run_phase & (t >= start + RAMP_S) & (t < run["accepted"][1][1].json()["ramp_start_s"])
    assert np.max(np.abs(hip[done] - (HIP_MEAN + 0.7 * AMP * np.sin(2 * np.pi * F0 * (t[done] - approach_s))))) < 1e-8


def test_the_ramps_are_smooth_in_the_log(run):
    log = run["log"]
    h = float(np.median(np.diff(log.time_s)))
    # The jerk bound (docs/runtime.md) for these changes, computed here: the hip's amplitude by
    # 0.3 of 0.4 rad, then the speed from 1 to 0.8 (period 2 -> 2.5 s), on the 0.5 Hz sine.
    w = 2 * np.pi * F0
    b0, b1, b2, b3 = AMP, AMP * w, AMP * w ** 2, AMP * w ** 3
    c1, c2, c3 = 15 / 8 / RAMP_S, 10 / math.sqrt(3) / RAMP_S ** 2, 60 / RAMP_S ** 3
    a1, a2, a3 = 0.3 * c1, 0.3 * c2, 0.3 * c3
    s1, s2 = 0.2 * c1, 0.2 * c2
    bound = max(a3 * b0 + 3 * a2 * b1 + 3 * a1 * b2 + b3,  # the amplitude's ramp at speed 1
                b3 + 3 * b2 * s1 + b1 * s2)  # the speed's ramp at amplitude <= 1
    run_rows = log.phase == "run"
    for column in ("hip_ref_rad", "knee_ref_rad"):
        q = log[column][run_rows]
        assert np.max(np.abs(np.diff(q, 3))) / h ** 3 <= bound + 0.1, column
    # No pressure step: per period, during the ramps, within twice the plain motion's largest
    # (the cycle before the first change); a step of 0.3 of the hip's amplitude or of 20 N
    # would be several times that in one period.
    (_, first), (_, second) = _accepted(run)
    t = log.time_s[1:]
    dp = np.max(np.abs(np.diff(log.commands_mpa, axis=0)), axis=1)
    ramps = np.zeros_like(t, dtype=bool)
    for out in (first, second):
        ramps |= (t >= out["ramp_start_s"]) & (t <= out["ramp_end_s"])
    plain = (log.phase[1:] == "run") & (t < first["ramp_start_s"]) & (t > first["ramp_start_s"] - 2.0)
    assert np.sum(plain) > 100 and np.max(dp[ramps]) <= 2.0 * np.max(dp[plain])


def test_the_phase_is_kept_through_the_speed_change(run):
    log = run["log"]
    approach_s = run["meta"]["plan"]["approach_s"]
    _, (_, second) = _accepted(run)
    start, f1 = second["ramp_start_s"], 1 / 2.5
    after = (log.phase == "run") & (log.time_s >= start + RAMP_S)
    t = log.time_s[after]
    # The phase [cycles]: f0 to the change, the speeds' mean over the minimum-jerk ramp, f1 after.
    phase = F0 * (start - approach_s) + RAMP_S * (F0 + f1) / 2 + f1 * (t - start - RAMP_S)
    expected = HIP_MEAN + 0.7 * AMP * np.sin(2 * np.pi * phase)
    assert np.sum(after) > 50 and np.max(np.abs(log["hip_ref_rad"][after] - expected)) < 1e-8


def test_every_accepted_field_is_in_the_events_file_and_the_session(run):
    (_, first), (_, second) = _accepted(run)
    lines = [json.loads(line) for line in (run["folder"] / "events.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["user"], e["field"], e["old"], e["new"]) for e in lines] == [
        ("adjust", "token", "hip_amplitude_fraction", 1.0, 0.7), ("adjust", "token", "period_s", 2.0, 2.5),
        ("adjust", "token", "base_force_n", 60.0, 80.0)]
    assert [e["time_s"] for e in lines] == [first["ramp_start_s"], second["ramp_start_s"], second["ramp_start_s"]]
    assert all(e["ramp_s"] == RAMP_S and e["ramp_end_s"] == pytest.approx(e["time_s"] + RAMP_S) for e in lines)
    assert run["events"]["events"] == lines and run["events"]["skipped"] == []
    assert len(run["running"]["adjustments"]) == 3 and run["running"]["settings"]["base_force_n"] == 80.0
    assert run["final"]["adjustments"] == lines and run["final"]["settings"]["period_s"] == 2.5
    meta = run["meta"]["adjustments"]
    assert meta["count"] == 2 and meta["final"]["hip_amplitude_fraction"] == 0.7
    assert [c["time_s"] for c in meta["changes"]] == [first["ramp_start_s"], second["ramp_start_s"]]


def test_the_adjusted_session_replays_to_the_sensor_noise(run):
    log = run["log"]
    setup = replay_setup(log)
    rmse = replay_log(log, setup.params, [setup.effects]).rmse_rad[0]
    assert rmse[0] < 0.006 and rmse[1] < 0.006, rmse


def test_the_route_is_in_the_schema_with_its_statuses(run):
    op = run["schema"]["paths"]["/api/sessions/{session_id}/adjust"]["post"]
    assert {"200", "401", "404", "409", "422"} <= set(op["responses"])
    body = run["schema"]["components"]["schemas"]["AdjustRequest"]
    assert body["additionalProperties"] is False
