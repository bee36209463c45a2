"""The history's server side: a session's summary, its ankle paths, a patient's progress.

In process (TestClient, lifespan on), two short sessions of one patient (one completed, one
stopped), one of another patient. Every number is checked against the log itself, computed here
with numpy (the kinematics written out again from the paper's double pendulum, not imported).
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tests import serverproc

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from app.server import create_app  # noqa: E402

TOKEN = "progress-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SETTLE_S = 1.0  # the metrics' settling time (controller/control/metrics.py, the session's default)


def read_csv(path):
    """The log as columns (numpy; the phase column as text): a reader of its own."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = [line.split(",") for line in lines[1:] if line]
    cols = {}
    for j, name in enumerate(header):
        values = [c[j] for c in cells]
        cols[name] = np.array(values) if name == "phase" else np.array(values, dtype=float)
    return cols


def wait_status(client, sid, statuses, timeout_s=30.0):
    return serverproc.wait_status(client, sid, statuses, timeout_s)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    app = create_app(root, token=TOKEN, allowed_hosts=("testserver",))
    with TestClient(app, headers=AUTH) as c:
        for pid in ("p-prog", "p-other"):
            assert c.post("/api/patients", json={"id": pid}).status_code == 201
        ids = []
        for patient, freq, force, stop in (("p-prog", 1.0, None, False), ("p-prog", 0.5, 70.0, True),
                                           ("p-other", 1.0, None, False)):
            sid = serverproc.sine_session(c, patient, freq, force, stop_after_s=2.0 if stop else None)
            app.state.manager.wait_idle(15.0)
            ids.append(sid)
        yield c, root, ids


def expected(root, sid):
    """What the summary must say, from log.csv and meta.json read here."""
    cols = read_csv(root / sid / "log.csv")
    meta = json.loads((root / sid / "meta.json").read_text())
    run = cols["phase"] == "run" if "phase" in cols else np.ones(len(cols["time_s"]), bool)
    t = cols["time_s"][run]
    keep = t >= t[0] + SETTLE_S
    rmse = {j: float(np.sqrt(np.mean((cols[f"{j}_rad"][run][keep] - cols[f"{j}_ref_rad"][run][keep]) ** 2)))
            for j in ("hip", "knee")}
    rom = {j: [float(cols[f"{j}_rad"][run].min()), float(cols[f"{j}_rad"][run].max())] for j in ("hip", "knee")}
    return cols, meta, run, rmse, rom


def test_progress_one_row_per_finished_session_with_the_logs_numbers(setup):
    client, root, ids = setup
    body = client.get("/api/patients/p-prog/progress").json()
    assert body["patient_id"] == "p-prog"
    rows = body["sessions"]
    assert [r["id"] for r in rows] == ids[:2]  # oldest first; not the other patient's
    assert [r["status"] for r in rows] == ["completed", "stopped"]
    for row, freq, force in zip(rows, (1.0, 0.5), (60.0, 70.0)):
        cols, meta, run, rmse, rom = expected(root, row["id"])
        assert row["metrics_source"] == "meta"
        for j in ("hip", "knee"):
            assert row["rmse_rad"][j] == pytest.approx(rmse[j], rel=1e-6)
            assert row["rom_rad"][j] == pytest.approx(rom[j], abs=1e-12)
            # The leg moved: reached range within the reference's, and not a point.
            assert row["rom_rad"][j][1] - row["rom_rad"][j][0] > 0.2
        assert row["frequency_hz"] == freq and row["period_s"] == pytest.approx(1 / freq)
        assert row["controller"] == "paper"
        assert row["base_force_n"] == pytest.approx(meta["controller"]["base_force_n"])
        if force == 70.0:
            assert row["base_force_n"] == 70.0
        assert row["log_rows"] == len(cols["time_s"]) == row["periods"]
        assert row["session_time_s"] == pytest.approx(cols["time_s"][-1] - cols["time_s"][0], abs=1e-9)
        t = cols["time_s"][run]
        assert row["run_s"] == pytest.approx(t[-1] - t[0], abs=1e-9)
        assert row["cycles"] == pytest.approx((t[-1] - t[0]) * freq, rel=1e-9)
        assert row["started"] == meta["start_time"] and row["ended"] == meta["end_time"]
    # The completed session ran its 2 s; the stopped one was cut short of its 30 s.
    assert rows[0]["run_s"] == pytest.approx(2.0, abs=0.02)
    assert 1.0 < rows[1]["run_s"] < 25.0


def test_summary_of_one_session_equals_its_progress_row_and_is_cached(setup):
    client, root, ids = setup
    row = client.get("/api/patients/p-prog/progress").json()["sessions"][0]
    summary = client.get(f"/api/sessions/{ids[0]}/summary").json()
    assert summary == row
    store = client.app.state.manager.store
    from app.server.progress import _file_key

    cached = store.get_summary(ids[0], _file_key(root / ids[0]))
    assert cached is not None and cached["rom_rad"] == row["rom_rad"]
    # A changed log is read again (the key holds its size and time).
    assert store.get_summary(ids[0], _file_key(root / ids[0]) + "x") is None


def test_metrics_from_the_log_when_meta_has_none(setup):
    """An interrupted session's meta.json has no metrics: they come from its log, the same numbers."""
    client, root, ids = setup
    src, dst = root / ids[0], root / (ids[0] + "-copy")
    shutil.copytree(src, dst)
    meta = json.loads((dst / "meta.json").read_text())
    meta.pop("metrics")
    meta["ended"], meta["reason"] = "interrupted", "test: the server stopped"
    (dst / "meta.json").write_text(json.dumps(meta))
    try:
        client.app.state.manager.store.reindex()
        rows = client.get("/api/patients/p-prog/progress").json()["sessions"]
        copy = next(r for r in rows if r["id"] == dst.name)
        original = next(r for r in rows if r["id"] == ids[0])
        assert copy["status"] == "interrupted" and copy["metrics_source"] == "log"
        _, _, _, rmse, rom = expected(root, dst.name)
        for j in ("hip", "knee"):
            assert copy["rmse_rad"][j] == pytest.approx(rmse[j], rel=1e-6)
            assert copy["rmse_rad"][j] == pytest.approx(original["rmse_rad"][j], rel=1e-6)
            assert copy["rom_rad"][j] == original["rom_rad"][j]
            # As the session computed them (the same lag range and one cycle of reference path).
            assert copy["delay_s"][j] == pytest.approx(original["delay_s"][j], abs=1e-4)
            assert copy["max_error_rad"][j] == pytest.approx(original["max_error_rad"][j], rel=1e-6)
        assert copy["ankle_path_deviation_m"] == pytest.approx(original["ankle_path_deviation_m"], rel=1e-3)
        assert copy["ankle_rmse_m"] == pytest.approx(original["ankle_rmse_m"], rel=1e-6)
    finally:
        shutil.rmtree(dst)
        client.app.state.manager.store.reindex()


def test_ankle_paths_are_the_double_pendulum_of_the_logged_angles(setup):
    client, root, ids = setup
    for sid in ids[:2]:
        cols, meta, run, _, _ = expected(root, sid)
        links = meta["model"]["parameters"]["links"]
        l1, l2 = links["thigh_length_m"], links["shank_length_m"]
        body = client.get(f"/api/sessions/{sid}/ankle", params={"max_points": 300}).json()
        assert body["phase"] == "run" and body["rows_total"] == int(run.sum())
        rows = np.array(body["row"])
        assert len(rows) <= 300 and rows[0] == np.flatnonzero(run)[0] and rows[-1] == np.flatnonzero(run)[-1]
        assert np.all(run[rows])
        th1, th2 = cols["hip_rad"][rows], cols["knee_rad"][rows]
        np.testing.assert_allclose(body["ankle_x_m"], l1 * np.cos(th1) + l2 * np.cos(th1 + th2), atol=1e-12)
        np.testing.assert_allclose(body["ankle_y_m"], -l1 * np.sin(th1) - l2 * np.sin(th1 + th2), atol=1e-12)
        np.testing.assert_allclose(body["time_s"], cols["time_s"][rows])
        r1, r2 = cols["hip_ref_rad"][rows], cols["knee_ref_rad"][rows]
        np.testing.assert_allclose(body["ankle_ref_y_m"], -l1 * np.sin(r1) - l2 * np.sin(r1 + r2), atol=1e-12)
        # Length over every run row; the ankle is within reach of the hip.
        a1, a2 = cols["hip_rad"][run], cols["knee_rad"][run]
        x, y = l1 * np.cos(a1) + l2 * np.cos(a1 + a2), -l1 * np.sin(a1) - l2 * np.sin(a1 + a2)
        assert body["path_length_m"] == pytest.approx(float(np.sum(np.hypot(np.diff(x), np.diff(y)))), rel=1e-9)
        assert np.all(np.hypot(body["ankle_x_m"], body["ankle_y_m"]) <= l1 + l2 + 1e-12)
        whole = client.get(f"/api/sessions/{sid}/ankle", params={"phase": "all", "max_points": 20000}).json()
        assert whole["rows_total"] == len(cols["time_s"]) == len(whole["row"])


@pytest.mark.parametrize("path,status,words", [
    ("/api/patients/nobody/progress", 404, "no patient 'nobody'"),
    ("/api/sessions/nothing/summary", 404, "no session 'nothing'"),
    ("/api/sessions/nothing/ankle", 404, "no session 'nothing'"),
    ("/api/patients/..%2F..%2Fetc/progress", 404, None),
    ("/api/patients/.hidden/progress", 422, None),
])
def test_unknown_or_bad_ids_are_a_clear_404_or_422(setup, path, status, words):
    client, _, _ = setup
    r = client.get(path)
    assert r.status_code == status, r.text
    if words:
        assert words in r.json()["detail"]


def test_bad_query_values_are_422_naming_the_field(setup):
    client, _, ids = setup
    for params, field in (({"max_points": 1}, "max_points"), ({"max_points": "many"}, "max_points"),
                          ({"phase": "approach"}, "phase")):
        r = client.get(f"/api/sessions/{ids[0]}/ankle", params=params)
        assert r.status_code == 422
        assert r.json()["detail"][0]["msg"].startswith(field)


def test_a_session_without_a_readable_log_is_404_with_the_reason(setup):
    client, root, ids = setup
    store = client.app.state.manager.store
    row = dict(store.get_session(ids[0]), id="broken-session", patient_id="p-other", status="aborted")
    (root / "broken-session").mkdir()
    (root / "broken-session" / "log.csv").write_text("time_s,hip_rad\n0.0,1.0\n")
    store.add_session(row)
    try:
        r = client.get("/api/sessions/broken-session/ankle")
        assert r.status_code == 404 and "lacks column(s)" in r.json()["detail"]
        summary = client.get("/api/sessions/broken-session/summary").json()
        assert summary["rmse_rad"] is None and "lacks column(s)" in summary["problem"]
        rows = client.get("/api/patients/p-other/progress").json()["sessions"]
        assert [r["id"] for r in rows] == [ids[2], "broken-session"] or [r["id"] for r in rows] == \
            ["broken-session", ids[2]]
    finally:
        shutil.rmtree(root / "broken-session")
        store.reindex()


def test_routes_are_guarded_and_in_the_schema(setup):
    client, _, ids = setup
    anon = TestClient(client.app)
    for path in (f"/api/sessions/{ids[0]}/summary", f"/api/sessions/{ids[0]}/ankle", "/api/patients/p-prog/progress"):
        assert anon.get(path).status_code == 401
    paths = client.get("/openapi.json").json()["paths"]
    for path in ("/api/sessions/{session_id}/summary", "/api/sessions/{session_id}/ankle",
                 "/api/patients/{patient_id}/progress"):
        assert "404" in paths[path]["get"]["responses"]


def test_a_running_session_has_its_settings_and_no_log_numbers_yet(setup):
    client, _, _ = setup
    r = client.post("/api/sessions", json={"duration_s": 30.0, "patient_id": "p-prog"})
    assert r.status_code == 201
    sid = r.json()["id"]
    try:
        wait_status(client, sid, ("running", "approaching"))
        summary = client.get(f"/api/sessions/{sid}/summary").json()
        assert summary["status"] in ("pending", "approaching", "running")
        assert summary["rom_rad"] is None and summary["rmse_rad"] is None and "when it ends" in summary["problem"]
        assert summary["controller"] == "paper"
        # Not a finished session: not in the progress, not cached.
        assert sid not in [s["id"] for s in client.get("/api/patients/p-prog/progress").json()["sessions"]]
        assert client.app.state.manager.store.get_summary(sid, "") is None
    finally:
        client.post("/api/stop")
        wait_status(client, sid, ("stopped", "completed", "aborted"))
        client.app.state.manager.wait_idle(15.0)


@pytest.mark.parametrize("meta", [
    {"trajectory": [1], "controller": "paper", "metrics": {"rmse_hip_rad": "a"}, "model": 5, "start_time": 7,
     "periods": True, "request": None, "rate_hz": "fast"},
    {"trajectory": {"kind": 3, "frequency_hz": -1, "period_s": float("inf")}, "controller": {"name": ["x"]},
     "model": {"parameters": {"links": {"thigh_length_m": -1}}}, "metrics": {"rmse_hip_rad": None}},
    [],
])
def test_a_meta_json_of_any_shape_gives_a_summary_never_a_500(setup, meta):
    client, root, ids = setup
    sid = "odd-meta-session"
    shutil.copytree(root / ids[0], root / sid)
    (root / sid / "meta.json").write_text(json.dumps(meta))
    store = client.app.state.manager.store
    store.add_session(dict(store.get_session(ids[0]), id=sid, status="completed"))
    try:
        r = client.get(f"/api/sessions/{sid}/summary")
        assert r.status_code == 200, r.text
        body = r.json()
        assert client.get("/api/patients/p-prog/progress").status_code == 200
        if not isinstance(meta, dict):  # the log reader refuses a meta.json that is not an object: said so
            assert "not a JSON object" in body["problem"] and body["rmse_rad"] is None
            r = client.get(f"/api/sessions/{sid}/ankle")
            assert r.status_code == 404 and "not a JSON object" in r.json()["detail"]
            return
        # The log's numbers are there whatever meta.json says: from the log, with the server's links.
        _, _, _, rmse, rom = expected(root, sid)
        assert body["metrics_source"] == "log" and body["rmse_rad"]["hip"] == pytest.approx(rmse["hip"], rel=1e-6)
        assert body["rom_rad"]["knee"] == pytest.approx(rom["knee"], abs=1e-12)
        assert client.get(f"/api/sessions/{sid}/ankle").status_code == 200
    finally:
        shutil.rmtree(root / sid)
        store.reindex()
