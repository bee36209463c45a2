"""The 3D view (app/server/viewer.py, relay.py): scene maths, the scene kept live from a real
``airgait serve``, its relay and its authentication, and a finished session's whole paths.

Cross-checks: muscle ends against controller.model.geometry's lengths; the paths against
controller.model.kinematics and the log read back by controller.runtime.logs; viser's messages
decoded off the relayed websocket; the listening socket read from /proc/net/tcp.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

httpx = pytest.importorskip("httpx")
websockets = pytest.importorskip("websockets")
ws_client = pytest.importorskip("websockets.sync.client")
viser = pytest.importorskip("viser")

from serverproc import TOKEN, ServerProcess, wait_status  # noqa: E402

from app.server.viewer import (  # noqa: E402
    DASHES_PER_CYCLE, POLL_HZ, LegGeometry, ViewerError, ViewerService, dash_mask, pressure_rgb, read_log_paths,
    segment_pose, to_scene)
from controller.model.facts import MUSCLE_NAMES  # noqa: E402
from controller.model.geometry import MuscleGeometry  # noqa: E402
from controller.model.kinematics import ankle_path_m, ankle_position_m  # noqa: E402
from controller.runtime.logs import read_log  # noqa: E402

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SUBPROTOCOL = f"viser-v{viser.__version__}"


# ----------------------------------------------------------------------------- scene maths
def test_pressure_colour_scale_is_monotone_and_clamped():
    p = np.linspace(0.0, 0.5, 101)
    rgb = np.array([pressure_rgb(float(v)) for v in p])
    # Every channel falls (never rises) with pressure, and the luminance falls strictly: a monotone
    # scale, readable in grey too (from light at 0 MPa to dark at 0.5 MPa).
    assert np.all(np.diff(rgb, axis=0) <= 0)
    luminance = rgb @ np.array([0.2126, 0.7152, 0.0722])
    assert np.all(np.diff(luminance) < 0) and luminance[0] - luminance[-1] > 100
    assert pressure_rgb(-0.2) == pressure_rgb(0.0) and pressure_rgb(0.9) == pressure_rgb(0.5)
    assert pressure_rgb(float("nan")) not in {tuple(c) for c in rgb}


def test_muscle_ends_have_the_model_lengths(params):
    leg = LegGeometry(params)
    geometry = MuscleGeometry.from_params(params)
    rng = np.random.default_rng(3)
    for hip, knee in zip(rng.uniform(math.pi / 2 - 0.6, math.pi / 2 + 0.6, 25), rng.uniform(-0.05, 1.3, 25)):
        ends = leg.attachments_m(hip, knee)
        lengths = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
        np.testing.assert_allclose(lengths, geometry.at(hip, knee).length_m, atol=1e-12)
        joints = leg.joints_m(hip, knee)
        np.testing.assert_allclose(joints["ankle"], ankle_position_m(params.links, hip, knee), atol=1e-15)


def _rotate(wxyz, v):
    w, x, y, z = wxyz
    q = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2 * np.cross(q, np.cross(q, v) + w * v)


def test_segment_pose_puts_the_cylinder_between_its_joints():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        wxyz, centre, length = segment_pose(a, b, 0.3)
        axis = _rotate(wxyz, (0.0, 0.0, 1.0))  # a viser cylinder's axis is its local z
        assert abs(np.linalg.norm(wxyz) - 1) < 1e-12
        np.testing.assert_allclose(np.asarray(centre) + axis * length / 2, to_scene(b, 0.3), atol=1e-12)
        np.testing.assert_allclose(np.asarray(centre) - axis * length / 2, to_scene(a, 0.3), atol=1e-12)


def test_dashes_repeat_with_the_period():
    period = 2.0
    t = np.arange(0.0, 3 * period, 0.01)
    mask = dash_mask(t, period)
    per_cycle = len(t) // 3
    np.testing.assert_array_equal(mask[:per_cycle - 1], mask[per_cycle:2 * per_cycle - 1])
    # Dashes and gaps alternate, DASHES_PER_CYCLE / 2 dashes in a cycle.
    starts = np.flatnonzero(np.diff(mask[:per_cycle].astype(int)) == 1)
    assert abs(len(starts) - DASHES_PER_CYCLE / 2) <= 1
    assert 0.4 < mask.mean() < 0.6


def _write_log(path: Path, n: int) -> np.ndarray:
    t = np.arange(n) * 0.005
    cols = ["time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad"] + [f"p_cmd_{m}_mpa" for m in MUSCLE_NAMES]
    data = np.column_stack([t, 1.5 + 0.1 * np.sin(t), 0.3 + 0.2 * np.sin(t), 1.5 + 0.1 * np.sin(t - 0.05),
                            0.3 + 0.2 * np.sin(t - 0.05)] + [np.full(n, 0.05 * (i + 1)) for i in range(6)])
    path.write_text(",".join(cols) + "\n" + "\n".join(",".join(repr(float(v)) for v in row) for row in data) + "\n")
    return data


@pytest.mark.parametrize("n, max_points", [(2500, 1000), (999, 1000), (2000, 1000), (1, 10)])
def test_log_decimation_keeps_every_kth_row_and_the_last(tmp_path, n, max_points):
    data = _write_log(tmp_path / "log.csv", n)
    out = read_log_paths(tmp_path / "log.csv", max_points=max_points)
    k = max(1, math.ceil(n / max_points))
    rows = sorted(set(range(0, n, k)) | {n - 1})
    assert out["decimation"] == k and out["rows"] == n and len(out["time_s"]) == len(rows) <= max_points + 1
    np.testing.assert_array_equal(out["time_s"], data[rows, 0])
    np.testing.assert_array_equal(out["hip_rad"], data[rows, 3])


def test_log_errors_name_the_problem(tmp_path):
    bad = tmp_path / "log.csv"
    bad.write_text("time_s,hip_rad\n0,1\n")
    with pytest.raises(ViewerError) as err:
        read_log_paths(bad)
    assert err.value.status == 422 and "knee_rad" in err.value.message
    _write_log(bad, 0)
    with pytest.raises(ViewerError, match="no rows"):
        read_log_paths(bad)


class _FakeManager:
    """The two things the view reads from the server: live() and the store (unused here)."""

    current = None
    store = None

    def __init__(self) -> None:
        self.record = None

    def live(self):
        return dict(self.record) if self.record else None


def _record(session_no: int, seq: int, t: float, status: str = "running") -> dict:
    rec = {"session_no": session_no, "session_id": f"s{session_no}", "seq": float(seq), "time_s": t, "status": status,
           "phase": "run", "hip_rad": 1.5 + 0.2 * math.sin(t), "knee_rad": 0.4 + 0.3 * math.sin(t),
           "hip_ref_rad": 1.5 + 0.2 * math.sin(t + 0.1), "knee_ref_rad": 0.4 + 0.3 * math.sin(t + 0.1)}
    rec.update({f"p_{m}_mpa": 0.08 * i for i, m in enumerate(MUSCLE_NAMES)})
    return rec


def _listening_addresses(port: int) -> set[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    out = set()
    for name in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            addr, port_hex = fields[1].rsplit(":", 1)
            if int(port_hex, 16) == port and fields[3] == "0A":  # LISTEN
                if name == "tcp":
                    out.add(".".join(str(b) for b in reversed(bytes.fromhex(addr))))
                else:
                    out.add(addr)
    return out


def test_service_scene_follows_records_bounded_and_resets(params):
    mgr = _FakeManager()
    svc = ViewerService(mgr, params, live_points=50)
    svc.start(poll=False)  # this test polls itself
    try:
        assert _listening_addresses(svc.port) == {"127.0.0.1"}
        # The share tunnel (to the internet) is gone: no handler, and the method is inert.
        from viser import _messages

        assert _messages.ShareUrlRequest not in svc.server._websock_server._incoming_handlers
        assert svc.server.request_share_url() is None
        # Unwatched, the state moves on and viser is left alone.
        for seq in range(10):
            mgr.record = _record(1, seq, seq * 0.03)
            assert svc.poll_once()
        assert svc.update_count == 10 and svc.drawn_count == 0
        watcher = ws_client.connect(f"ws://127.0.0.1:{svc.port}", subprotocols=[SUBPROTOCOL], max_size=None)
        deadline = time.monotonic() + 5
        while not svc.watched() and time.monotonic() < deadline:
            time.sleep(0.01)
        for seq in range(10, 80):
            mgr.record = _record(1, seq, seq * 0.03)
            assert svc.poll_once()
            assert not svc.poll_once()  # the same loop state: no update
        state = svc.state(points=True)
        assert state["mode"] == "live" and state["session_id"] == "s1" and state["update_count"] == 80
        assert state["drawn_count"] >= 70
        assert state["paths"]["points"] == 50  # the ring's bound
        rec = mgr.record
        measured = svc.nodes["path_measured"].points
        expected = ankle_path_m(params.links, np.array([_record(1, s, s * 0.03)["hip_rad"] for s in range(30, 80)]),
                                np.array([_record(1, s, s * 0.03)["knee_rad"] for s in range(30, 80)]))
        np.testing.assert_allclose(state["points"]["measured_m"], expected, atol=1e-12)
        # What viser holds is those points, as segments in the scene frame.
        np.testing.assert_allclose(measured[:, 0, [0, 2]], expected[:-1], atol=1e-6)
        np.testing.assert_allclose(measured[:, 1, [0, 2]], expected[1:], atol=1e-6)
        assert len(svc.nodes["path_reference"].points) == state["paths"]["reference_dashes"] < 49
        # The thigh's cylinder ends at the knee of the measured angles.
        thigh = svc.nodes["thigh"]
        axis = _rotate(thigh.wxyz, (0, 0, 1))
        knee = np.asarray(thigh.position) + axis * thigh.height / 2
        np.testing.assert_allclose(knee[[0, 2]], state["pose"]["knee_m"], atol=1e-6)
        assert state["pose"]["hip_rad"] == rec["hip_rad"]
        colours = svc.nodes["muscles"].colors
        assert [tuple(c) for c in colours[:, 0]] == [pressure_rgb(rec[f"p_{m}_mpa"]) for m in MUSCLE_NAMES]
        # A new session: the paths start again.
        mgr.record = _record(2, 1, 0.0)
        assert svc.poll_once()
        state = svc.state()
        assert state["session_id"] == "s2" and state["paths"]["points"] == 1
        # A pending session (no loop state yet) draws nothing.
        mgr.record = _record(3, 0, 0.0, status="pending")
        assert not svc.poll_once()
        watcher.close()
    finally:
        svc.close()


def test_no_viewer_app(tmp_path):
    from fastapi.testclient import TestClient

    from app.server import create_app

    app = create_app(tmp_path / "s", token=TOKEN, allowed_hosts=("testserver",), viewer=False)
    with TestClient(app, headers=AUTH) as client:
        state = client.get("/api/viewer/state").json()
        assert state["enabled"] is False and state["port"] is None
        assert client.get("/viewer/").status_code == 503
        r = client.post("/api/viewer/show", json={"session_id": "x"})
        assert r.status_code == 503 and "off" in r.json()["detail"]


# ------------------------------------------------------------------------ a live server
def decode_viser(frame: bytes) -> list[dict]:
    """viser's wire format: sizes, zstd-compressed msgpack, binary buffers (viser/infra/_infra.py)."""
    import msgspec
    import zstandard

    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with ServerProcess(tmp_path_factory.mktemp("viewer-sessions")) as srv:
        yield srv


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.base, headers=AUTH, timeout=10) as c:
        yield c


@pytest.fixture(scope="module")
def finished(client):
    """A short session, run live while its scene is sampled; then completed."""
    r = client.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5}, "duration_s": 3.0})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    samples = []
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        t_before = time.monotonic()
        state = client.get("/api/viewer/state").json()
        live = client.get(f"/api/sessions/{sid}").json()
        samples.append((t_before, state, live, time.monotonic()))
        if live["status"] in ("completed", "stopped", "aborted"):
            break
        time.sleep(0.1)
    done = wait_status(client, sid, ("completed", "stopped", "aborted"), 20)
    assert done["status"] == "completed", done
    return sid, samples


def test_token_less_sees_neither_page_nor_websocket(server):
    assert httpx.get(server.base + "/viewer/").status_code == 401
    assert httpx.get(server.base + "/viewer/?websocket=x").status_code == 401
    assert httpx.get(server.base + "/api/viewer/state").status_code == 401
    assert httpx.get(server.base + "/viewer/", headers={"Authorization": "Bearer wrong"}).status_code == 401
    # With the token but under another host name (DNS rebinding): refused as for /api.
    assert httpx.get(server.base + "/viewer/", headers={**AUTH, "Host": "evil.example"}).status_code == 400

    def refused(headers):
        with pytest.raises(websockets.exceptions.InvalidStatus) as err:
            with ws_client.connect(f"ws://127.0.0.1:{server.port}/viewer/ws", additional_headers=headers,
                                   subprotocols=[SUBPROTOCOL], open_timeout=5):
                pass
        return err.value.response.status_code

    assert refused({}) in (401, 403)
    # The token from another site's page (cross-site websocket hijacking) is refused too.
    assert refused({**AUTH, "Origin": "http://evil.example"}) == 403
    page = httpx.get(server.base + "/viewer/", headers=AUTH)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert b"<title>Viser</title>" in page.content


def test_viser_listens_on_loopback_only(client):
    state = client.get("/api/viewer/state").json()
    assert state["enabled"] and state["host"] == "127.0.0.1" and state["port"]
    assert _listening_addresses(state["port"]) == {"127.0.0.1"}


def test_relay_passes_the_scene(server, client):
    def receive(seconds: float):
        names, kinds, frames = set(), set(), 0
        with ws_client.connect(f"ws://127.0.0.1:{server.port}/viewer/ws", additional_headers=AUTH,
                               subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=5) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            end = time.monotonic() + seconds
            while time.monotonic() < end and "/paths/measured" not in names:
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                frames += 1
                messages = [m for m in decode_viser(frame) if isinstance(m, dict)]
                names |= {m.get("name") for m in messages}
                kinds |= {m.get("type") for m in messages}
        return frames, names, kinds

    before = client.get("/api/viewer/state").json()["relay"]
    frames, names, kinds = receive(5.0)
    # No GUI control in it: no message that creates a GUI component, panel or modal.
    from viser import _messages

    gui = [k for k in kinds if isinstance(getattr(_messages, k or "", None), type) and issubclass(
        getattr(_messages, k), (_messages._CreateGuiComponentMessage, _messages.GuiPanelMessage,
                                _messages.GuiModalMessage))]
    assert gui == [] and "LineSegmentsMessage" in kinds and "CylinderMessage" in kinds
    assert frames >= 1
    assert {"/orthosis/pelvis", "/orthosis/thigh", "/orthosis/shank", "/reference/thigh", "/reference/shank",
            "/muscles", "/paths/reference", "/paths/measured"} <= names
    after = client.get("/api/viewer/state").json()["relay"]
    assert after["connections"] == before["connections"] + 1
    assert after["to_browser_messages"] >= before["to_browser_messages"] + frames
    deadline = time.monotonic() + 5
    while client.get("/api/viewer/state").json()["relay"]["open"] != before["open"] and time.monotonic() < deadline:
        time.sleep(0.05)  # both sides closed
    assert client.get("/api/viewer/state").json()["relay"]["open"] == before["open"]


def test_scene_follows_the_running_session(client, server, finished, params):
    sid, samples = finished
    log = read_log(server.sessions_dir / sid)
    running = [(t, s, live, t_after) for t, s, live, t_after in samples
               if s["session_id"] == sid and s["mode"] == "live" and live["status"] != "pending" and s["seq"]]
    assert len(running) >= 10
    times = np.array([s["time_s"] for _, s, _, _ in running])
    hips = np.array([s["pose"]["hip_rad"] for _, s, _, _ in running])
    assert np.all(np.diff(times) >= 0) and np.ptp(hips) > 0.1  # the leg moves
    log_t = log.time_s
    for t_before, s, live, t_after in running:
        pose = s["pose"]
        # The state shown is a loop state of the log (the log keeps 9 significant digits).
        i = int(np.argmin(np.abs(log_t - s["time_s"])))
        assert abs(log_t[i] - s["time_s"]) < 1e-6
        for key in ("hip_rad", "knee_rad", "hip_ref_rad", "knee_ref_rad"):
            assert abs(log[key][i] - pose[key]) < 1e-6, key
        np.testing.assert_allclose(pose["ankle_m"], ankle_position_m(params.links, pose["hip_rad"], pose["knee_rad"]),
                                   atol=1e-12)
        # ... and a fresh one: the session's live state, read just after, is ahead of it by at most
        # the two requests' time (the simulator runs in real time) and one poll period (25 ms), with
        # a period again for the poll thread's jitter and a loop period (5 ms).
        if live.get("live"):
            assert 0.0 <= live["live"]["time_s"] - s["time_s"] <= (t_after - t_before) + 2 / POLL_HZ + 0.005 + 0.01
    # Path points grow at >= 20 Hz while it runs (the live rate).
    (t0, s0, _, _), (t1, s1, _, _) = running[0], running[-1]
    if s1["paths"]["points"] < s1["paths"]["capacity"]:
        rate = (s1["paths"]["points"] - s0["paths"]["points"]) / (t1 - t0)
        assert rate >= 20.0, rate
    assert s1["updates_per_s"] >= 20.0 or s1["time_s"] >= log_t[-1] - 0.5
    assert s1["paths"]["period_s"] == pytest.approx(2.0)


def test_show_a_finished_session_whole(client, server, finished, params):
    sid, _ = finished
    log = read_log(server.sessions_dir / sid)
    r = client.post("/api/viewer/show", json={"session_id": sid})
    assert r.status_code == 200, r.text
    state = client.get("/api/viewer/state", params={"points": "true"}).json()
    assert state["mode"] == "finished" and state["session_id"] == sid
    paths, pts = state["paths"], state["points"]
    assert paths["log_rows"] == len(log) and paths["decimation"] == 1 and paths["points"] == len(log)
    np.testing.assert_array_equal(pts["time_s"], log.time_s)
    np.testing.assert_allclose(pts["measured_m"], ankle_path_m(params.links, log["hip_rad"], log["knee_rad"]),
                               atol=1e-9, rtol=0)
    np.testing.assert_allclose(pts["reference_m"], ankle_path_m(params.links, log["hip_ref_rad"],
                                                                log["knee_ref_rad"]), atol=1e-9, rtol=0)
    assert paths["reference_dashes"] > 0 and paths["reference_gaps"] > 0
    # The pose and the muscle colours are the last row's; colours follow the pressures monotonically.
    assert state["pose"]["hip_rad"] == log["hip_rad"][-1]
    pressures = [log[f"p_meas_{m}_mpa"][-1] for m in MUSCLE_NAMES]
    muscles = state["muscles"]
    assert [m["pressure_mpa"] for m in muscles] == pressures
    assert [tuple(m["rgb"]) for m in muscles] == [pressure_rgb(p) for p in pressures]
    order = np.argsort(pressures)
    rgb = np.array([muscles[i]["rgb"] for i in order])
    assert np.all(np.diff(rgb, axis=0) <= 0)
    # It stays shown (the loop's last state does not replace it).
    time.sleep(0.2)
    assert client.get("/api/viewer/state").json()["mode"] == "finished"


def test_show_errors(client):
    r = client.post("/api/viewer/show", json={"session_id": "no-such-session"})
    assert r.status_code == 404 and "no-such-session" in r.json()["detail"]
    r = client.post("/api/viewer/show", json={"session_id": "../etc"})
    assert r.status_code == 422 and "session_id" in r.json()["detail"][0]["msg"]
    r = client.post("/api/viewer/show", json={})
    assert r.status_code == 422
