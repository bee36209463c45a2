"""The diagnosis through the server: a session with a hidden effect is diagnosed from the
dashboard's API, the effect is found, and the patient's model adopts it for the next session.

The hidden effect is in the plant only (the session's recorded model is the nominal one), as on
a rig that differs from its model. Sessions are made with the runtime into the server's sessions
folder (the index is rebuilt from the folders at start-up), as a session on a rig would leave them.
"""

from __future__ import annotations

import json
import time

import pytest
from fastapi.testclient import TestClient

from app.server import create_app
from app.server.store import write_server_file
from controller.runtime.session import SessionConfig, run_session
from tests.diagnosis_cases import TRAJECTORIES

TOKEN = "diagnosis-token-abcdefghijkl"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
HIDDEN_KG = 0.8  # extra mass on the shank (a heavier leg than the model's)


def _session(root, name: str, effects: list[str], patient: str | None, duration_s: float = 14.0) -> str:
    result = run_session(SessionConfig(trajectory=TRAJECTORIES["sine"], duration_s=duration_s, effects=effects,
                                       seed=51, name=name), root)
    assert result.loop.ended == "completed", result.loop.reason
    write_server_file(result.folder, {"patient_id": patient, "notes": "made by the test", "request": {}})
    return result.folder.name


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("diag-sessions")
    ids = {
        "heavy": _session(root, "heavy-leg", [f"extra_mass:shank={HIDDEN_KG}"], "p1"),
        "nominal": _session(root, "nominal-leg", [], "p1", duration_s=10.0),
        "other": _session(root, "someone-else", [f"extra_mass:shank={HIDDEN_KG}"], "p2", duration_s=6.0),
    }
    short = root / "too-short"  # a log the diagnosis cannot use: a handful of rows
    short.mkdir()
    src = (root / ids["nominal"] / "log.csv").read_text().splitlines()
    (short / "log.csv").write_text("\n".join(src[:6]) + "\n")
    (short / "meta.json").write_text((root / ids["nominal"] / "meta.json").read_text())
    write_server_file(short, {"patient_id": "p1"})
    ids["short"] = "too-short"
    app = create_app(root, token=TOKEN, allowed_hosts=("testserver",))
    with TestClient(app, headers=AUTH) as client:
        for pid in ("p1", "p2"):
            assert client.post("/api/patients", json={"id": pid}).status_code == 201
        yield client, ids, root


def _wait(client, sid: str, timeout_s: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(f"/api/sessions/{sid}/diagnosis").json()
        if body["state"] != "running" or time.monotonic() > deadline:
            return body
        time.sleep(0.2)


def test_the_hidden_effect_is_found_from_the_api(setup):
    client, ids, root = setup
    sid = ids["heavy"]
    assert client.get(f"/api/sessions/{sid}/diagnosis").status_code == 404  # not yet
    r = client.post(f"/api/sessions/{sid}/diagnosis")
    assert r.status_code == 202 and r.json()["state"] == "running"
    body = _wait(client, sid)
    assert body["state"] == "done", body
    assert body["verdict"] in ("explained", "partly_explained")
    top = body["findings"][0]
    assert (top["cause"], top["where"]) == ("extra_mass", "shank")
    assert top["estimate"]["mass_kg"] == pytest.approx(HIDDEN_KG, rel=0.3)
    assert top["effect"].startswith("extra_mass:shank=")
    # The extended model is better on held-out data than the nominal one, for the knee at least.
    assert body["rmse_extended_rad"]["knee"] < body["rmse_nominal_rad"]["knee"]
    # The file is the CLI's diagnosis.json (docs/formats.md), downloadable.
    f = client.get(body["links"]["json"])
    assert f.status_code == 200
    data = json.loads(f.content)
    assert data["format"] == "airgait-diagnosis/1" and data["verdict"] == body["verdict"]
    assert json.loads((root / sid / "diagnosis.json").read_text()) == data
    # A second request is answered from the file at once.
    again = client.post(f"/api/sessions/{sid}/diagnosis")
    assert again.status_code == 200 and again.json()["verdict"] == body["verdict"]


def test_adopting_the_extended_model_makes_it_the_patients(setup):
    client, ids, root = setup
    sid = ids["heavy"]
    if client.get(f"/api/sessions/{sid}/diagnosis").status_code != 200:
        client.post(f"/api/sessions/{sid}/diagnosis")
    found = _wait(client, sid)
    estimate = found["findings"][0]["estimate"]["mass_kg"]
    r = client.post("/api/patients/p1/model", json={"session_id": sid})
    assert r.status_code == 200, r.text
    name = r.json()["settings"]["params_file"]
    assert name == f"model-{sid}.toml"
    assert client.get("/api/patients/p1").json()["settings"]["params_file"] == name
    from controller.runtime.files import load_params

    model = load_params(root / "_params" / name)
    assert model.effects.shank_extra_mass_kg == pytest.approx(estimate, rel=1e-6)
    # The patient's next session runs on (and records) that model.
    s = client.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5}, "duration_s": 0.5,
                                           "patient_id": "p1"})
    assert s.status_code == 201, s.text
    new = s.json()["id"]
    deadline = time.monotonic() + 60
    while client.get(f"/api/sessions/{new}").json()["status"] in ("pending", "approaching", "running", "retreating"):
        assert time.monotonic() < deadline
        time.sleep(0.1)
    meta = client.get(f"/api/sessions/{new}/meta.json").json()
    assert meta["model"]["file"].endswith(name)
    assert meta["model"]["parameters"]["effects"]["shank_extra_mass_kg"] == pytest.approx(estimate, rel=1e-6)
    # Back to the orthosis's model: the setting cleared.
    cleared = client.patch("/api/patients/p1", json={"settings": {"params_file": None}})
    assert cleared.status_code == 200 and cleared.json()["settings"]["params_file"] is None


def test_a_nominal_session_has_nothing_to_adopt(setup):
    client, ids, _ = setup
    sid = ids["nominal"]
    client.post(f"/api/sessions/{sid}/diagnosis")
    body = _wait(client, sid)
    assert body["state"] == "done" and body["verdict"] == "no_discrepancy" and body["findings"] == []
    r = client.post("/api/patients/p1/model", json={"session_id": sid})
    assert r.status_code == 409 and "found nothing" in r.json()["detail"]


def test_what_cannot_be_diagnosed_or_adopted_says_why(setup):
    client, ids, _ = setup
    # A log too short to use: the diagnosis fails with its one line, not a 500.
    client.post(f"/api/sessions/{ids['short']}/diagnosis")
    body = _wait(client, ids["short"])
    assert body["state"] == "failed" and body["error"] and "\n" not in body["error"]
    assert client.post("/api/sessions/no-such-session/diagnosis").status_code == 404
    assert client.get("/api/sessions/no-such-session/diagnosis.json").status_code == 404
    assert client.post("/api/sessions/bad id!/diagnosis").status_code in (404, 422)
    # Another patient's session, an undiagnosed one, an unknown patient, a malformed body.
    client.post(f"/api/sessions/{ids['other']}/diagnosis")
    r = client.post("/api/patients/p1/model", json={"session_id": ids["other"]})
    assert r.status_code == 409 and "not patient" in r.json()["detail"]
    assert client.post("/api/patients/nobody/model", json={"session_id": ids["heavy"]}).status_code == 404
    r = client.post("/api/patients/p1/model", json={"session_id": ids["heavy"], "extra": 1})
    assert r.status_code == 422 and "unknown field" in json.dumps(r.json())
    assert client.post("/api/patients/p1/model", json={}).status_code == 422
    # Without the token: nothing.
    anon = TestClient(client.app)
    assert anon.post(f"/api/sessions/{ids['heavy']}/diagnosis").status_code == 401
    assert anon.get(f"/api/sessions/{ids['heavy']}/diagnosis.json").status_code == 401
