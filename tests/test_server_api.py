"""The session server's API, in process (httpx through Starlette's TestClient, lifespan on).

One app (and so one loop process) serves the module; sessions are short (1-3 s).
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from app.server import create_app  # noqa: E402
from app.server.store import INDEX_NAME, Store  # noqa: E402
from tests.serverproc import wait_status  # noqa: E402
from controller.model.params import default_params  # noqa: E402
from controller.runtime.logs import REQUIRED_COLUMNS, read_log  # noqa: E402

TOKEN = "test-token-abcdefghijklmnop"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WALK = Path(__file__).resolve().parents[1] / "controller" / "data" / "default_walk.csv"


@pytest.fixture(scope="module")
def sessions_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("sessions")


@pytest.fixture(scope="module")
def client(sessions_dir):
    app = create_app(sessions_dir, token=TOKEN, allowed_hosts=("testserver",))
    with TestClient(app, headers=AUTH) as c:
        yield c


@pytest.fixture(scope="module")
def anon(client):
    """The same app, no credentials."""
    return TestClient(client.app)


def wait_idle(client):
    client.app.state.manager.wait_idle(15.0)


def routes(app):
    """(method, path with ids filled in) for every route of the schema."""
    out = []
    for path, item in app.openapi()["paths"].items():
        for method in item:
            out.append((method.upper(), path.replace("{session_id}", "x1").replace("{patient_id}", "p1")))
    return out


# --------------------------------------------------------------------------------- access
def test_every_api_route_needs_the_token(client, anon):
    checked = 0
    for method, path in routes(client.app):
        if (method, path) == ("GET", "/api/health"):
            assert anon.get(path).status_code == 200
            continue
        assert anon.request(method, path).status_code == 401, (method, path)
        r = anon.request(method, path, headers={"Authorization": "Bearer wrong-token"})
        assert r.status_code == 401, (method, path)
        assert r.json()["detail"]
        checked += 1
    assert checked >= 14
    with pytest.raises(Exception):
        with anon.websocket_connect("/api/live") as ws:
            ws.receive_json()


def test_host_and_origin_must_be_the_servers(client):
    assert client.get("/api/orthosis", headers={"Host": "evil.example:8000"}).status_code == 400
    assert client.get("/api/health", headers={"Host": "rebind.attacker.test"}).status_code == 400
    assert client.get("/api/orthosis", headers={"Origin": "http://evil.example"}).status_code == 403
    assert client.post("/api/stop", headers={"Origin": "null"}).status_code == 403
    assert client.get("/api/orthosis", headers={"Origin": "http://testserver"}).status_code == 200
    with pytest.raises(Exception):
        with client.websocket_connect("/api/live", headers={**AUTH, "Origin": "http://evil.example"}) as ws:
            ws.receive_json()


def test_token_traded_for_a_strict_httponly_cookie(anon):
    r = anon.get(f"/?token={TOKEN}", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/"  # the token leaves the address bar
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie.replace("Strict", "strict")
    assert TOKEN not in cookie
    name, value = cookie.split(";")[0].split("=", 1)
    fresh = TestClient(anon.app)
    assert fresh.get("/api/orthosis", cookies={name: value}).status_code == 200
    assert fresh.get("/api/orthosis", cookies={name: value[:-1] + "0"}).status_code == 401
    assert anon.get("/?token=wrong", follow_redirects=False).status_code == 401


# ------------------------------------------------------------------------------ lifecycle
def test_session_lifecycle_live_stream_log_and_meta(client, sessions_dir, tmp_path):
    wait_idle(client)
    r = client.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5}, "duration_s": 2.0,
                                           "notes": "lifecycle"})
    assert r.status_code == 201, r.text
    body = r.json()
    sid = body["id"]
    assert body["status"] in ("pending", "running") and r.headers["location"] == f"/api/sessions/{sid}"
    assert body["links"]["log"] == f"/api/sessions/{sid}/log.csv"
    # A second session on the busy device.
    busy = client.post("/api/sessions", json={"duration_s": 1.0})
    assert busy.status_code == 409 and sid in busy.json()["detail"]
    running = wait_status(client, sid, ("running",))
    assert running["status"] == "running"
    with client.websocket_connect("/api/live") as ws:
        msgs = [ws.receive_json() for _ in range(10)]
    states = [m for m in msgs if m["type"] == "state"]
    assert states and all(m["session_id"] == sid for m in states)
    seqs = [m["seq"] for m in states]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # newest first, never an older one
    assert all(len(m["pressure_mpa"]) == 6 and all(0.0 <= p <= 0.5 for p in m["pressure_mpa"]) for m in states)
    # The log while it runs: whole lines only.
    partial = client.get(f"/api/sessions/{sid}/log.csv")
    assert partial.status_code == 200 and partial.text.endswith("\n")
    assert int(partial.headers["content-length"]) == len(partial.content)
    done = wait_status(client, sid, ("completed", "stopped", "aborted"))
    assert done["status"] == "completed", done
    assert done["metrics"]["rmse_hip_rad"] < 0.2
    timing = done["timing"]
    log_text = client.get(f"/api/sessions/{sid}/log.csv").text
    (tmp_path / "log.csv").write_text(log_text)
    log = read_log(tmp_path / "log.csv")
    assert timing["lateness"]["periods"] == len(log) and "realtime" in timing["realtime"]
    assert all(c in log.columns for c in REQUIRED_COLUMNS)
    run = log.time_s[log.phase == "run"]
    # 2 s at 200 Hz: 401 samples of the run phase, between the approach from rest and the retreat.
    assert len(run) == 401 and run[-1] - run[0] == pytest.approx(2.0)
    assert log.phase[0] == "approach" and log.phase[-1] == "retreat"
    meta = client.get(f"/api/sessions/{sid}/meta.json").json()
    assert meta["format"] == "airgait-session/1" and meta["ended"] == "completed" and meta["session_id"] == sid
    assert (sessions_dir / sid / "session.json").exists()
    listed = client.get("/api/sessions", params={"status": "completed"}).json()
    assert sid in [s["id"] for s in listed["items"]] and listed["total"] >= 1


def test_approach_and_retreat_phases_are_logged(client, tmp_path):
    wait_idle(client)
    r = client.post("/api/sessions", json={"trajectory": {"frequency_hz": 0.5}, "duration_s": 1.0})
    assert r.status_code == 201
    sid = r.json()["id"]
    wait_status(client, sid, ("completed", "stopped", "aborted"))
    header = client.get(f"/api/sessions/{sid}/log.csv").text.splitlines()[0].split(",")
    assert "phase" in header
    (tmp_path / "log.csv").write_text(client.get(f"/api/sessions/{sid}/log.csv").text)
    import csv

    phases = [row["phase"] for row in csv.DictReader(open(tmp_path / "log.csv"))]
    assert phases[0] == "approach" and "run" in phases and phases[-1] == "retreat"


def test_soft_and_emergency_stop(client):
    wait_idle(client)
    idle = client.post("/api/stop")
    assert idle.status_code == 200 and idle.json()["stopped"] is False
    sid = client.post("/api/sessions", json={"duration_s": 30.0}).json()["id"]
    wait_status(client, sid, ("running",))
    time.sleep(0.2)
    r = client.post(f"/api/sessions/{sid}/stop")
    assert r.status_code == 200 and r.json()["stopped"] is True
    done = wait_status(client, sid, ("completed", "stopped", "aborted"))
    assert done["status"] == "stopped" and done["timing"]["stop"]["cause"] == "soft"
    soft_log = client.get(f"/api/sessions/{sid}/log.csv").text.splitlines()
    phase_i = soft_log[0].split(",").index("phase")
    phases = [line.split(",")[phase_i] for line in soft_log[1:]]
    retreat = len([p for p in phases if p == "retreat"])
    # A retreat, not a vent at once: at least the shortest plan (a quarter of 2 s), within 2 s.
    assert phases[-1] == "retreat" and 0.25 * 2.0 * 200 <= retreat <= 2.0 * 200 + 1
    assert client.post(f"/api/sessions/{sid}/stop").json()["stopped"] is False  # idempotent, not refused
    sid = client.post("/api/sessions", json={"duration_s": 30.0}).json()["id"]
    wait_status(client, sid, ("running",))
    time.sleep(0.2)
    r = client.post("/api/stop")
    assert r.status_code == 200 and r.json() == {**r.json(), "stopped": True, "session_id": sid}
    done = wait_status(client, sid, ("completed", "stopped", "aborted"))
    stop = done["timing"]["stop"]
    assert done["status"] == "stopped" and stop["cause"] == "emergency"
    assert 0.0 <= stop["stop_to_vent_s"] <= 0.25  # the loop reads the flag every 5 ms period
    # The log ends vented: the last commanded pressures are what the loop sent before the stop.
    assert client.get(f"/api/sessions/{sid}/log.csv").status_code == 200


# ----------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("body, field", [
    ({"trajectory": {"frequency_hz": 0}}, "trajectory.frequency_hz"),
    ({"trajectory": {"frequency_hz": -1}}, "trajectory.frequency_hz"),
    ({"trajectory": {"frequency_hz": 50}}, "trajectory.frequency_hz"),
    ({"trajectory": {"frequency_hz": 5.0}}, "trajectory.frequency_hz"),  # beyond the muscles (feasibility)
    ({"trajectory": {"frequency_hz": 3.0}, "controller": "paper"}, "controller"),  # beyond the paper controller
    ({"trajectory": {"hip_amplitude_rad": 0.7}}, "trajectory.hip_amplitude_rad"),  # beyond the range of motion
    ({"trajectory": {"knee_amplitude_rad": 0.9}}, "trajectory.knee_amplitude_rad"),
    ({"trajectory": {"kind": "spiral"}}, "trajectory.kind"),
    ({"controller": "magic"}, "controller"),
    ({"duration_s": 10 ** 7}, "duration_s"),
    ({"duration_s": 0}, "duration_s"),
    ({"trajectory": {"kind": "recorded", "recording_id": "rec-000000000000"}}, "trajectory.recording_id"),
    ({"trajectory": {"kind": "recorded", "recording_id": "../../etc/passwd"}}, "trajectory.recording_id"),
    ({"patient_id": "nobody"}, "patient_id"),
    ({"device": "hardware"}, "device"),
    ({"colour": "red"}, "colour"),
])
def test_out_of_range_requests_get_422_naming_the_field(client, body, field):
    wait_idle(client)
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(field in ".".join(map(str, d["loc"])) or d["msg"].startswith(field) for d in detail), detail
    assert all(field.split(".")[-1] in d["msg"] or field in d["msg"] for d in detail[:1]), detail
    p = client.post("/api/trajectories/preview", json=body)
    assert p.status_code in (200, 422)


def test_nan_and_infinity_are_refused(client):
    r = client.post("/api/sessions", content='{"trajectory": {"frequency_hz": NaN}}',
                    headers={"content-type": "application/json"})
    assert r.status_code == 422
    r = client.post("/api/sessions", content='{"duration_s": Infinity}', headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_preview_draws_reference_ankle_path_and_verdict(client):
    r = client.post("/api/trajectories/preview", json={"trajectory": {"frequency_hz": 0.5}, "duration_s": 60})
    assert r.status_code == 200
    p = r.json()
    assert p["feasibility"]["ok"] and p["period_s"] == pytest.approx(2.0)
    assert max(p["hip_ref_rad"]) == pytest.approx(1.97, abs=1e-3) and min(p["knee_ref_rad"]) == pytest.approx(0.0, abs=1e-3)
    links = default_params().links
    hip, knee = p["hip_ref_rad"][7], p["knee_ref_rad"][7]
    x = links.thigh_length_m * math.cos(hip) + links.shank_length_m * math.cos(hip + knee)
    assert p["ankle_x_m"][7] == pytest.approx(x, abs=1e-9)
    bad = client.post("/api/trajectories/preview", json={"trajectory": {"frequency_hz": 5.0}}).json()
    assert bad["feasibility"]["ok"] is False and bad["feasibility"]["field"] == "trajectory.frequency_hz"


def test_emergency_stop_during_a_soft_stops_retreat_vents_at_once(client):
    wait_idle(client)
    sid = client.post("/api/sessions", json={"duration_s": 30.0}).json()["id"]
    wait_status(client, sid, ("running",))
    time.sleep(0.2)
    assert client.post(f"/api/sessions/{sid}/stop").json()["stopped"] is True
    time.sleep(0.15)  # the retreat has begun (at least a quarter of 2 s long), not ended
    assert client.post("/api/stop").json()["stopped"] is True
    done = wait_status(client, sid, ("completed", "stopped", "aborted"))
    assert done["status"] == "stopped" and done["timing"]["stop"]["cause"] == "emergency"
    log = client.get(f"/api/sessions/{sid}/log.csv").text.splitlines()
    phase_i = log[0].split(",").index("phase")
    retreat = sum(1 for line in log[1:] if line.split(",")[phase_i] == "retreat")
    # Cut short: fewer samples than the shortest planned retreat (a quarter of 2 s at 200 Hz).
    assert 1 <= retreat < 0.25 * 2.0 * 200, retreat


# ------------------------------------------------------------------------------ patients
def test_patient_rom_narrower_than_the_orthosis_refuses_what_the_orthosis_allows(client, sessions_dir):
    wait_idle(client)
    r = client.post("/api/patients", json={"id": "P-0042", "display_name": "pseudo", "settings": {
        "hip_rom_rad": [1.3, 1.85], "controller": "allocation"}})
    assert r.status_code == 201, r.text
    assert client.post("/api/patients", json={"id": "P-0042"}).status_code == 409
    wide = client.post("/api/patients", json={"id": "P-wide", "settings": {"hip_rom_rad": [0.5, 2.5]}})
    assert wide.status_code == 422 and "settings.hip_rom_rad" in wide.json()["detail"][0]["msg"]
    body = {"trajectory": {"frequency_hz": 0.1, "hip_amplitude_rad": 0.35}, "duration_s": 10.0}
    assert client.post("/api/trajectories/preview", json=body).json()["feasibility"]["ok"]  # the orthosis alone
    narrowed = client.post("/api/trajectories/preview", json={**body, "patient_id": "P-0042"}).json()
    assert not narrowed["feasibility"]["ok"] and narrowed["feasibility"]["field"] == "trajectory.hip_amplitude_rad"
    refused = client.post("/api/sessions", json={**body, "patient_id": "P-0042"})
    assert refused.status_code == 422
    assert "P-0042" in refused.json()["detail"][0]["msg"]
    assert refused.json()["detail"][0]["loc"] == ["body", "trajectory", "hip_amplitude_rad"]
    # Within the patient's range: it runs, with the patient's controller, the safety layer on the narrower range.
    ok = client.post("/api/sessions", json={"trajectory": {"frequency_hz": 0.5, "hip_amplitude_rad": 0.2},
                                            "duration_s": 0.5, "patient_id": "P-0042"})
    assert ok.status_code == 201, ok.text
    sid = ok.json()["id"]
    wait_status(client, sid, ("completed", "stopped", "aborted"))
    meta = client.get(f"/api/sessions/{sid}/meta.json").json()
    assert meta["model"]["parameters"]["joints"]["hip_rom_rad"] == [1.3, 1.85]
    assert meta["controller"]["name"] == "allocation"
    assert client.get("/api/sessions", params={"patient_id": "P-0042"}).json()["total"] == 1
    patched = client.patch("/api/patients/P-0042", json={"notes": "left leg", "settings": {"base_force_n": 80}})
    assert patched.status_code == 200
    assert patched.json()["settings"]["hip_rom_rad"] == [1.3, 1.85] and patched.json()["notes"] == "left leg"
    assert client.get("/api/patients/P-0042").json()["settings"]["base_force_n"] == 80
    assert client.patch("/api/patients/P-0042", json={"settings": {"knee_rom_rad": [0.2, 0.1]}}).status_code == 422
    assert client.get("/api/patients/nobody").status_code == 404
    assert [p["id"] for p in client.get("/api/patients").json()] == ["P-0042"]
    assert (sessions_dir / "_patients" / "P-0042.json").exists()


def test_patient_defaults_are_validated_like_a_session_and_kept_in_the_patients_range(client):
    """The usual session settings (the set-up form's starting point): bounded as in a session
    request, the default swing inside the patient's range, the range around the rest posture."""
    good = {"trajectory_kind": "sine", "frequency_hz": 0.5, "duration_s": 120.0, "hip_mean_rad": 1.57,
            "hip_amplitude_rad": 0.2, "knee_mean_rad": 0.4, "knee_amplitude_rad": 0.3,
            "hip_rom_rad": [1.3, 1.85]}
    r = client.post("/api/patients", json={"id": "P-defaults", "settings": good})
    assert r.status_code == 201, r.text
    assert {k: r.json()["settings"][k] for k in good} == good
    cases = [
        ({"frequency_hz": 11.0}, "settings.frequency_hz"),       # above the 10 Hz bound of a session
        ({"duration_s": 0.0}, "settings.duration_s"),
        ({"trajectory_kind": "zigzag"}, "settings.trajectory_kind"),
        ({"hip_amplitude_rad": 0.3}, "settings.hip_amplitude_rad"),  # 1.57 + 0.3 > the patient's 1.85
        ({"knee_mean_rad": 1.3, "knee_amplitude_rad": 0.0}, "settings.knee_mean_rad"),  # beyond the orthosis's 1.25
        ({"knee_rom_rad": [0.1, 1.0], "knee_mean_rad": None}, "settings.knee_rom_rad"),  # rest (knee 0) left out
    ]
    for change, field in cases:
        bad = client.patch("/api/patients/P-defaults", json={"settings": change})
        assert bad.status_code == 422, (change, bad.text)
        assert bad.json()["detail"][0]["msg"].startswith(field), (change, bad.json())
    assert client.get("/api/patients/P-defaults").json()["settings"]["frequency_hz"] == 0.5  # unchanged


# ---------------------------------------------------------------------------- recordings
def test_recording_upload_validated_and_used(client):
    r = client.post("/api/recordings", params={"name": "walk"}, content=WALK.read_bytes(),
                    headers={"content-type": "text/csv"})
    assert r.status_code == 201, r.text
    rec = r.json()
    assert rec["samples"] > 10 and rec["period_s"] > 0.5
    assert rec["id"] in [x["id"] for x in client.get("/api/recordings").json()]
    p = client.post("/api/trajectories/preview", json={"trajectory": {"kind": "recorded", "recording_id": rec["id"],
                                                                      "period_s": 2.0}})
    assert p.status_code == 200 and p.json()["period_s"] == pytest.approx(2.0)
    bad = client.post("/api/recordings", content=b"time_s,foo\n0,1\n1,2\n", headers={"content-type": "text/csv"})
    assert bad.status_code == 422 and "hip" in bad.json()["detail"][0]["msg"]
    nan = client.post("/api/recordings", content=b"time_s,hip_flexion_deg,knee_flexion_deg\n0,1,2\n0.1,nan,3\n"
                                                  b"0.2,1,1\n", headers={"content-type": "text/csv"})
    assert nan.status_code == 422
    big = client.post("/api/recordings", content=b"x" * (3 * 1024 * 1024), headers={"content-type": "text/csv"})
    assert big.status_code == 413
    binary = client.post("/api/recordings", content=b"\xff\xfe\x00bad", headers={"content-type": "text/csv"})
    assert binary.status_code == 422


# ----------------------------------------------------------------------------- traversal
TRAVERSALS = ["..", "../meta", "..%2F..%2Fetc%2Fpasswd", "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "%252e%252e%252fetc",
              "..%252F..%252Fetc%252Fpasswd", "%2Fetc%2Fpasswd", "/etc/passwd", "x%00y", "%00", ".hidden",
              "_patients", "..\\..\\windows", "a/../../b", "%c0%ae%c0%ae%2f", INDEX_NAME]


def raw_request(app, method: str, raw_path: str) -> tuple[int, bytes]:
    """Call the app as uvicorn would for this exact request line (no client-side URL clean-up)."""
    import asyncio
    from urllib.parse import unquote

    body = b'{"notes": "x"}' if method == "PATCH" else b""
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": method,
             "scheme": "http", "path": unquote(raw_path), "raw_path": raw_path.encode(), "query_string": b"",
             "root_path": "", "server": ("testserver", 80), "client": ("127.0.0.1", 5000),
             "headers": [(b"host", b"testserver"), (b"authorization", f"Bearer {TOKEN}".encode()),
                         (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
             "state": {}}
    sent = {"status": None, "body": b""}

    async def receive():
        return {"type": "http.request", "body": body, "more_body": False}

    async def send(message):
        if message["type"] == "http.response.start":
            sent["status"] = message["status"]
        elif message["type"] == "http.response.body":
            sent["body"] += message.get("body", b"")

    # In a thread of its own: a test before this one (Playwright's sync API, tests/browser) may
    # leave an event loop running in this thread, where asyncio.run refuses to start another.
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, app(scope, receive, send)).result()
    return sent["status"], sent["body"]


@pytest.mark.parametrize("evil", TRAVERSALS)
def test_traversal_attempts_on_every_id_route_are_4xx(client, evil):
    for method, template in [("GET", "/api/sessions/{}"), ("POST", "/api/sessions/{}/stop"),
                             ("GET", "/api/sessions/{}/log.csv"), ("GET", "/api/sessions/{}/meta.json"),
                             ("GET", "/api/patients/{}"), ("PATCH", "/api/patients/{}")]:
        status, content = raw_request(client.app, method, template.format(evil))
        assert 400 <= status < 500, (method, template, evil, status)
        assert b"root:" not in content and b"SQLite" not in content
    assert client.get("/api/sessions", params={"patient_id": evil}).status_code in (200, 422)
    r = client.post("/api/sessions", json={"patient_id": evil})
    assert r.status_code == 422
    r = client.post("/api/sessions", json={"trajectory": {"kind": "recorded", "recording_id": evil}})
    assert r.status_code == 422
    assert client.post("/api/recordings", params={"name": evil}, content=WALK.read_bytes(),
                       headers={"content-type": "text/csv"}).status_code in (201, 422)


# --------------------------------------------------------------------- downloads, index
def test_log_download_of_a_growing_file_is_whole_lines(client, sessions_dir):
    """A log that grows while it downloads: the size at request time, cut to whole lines."""
    sid = "20200101T000000Z-grow-000000"
    folder = sessions_dir / sid
    folder.mkdir()
    header = ",".join(REQUIRED_COLUMNS) + "\n"
    row = ",".join(["0.5"] * len(REQUIRED_COLUMNS)) + "\n"
    with open(folder / "log.csv", "w") as f:
        f.write(header + row * 20000 + row[:7])  # a cut last line, as a crash leaves it
    (folder / "meta.json").write_text(json.dumps({"format": "airgait-session/1", "session_id": sid,
                                                  "ended": "running"}))
    client.app.state.manager.store.add_session({"id": sid, "status": "interrupted"})
    stop = threading.Event()

    def grow():
        with open(folder / "log.csv", "a") as f:
            while not stop.is_set():
                f.write(row[7:] + row * 50 + row[:7])
                f.flush()

    t = threading.Thread(target=grow)
    t.start()
    try:
        r = client.get(f"/api/sessions/{sid}/log.csv")
    finally:
        stop.set()
        t.join()
    assert r.status_code == 200
    assert int(r.headers["content-length"]) == len(r.content)
    assert r.content.endswith(b"\n") and r.content.count(b"\n") >= 20001
    assert all(len(line.split(b",")) == len(REQUIRED_COLUMNS) for line in r.content.splitlines()[1:])


def test_reindex_rebuilds_from_folders_and_marks_unfinished_interrupted(client, sessions_dir, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(sessions_dir, copy, ignore=shutil.ignore_patterns(INDEX_NAME + "*"))
    # A session cut short: meta.json still says running.
    folder = copy / "20200101T000000Z-cut-000001"
    folder.mkdir()
    (folder / "log.csv").write_text(",".join(REQUIRED_COLUMNS) + "\n" + ",".join(["0.1"] * 11) + "\n")
    (folder / "meta.json").write_text(json.dumps({"format": "airgait-session/1", "ended": "running",
                                                  "start_time": "2020-01-01T00:00:00+00:00"}))
    store = Store(copy)  # no index: rebuilt from the folders
    try:
        rows, total = store.list_sessions(None, None, 200, 0)
        ids = {r["id"]: r for r in rows}
        original, _ = client.app.state.manager.store.list_sessions(None, None, 200, 0)
        assert {r["id"] for r in original} <= set(ids)
        assert ids["20200101T000000Z-cut-000001"]["status"] == "interrupted"
        assert json.loads((folder / "meta.json").read_text())["ended"] == "interrupted"
        assert store.get_patient("P-0042") is not None or not (copy / "_patients" / "P-0042.json").exists()
        for r in original:
            assert ids[r["id"]]["status"] == r["status"] or r["status"] in ("pending", "running")
    finally:
        store.close()
    from app.cli import main

    assert main(["reindex", "--sessions-dir", str(copy)]) == 0


def test_openapi_documents_live_message_and_errors(client):
    schema = client.get("/openapi.json").json()
    assert "LiveMessage" in schema["components"]["schemas"]
    post = schema["paths"]["/api/sessions"]["post"]["responses"]
    assert {"201", "401", "409", "422"} <= set(post)


# ---------------------------------------------------------------------------- commands
def test_readme_run_command_serves_the_simulator():
    import re
    import shlex

    from app.cli import build_parser

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"<!-- run-command -->\s*```\s*(.*?)```\s*<!-- /run-command -->", readme, re.S)
    assert block, "README.md has no run-command block"
    command = block.group(1).strip()
    assert "pip install" in command and "airgait serve" in command
    serve = shlex.split(command.split("&&")[-1])
    assert serve[0].endswith("airgait")
    args = build_parser().parse_args(serve[1:])
    assert args.command == "serve" and args.device == "simulator" and args.host == "127.0.0.1"


def test_serve_refuses_a_remote_host_without_the_flag(capsys):
    from app.cli import main

    assert main(["serve", "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert "--allow-remote" in err and len(err.strip().splitlines()) == 1
    # The hardware device's options: meaningless without it, and a bad device file is refused before serving.
    assert main(["serve", "--device-address", "127.0.0.1:47100"]) == 2
    assert "need --device hardware" in capsys.readouterr().err
    assert main(["serve", "--device", "hardware", "--device-params", "/nonexistent/device.toml"]) == 2
    assert "device.toml" in capsys.readouterr().err
    assert main(["reindex", "--sessions-dir", "/nonexistent/airgait"]) == 2
