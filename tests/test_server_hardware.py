"""The session server on the hardware adapter: a session from the REST API reaches the rig's I/O
module (the device emulator, over real UDP on loopback) through the same loop process; the link's
state (round trip, loss) reaches the live stream, the session and GET /api/device; meta.json
carries the link's summary; an emergency stop reaches the emulator as a vent within 50 ms under
the API load of 50 clients.

Thresholds: the protocol's (50 ms host link limit, 100 ms device watchdog), the issue's (stop to
vent within 50 ms, p99), and the binomial spread of an injected loss; never a run's figures."""

from __future__ import annotations

import json
import math
import socket
import time

import pytest

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from app.server import create_app  # noqa: E402
from controller.runtime.logs import read_log  # noqa: E402
from app.server.models import DeviceOut, LinkOut, LiveMessage, SessionOut  # noqa: E402
from serverproc import (HARDWARE_SESSION, TOKEN as SERVER_TOKEN, EmulatorProcess, ServerProcess,  # noqa: E402
                        run_hardware_stops, wait_status)

httpx = pytest.importorskip("httpx")
websockets_sync = pytest.importorskip("websockets.sync.client")

TOKEN = "hardware-test-token"


def test_a_server_session_runs_on_the_emulator_through_the_adapter(tmp_path):
    # The emulator in its own process, as the rig is: in this process it would wait on the test's
    # client and the app's event loop (in CI once for 55 ms, past the host's 50 ms link limit).
    emu = EmulatorProcess().start()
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
            # The server's device (wrapped to time its vents) is still a rig that starts vented:
            # the session pre-loads the muscles before the approach (tests/test_preload.py).
            assert meta["plan"]["preload_s"] > 0.0, meta["plan"]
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


# ------------------------------------------------------------------ a real server process on the emulator
LINK_KEYS = set(LinkOut.model_fields)
RESTING_RIG = ("--effects", "viscous_friction:knee=0.5", "viscous_friction:hip=1")
ENDED = ("completed", "stopped", "aborted", "interrupted")


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hardware_server(tmp_path, address: str) -> ServerProcess:
    return ServerProcess(tmp_path / "sessions", extra_args=("--device", "hardware", "--device-address", address))


def _messages(port: int, seconds: float, until=None) -> list[dict]:
    """The live stream's messages for ``seconds`` (or until ``until(message)``), each checked
    against the schema's LiveMessage."""
    out = []
    with websockets_sync.connect(f"ws://127.0.0.1:{port}/api/live",
                                 additional_headers={"Authorization": f"Bearer {SERVER_TOKEN}"}) as ws:
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            msg = json.loads(ws.recv(timeout=2.0))
            LiveMessage.model_validate(msg)
            out.append(msg)
            if until is not None and until(msg):
                break
    return out


def _device(client) -> dict:
    body = client.get("/api/device").json()
    DeviceOut.model_validate(body)
    return body


def test_the_link_reaches_the_live_stream_and_a_killed_emulator_shows_disconnected(tmp_path):
    port = _udp_port()
    address = f"127.0.0.1:{port}"
    emulator = EmulatorProcess("--port", str(port)).start()
    try:
        with _hardware_server(tmp_path, address) as server, \
                httpx.Client(base_url=server.base, headers=server.headers, timeout=10) as client:
            # Between sessions: the device, and a status query's answer (the emulator answers).
            dev = _device(client)
            assert dev["kind"] == "hardware" and dev["address"] == address and dev["session_id"] is None
            assert dev["reachable"] is True and dev["probe"]["answered"] and 0 < dev["probe"]["rtt_ms"] < 50
            r = client.post("/api/sessions", json={**HARDWARE_SESSION, "duration_s": 30.0})
            assert r.status_code == 201, r.text
            sid = r.json()["id"]
            assert wait_status(client, sid, ("running",) + ENDED)["status"] == "running"
            messages = [m for m in _messages(server.port, 1.5) if m["type"] == "state"]
            # a rig's link is there from the session's start: not connected until the loop runs
            assert all(m["link"] is not None for m in messages)
            assert all(not m["link"]["connected"] for m in messages if m["periods"] == 0)
            states = [m for m in messages if m["periods"] > 0]
            assert len(states) >= 20
            for m in states:
                link = m["link"]
                assert set(link) == LINK_KEYS, link
                # connected: a valid state within the host's 50 ms limit; a loopback round trip
                # is well within it
                assert link["connected"] is True, link
                assert 0.0 < link["rtt_ms"] <= link["rtt_p99_ms"] < 50.0, link
                assert 0.0 <= link["state_age_ms"] <= 50.0, link
                # no loss injected, and loopback loses nothing unless a socket buffer overflows
                assert link["state_loss"] < 0.01 and link["command_loss"] < 0.01, link
            body = client.get(f"/api/sessions/{sid}").json()
            SessionOut.model_validate(body)
            assert body["live"]["link"]["connected"] is True and set(body["live"]["link"]) == LINK_KEYS
            dev = _device(client)
            assert dev["session_id"] == sid and dev["reachable"] is True and dev["link"]["connected"] is True

            # The emulator is killed: the session ends aborted (link lost), the link shows
            # disconnected, the server stays up and knows the device does not answer.
            emulator.kill()
            done = wait_status(client, sid, ENDED, timeout_s=10.0)
            assert done["status"] == "aborted" and "link_lost" in done["reason"], done
            after = _messages(server.port, 3.0, until=lambda m: m["link"] is not None and not m["link"]["connected"])
            assert after[-1]["link"] is not None and after[-1]["link"]["connected"] is False, after[-1]
            time.sleep(1.05)  # a status query's answer is reused for a second
            dev = _device(client)
            assert dev["reachable"] is False and dev["probe"]["answered"] is False, dev
            assert dev["link"]["connected"] is False
            meta = client.get(f"/api/sessions/{sid}/meta.json").json()
            assert meta["ended"] == "aborted" and meta["device"]["link"]["fault"], meta["device"]["link"]

            # The rig back on the same address: it answers, and a new session completes.
            emulator = EmulatorProcess("--port", str(port)).start()
            time.sleep(1.05)
            assert _device(client)["reachable"] is True
            r = client.post("/api/sessions", json={**HARDWARE_SESSION, "duration_s": 0.5})
            assert r.status_code == 201, r.text
            done = wait_status(client, r.json()["id"], ENDED, timeout_s=30.0)
            assert done["status"] == "completed", done
    finally:
        emulator.stop()


def test_injected_loss_is_reported_within_its_binomial_spread(tmp_path):
    p = 0.05
    with EmulatorProcess("--loss", str(p), "--seed", "5") as emulator, \
            _hardware_server(tmp_path, emulator.address) as server, \
            httpx.Client(base_url=server.base, headers=server.headers, timeout=10) as client:
        r = client.post("/api/sessions", json={**HARDWARE_SESSION, "duration_s": 2.0})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        wait_status(client, sid, ("running",) + ENDED)
        streamed = [m["link"] for m in _messages(server.port, 1.5) if m["type"] == "state" and m["periods"] > 0]
        done = wait_status(client, sid, ENDED, timeout_s=30.0)
        assert done["status"] == "completed", done
        final = _device(client)["link"]  # the link as the session left it
        meta = client.get(f"/api/sessions/{sid}/meta.json").json()["device"]["link"]
    assert streamed and all(m["connected"] for m in streamed)
    assert 0.0 < streamed[-1]["state_loss"] < 3 * p  # the loss shows while it runs
    # meta.json's summary and the live record's last figures are the same counters
    assert final["state_loss"] == pytest.approx(meta["state_loss"], abs=1e-12)
    assert final["command_loss"] == pytest.approx(meta["command_loss"], abs=1e-12)
    # the emulator drops each datagram with probability p, both ways: 4 sigma of the binomial
    n_states = meta["states_received"] + meta["states_lost"]
    assert abs(final["state_loss"] - p) < 4 * math.sqrt(p * (1 - p) / n_states), (final, n_states)
    n_commands = meta["commands_sent"]
    assert abs(final["command_loss"] - p) < 4 * math.sqrt(p * (1 - p) / n_commands), (final, n_commands)
    assert meta["bad_datagrams"] == 0 and meta["rtt_ms"]["p99"] < 50.0


def test_an_emergency_stop_reaches_the_emulator_as_a_vent_within_50_ms_under_load(tmp_path):
    """``POST /api/stop`` of a session on the emulator (its own process), with 50 clients polling
    the API from a process of their own: timed from the request to the vent as the emulator logs
    it (--events, on the monotonic clock the processes share), over 30 stops, each in a session of
    its own (a stop latches the vent until the next session's reset).

    Every stop must work on every try: the session ends stopped, the emulator vents on the stop's
    own command (not its watchdog), and its true-state record holds every set-point at zero and
    the vent latched from then until the next session. The latency figure (p99 <= 50 ms) is a
    latency on a shared virtual machine whose host can take the CPU away for tens of milliseconds
    (benchmarks/bench_link.py reports the distribution): it must hold in one of two rounds, as the
    other timing gates do (tests/test_server_load.py). A session that ends before its stop (the
    leg still out of its range of motion, a watchdog vent when the host was held off the
    processor) is not a stop: it is started again, at most 10 times a round."""
    events, record = tmp_path / "events.jsonl", tmp_path / "emulator.csv"
    rounds = []
    # A rig with some joint damping: the leg a stop lets fall comes to rest (the nominal model's
    # leg swings for seconds, in and out of the range of motion the next session must start in).
    with EmulatorProcess("--events", str(events), "--record", str(record), *RESTING_RIG) as emulator, \
            _hardware_server(tmp_path, emulator.address) as server:
        for _ in range(2):
            r = run_hardware_stops(server, events, record, tries=30, pollers=50, poll_interval_s=0.5)
            assert r["problems"] == [] and r["stopped"] == 30, r["problems"]
            assert r["failed_requests"] == 0 and r["requests"] >= 50  # the load ran, and was served
            rounds.append((r["stop_to_vent_p50_ms"], r["stop_to_vent_p99_ms"]))
            if r["stop_to_vent_p99_ms"] <= 50.0:
                return
    raise AssertionError(f"stop-to-vent p50, p99 [ms] per round of 30: {rounds}; limit p99 50 ms "
                         f"(the last round: {r})")
