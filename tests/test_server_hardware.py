"""The session server on the hardware adapter: a session from the REST API reaches the rig's I/O
module (the device emulator, over real UDP on loopback) through the same loop process, and its
meta.json carries the link's state."""

from __future__ import annotations

import pytest

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from app.server import create_app  # noqa: E402
from controller.devices.device_params import load_device_params  # noqa: E402
from controller.devices.emulator import Emulator  # noqa: E402
from controller.model.params import default_params  # noqa: E402
from controller.runtime.logs import read_log  # noqa: E402
from serverproc import wait_status  # noqa: E402

TOKEN = "hardware-test-token"


def test_a_server_session_runs_on_the_emulator_through_the_adapter(tmp_path):
    emu = Emulator(default_params(), load_device_params(), port=0).start()
    try:
        app = create_app(tmp_path / "sessions", token=TOKEN, allowed_hosts=("testserver",), device="hardware",
                         device_options={"address": emu.address})
        with TestClient(app, headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            # A simulator request on a hardware server is refused, naming the field.
            wrong = client.post("/api/sessions", json={"device": "simulator", "duration_s": 1.0})
            assert wrong.status_code == 422 and "device" in wrong.text
            # feedback + lag compensation: the approach from the hanging leg with the least
            # undershoot at the knee's 0 rad limit (tests/test_hardware.py explains).
            r = client.post("/api/sessions", json={"device": "hardware", "duration_s": 2.0, "controller": "feedback",
                                                   "lag_compensation": True, "trajectory": {"frequency_hz": 0.2}})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            done = wait_status(client, sid, ("completed", "stopped", "aborted", "interrupted"), timeout_s=30.0)
            assert done["status"] == "completed", done
            meta = client.get(f"/api/sessions/{sid}/meta.json").json()
            assert meta["device"]["kind"] == "hardware"
            link = meta["device"]["link"]
            assert link["rtt_ms"]["samples"] > 0 and link["rtt_ms"]["p99"] < 50.0  # the host's lost-link limit
            (tmp_path / "log.csv").write_text(client.get(f"/api/sessions/{sid}/log.csv").text)
            log = read_log(tmp_path / "log.csv")
            assert "run" in set(log.phase) and log.phase[-1] == "retreat"
            # The leg moved as commanded: the run phase tracks the sine within 0.1 rad RMS.
            run = log.phase == "run"
            err = log.columns["hip_rad"][run] - log.columns["hip_ref_rad"][run]
            assert float((err ** 2).mean()) ** 0.5 < 0.1
    finally:
        emu.stop()
