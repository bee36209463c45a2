"""Against a real ``airgait serve`` process on a free loopback port: a session run, streamed over
the websocket (message rate measured), stopped, its log downloaded and parsed; raw traversal
request lines; and ``kill -9`` of the server mid-session (the loop process vents and exits, the
restarted server reports ``interrupted``)."""

from __future__ import annotations

import http.client
import json
import signal
import time

import pytest

httpx = pytest.importorskip("httpx")
websockets_sync = pytest.importorskip("websockets.sync.client")

from serverproc import TOKEN, ServerProcess, alive, children_of, wait_status  # noqa: E402

from controller.runtime.logs import read_log  # noqa: E402


def raw_get(port: int, path: str, token: str | None = TOKEN, headers: dict | None = None) -> tuple[int, bytes]:
    """One request line exactly as given (http.client does not clean up the path)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    conn.putrequest("GET", path, skip_accept_encoding=True, skip_host="Host" in (headers or {}))
    if token:
        conn.putheader("Authorization", f"Bearer {token}")
    for k, v in (headers or {}).items():
        conn.putheader(k, v)
    conn.endheaders()
    r = conn.getresponse()
    body = r.read()
    conn.close()
    return r.status, body


def test_live_session_stream_stop_and_log(tmp_path):
    with ServerProcess(tmp_path / "sessions") as server, \
            httpx.Client(base_url=server.base, headers=server.headers, timeout=10) as client:
        assert httpx.get(server.base + "/api/orthosis").status_code == 401
        r = client.post("/api/sessions", json={"trajectory": {"frequency_hz": 0.5}, "duration_s": 30.0})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        assert wait_status(client, sid, ("running",))["status"] == "running"
        with websockets_sync.connect(f"ws://127.0.0.1:{server.port}/api/live",
                                     additional_headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
            t0, states = time.monotonic(), []
            while time.monotonic() - t0 < 2.0:
                msg = json.loads(ws.recv(timeout=2.0))
                if msg["type"] == "state":
                    states.append(msg)
            rate = len(states) / (time.monotonic() - t0)
        assert rate >= 25.0, f"live stream at {rate:.1f} Hz"
        seqs = [m["seq"] for m in states]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        times = [m["time_s"] for m in states]
        assert times == sorted(times) and times[-1] - times[0] > 1.5
        # Without the token, or from another origin, the websocket is refused.
        with pytest.raises(Exception):
            with websockets_sync.connect(f"ws://127.0.0.1:{server.port}/api/live") as ws:
                ws.recv(timeout=2.0)
        with pytest.raises(Exception):
            with websockets_sync.connect(f"ws://127.0.0.1:{server.port}/api/live", origin="http://evil.example",
                                         additional_headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
                ws.recv(timeout=2.0)
        assert client.post(f"/api/sessions/{sid}/stop").json()["stopped"] is True
        done = wait_status(client, sid, ("completed", "stopped", "aborted"))
        assert done["status"] == "stopped"
        status, body = raw_get(server.port, f"/api/sessions/{sid}/log.csv")
        assert status == 200
        (tmp_path / "log.csv").write_bytes(body)
        log = read_log(tmp_path / "log.csv")
        assert log.time_s[-1] >= times[-1] - 0.01 and len(log) >= int(times[-1] * 200)
        for evil in ("/api/sessions/../../etc/passwd", "/api/sessions/..%2F..%2Fetc%2Fpasswd/log.csv",
                     "/api/sessions/%2e%2e/meta.json", "/api/sessions/x%00/log.csv", "/api/patients/..%252F..",
                     f"/api/sessions/{sid}/../../index.sqlite", "/api/sessions//etc/passwd/log.csv"):
            status, body = raw_get(server.port, evil)
            assert 400 <= status < 500 and b"root:" not in body, (evil, status)
        assert raw_get(server.port, "/api/health", headers={"Host": "evil.example"})[0] == 400
        # SIGTERM mid-session: the session is stopped and vented, the loop process ends, the port is freed.
        sid2 = client.post("/api/sessions", json={"duration_s": 60.0}).json()["id"]
        wait_status(client, sid2, ("running",))
        loops = server.loop_pids()
    meta = json.loads((tmp_path / "sessions" / sid2 / "meta.json").read_text())
    assert meta["ended"] == "stopped" and "shut down" in meta["reason"] and meta["stop"]["vented_monotonic_s"]
    assert loops and not any(alive(p) for p in loops)
    import socket

    with socket.socket() as s:  # the port is free for the next server (as uvicorn binds: SO_REUSEADDR)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", server.port))


def test_kill_9_mid_session_the_loop_vents_exits_and_restart_reports_interrupted(tmp_path):
    sessions = tmp_path / "sessions"
    server = ServerProcess(sessions).start()
    try:
        with httpx.Client(base_url=server.base, headers=server.headers, timeout=10) as client:
            sid = client.post("/api/sessions", json={"trajectory": {"frequency_hz": 0.5},
                                                     "duration_s": 60.0}).json()["id"]
            wait_status(client, sid, ("running",))
            time.sleep(1.0)
            last = client.get(f"/api/sessions/{sid}").json()["live"]["time_s"]
            t_seen = time.monotonic()
        loops = server.loop_pids()
        assert len(loops) == 1
        helpers = children_of(server.proc.pid)
        t_sent = time.monotonic()
        server.proc.send_signal(signal.SIGKILL)
        at_kill = last + (t_sent - t_seen)  # session time when the server died (a lower bound)
        server.proc.wait(5)
        t_kill = time.monotonic()
        while alive(loops[0]) and time.monotonic() - t_kill < 5.0:
            time.sleep(0.01)
        gone_after = time.monotonic() - t_kill
        assert not alive(loops[0]), "the loop process outlived its server"
        assert gone_after < 2.0
        deadline = time.monotonic() + 5.0
        while any(alive(p) for p in helpers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(alive(p) for p in helpers), "a helper process outlived the server"
    finally:
        server.stop()
    meta = json.loads((sessions / sid / "meta.json").read_text())
    assert meta["ended"] == "interrupted" and meta["stop"]["cause"] == "server_gone"
    assert meta["stop"]["vented_monotonic_s"] is not None
    log = read_log(sessions / sid / "log.csv")
    # At most 100 ms of log lost: the log reaches the session time of the kill.
    assert log.time_s[-1] >= at_kill - 0.1
    with ServerProcess(sessions) as again, \
            httpx.Client(base_url=again.base, headers=again.headers, timeout=10) as client:
        body = client.get(f"/api/sessions/{sid}").json()
        assert body["status"] == "interrupted" and body["reason"]
        assert client.get(f"/api/sessions/{sid}/log.csv").status_code == 200
