"""The live 3D view (viser): the orthosis, its muscles, the reference leg and the ankle paths.

An edge module of the server. :class:`ViewerService` owns a ``viser.ViserServer`` bound to
127.0.0.1 on a port the OS picks (``port=0``; viser's own port search never runs) and a daemon
thread that polls the server's live record (``SessionManager.live()``: the loop process's
shared-memory seqlock, never a wait on the loop) at :data:`POLL_HZ` and updates the scene. The
browser never reaches viser directly: the app serves viser's client page under ``/viewer/`` and
relays its websocket at ``/viewer/ws``, both behind the token (app/server/__init__.py,
security.Guard). No GUI control is registered; the share-URL handlers (a tunnel to the internet)
are removed.

Scene frame: the sagittal plane of docs/conventions.md (hip at the origin, x forward, y up) is
viser's x-z plane (viser's up is +z); viser's y is lateral. Every 2-D point (x, y) of the model is
shown at (x, lateral, y). Scene contents (node names are part of the state summary):

* ``/orthosis/pelvis`` a box (the pelvis bracket carrying the pelvis attachments), ``/orthosis/thigh``
  and ``/orthosis/shank`` cylinders from the measured angles and the link lengths, joint spheres;
* ``/muscles`` six line segments origin -> insertion (controller.model.geometry's attachments),
  coloured by pressure on :func:`pressure_rgb` (0..0.5 MPa, every channel monotone);
* ``/reference/thigh``, ``/reference/shank`` translucent cylinders at the reference angles;
* ``/paths/reference`` the reference ankle path dashed red, ``/paths/measured`` the measured one blue.

Live, the paths are the last :data:`LIVE_POINTS` polled states (a ring; reset when a new session
starts). A finished session (:meth:`ViewerService.show_session`) shows its whole paths from its
log.csv: every k-th row with k = ceil(rows / :data:`MAX_FINISHED_POINTS`) (k = 1 up to that many
rows), plus the last row. Dashes follow the reference's time: segment i is drawn when
floor(t_mid / dash_s) is even, dash_s = period / :data:`DASHES_PER_CYCLE`, so the dashes of every
cycle of a periodic trajectory fall on the same places of the curve.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from controller.model.facts import MUSCLE_NAMES, SEGMENTS
from controller.model.geometry import MuscleGeometry
from controller.model.kinematics import ankle_position_m, knee_position_m
from controller.model.params import OrthosisParams

POLL_HZ = 40.0  # above the 20 Hz with room for a loaded machine's missed ticks
LIVE_POINTS = 800  # 20 s of polled states at 40 Hz
MAX_FINISHED_POINTS = 20000
DASHES_PER_CYCLE = 24  # even: the dash pattern repeats with the period
DEFAULT_DASH_S = 0.05  # when the period is not known
PRESSURE_MAX_MPA = 0.5
VIEWER_HOST = "127.0.0.1"

# Initial camera: a side view of the sagittal plane (x forward to the right, up up). viewer.js
# passes the same numbers in the client's URL.
CAMERA_POSITION = (0.05, -1.45, -0.35)
CAMERA_LOOK_AT = (0.05, 0.0, -0.42)
CAMERA_UP = (0.0, 0.0, 1.0)

# Lateral placement (viser y) of each layer; the camera looks from -y.
Y_LEG, Y_REFERENCE, Y_MUSCLES, Y_PATHS = 0.0, 0.02, -0.04, -0.07
SEGMENT_RADIUS_M = 0.018
MEASURED_RGB = (31, 90, 230)
REFERENCE_RGB = (220, 30, 30)
LEG_RGB = (150, 155, 165)
REFERENCE_LEG_RGB = (220, 90, 90)
REFERENCE_OPACITY = 0.3

# Pressure colour scale: gold (0 MPa) -> orange -> dark red (0.5 MPa); each channel falls
# monotonically, so a higher pressure is always a darker, redder line.
_SCALE_MPA = np.array([0.0, 0.25, 0.5])
_SCALE_RGB = np.array([[235, 200, 60], [230, 110, 30], [150, 0, 20]], dtype=float)
UNKNOWN_RGB = (128, 128, 128)

ACTIVE_STATUSES = ("pending", "approaching", "running", "retreating")


def pressure_rgb(pressure_mpa: float) -> tuple[int, int, int]:
    """The colour of a muscle at this pressure (clamped to 0..0.5 MPa; not finite: grey)."""
    if not math.isfinite(pressure_mpa):
        return UNKNOWN_RGB
    p = min(max(pressure_mpa, 0.0), PRESSURE_MAX_MPA)
    return tuple(int(round(float(np.interp(p, _SCALE_MPA, _SCALE_RGB[:, c])))) for c in range(3))


def to_scene(xy, lateral: float) -> np.ndarray:
    """Sagittal (x, y) points (..., 2) -> viser (x, lateral, y) (..., 3)."""
    xy = np.asarray(xy, dtype=float)
    return np.stack([xy[..., 0], np.full(xy.shape[:-1], lateral), xy[..., 1]], axis=-1)


def segment_pose(start_xy, end_xy, lateral: float) -> tuple[tuple, tuple, float]:
    """(wxyz, centre, length) of a viser cylinder (axis along its z) from start to end."""
    (x0, y0), (x1, y1) = start_xy, end_xy
    dx, dy = x1 - x0, y1 - y0
    length = math.hypot(dx, dy)
    # A rotation by a about viser's y takes z = (0, 0, 1) to (sin a, 0, cos a) = the direction.
    a = math.atan2(dx, dy)
    wxyz = (math.cos(a / 2.0), 0.0, math.sin(a / 2.0), 0.0)
    centre = ((x0 + x1) / 2.0, lateral, (y0 + y1) / 2.0)
    return wxyz, centre, length


class LegGeometry:
    """Points of the orthosis in the sagittal frame, from the parameters (pure maths)."""

    def __init__(self, params: OrthosisParams) -> None:
        self.links = params.links
        self.muscles = MuscleGeometry.from_params(params)
        pelvis = [m.origin_m for m in self.muscles.muscles if SEGMENTS[m.origin_segment] == "pelvis"]
        xs = [p[0] for p in pelvis] or [-0.1, 0.1]
        ys = [p[1] for p in pelvis] or [0.05]
        margin = 0.02
        self.pelvis_box = ((min(xs) + max(xs)) / 2.0, (min(min(ys), 0.0) + max(ys)) / 2.0,
                           max(xs) - min(xs) + 2 * margin, max(ys) - min(min(ys), 0.0) + 2 * margin)

    def joints_m(self, hip_rad: float, knee_rad: float) -> dict[str, tuple[float, float]]:
        knee = knee_position_m(self.links, hip_rad)
        ankle = ankle_position_m(self.links, hip_rad, knee_rad)
        return {"hip": (0.0, 0.0), "knee": (float(knee[0]), float(knee[1])),
                "ankle": (float(ankle[0]), float(ankle[1]))}

    def attachments_m(self, hip_rad: float, knee_rad: float) -> np.ndarray:
        """Origin and insertion (x, y) of each muscle: array (6, 2, 2)."""
        c1, s1 = math.cos(hip_rad), math.sin(hip_rad)
        c12, s12 = math.cos(hip_rad + knee_rad), math.sin(hip_rad + knee_rad)
        d21 = self.links.thigh_length_m
        kx, ky = d21 * c1, -d21 * s1

        def point(segment: int, ab) -> tuple[float, float]:
            a, b = ab
            name = SEGMENTS[segment]
            if name == "pelvis":
                return a, b
            if name == "thigh":  # J + a u(th1) + b n(th1), u = (cos, -sin), n = (sin, cos)
                return a * c1 + b * s1, -a * s1 + b * c1
            return kx + a * c12 + b * s12, ky - a * s12 + b * c12

        return np.array([[point(m.origin_segment, m.origin_m), point(m.insertion_segment, m.insertion_m)]
                         for m in self.muscles.muscles])


def dash_mask(time_s: np.ndarray, period_s: float | None) -> np.ndarray:
    """Which of the segments between consecutive samples are drawn (the dashes)."""
    if time_s.size < 2:
        return np.zeros(0, dtype=bool)
    dash_s = period_s / DASHES_PER_CYCLE if period_s and period_s > 0 else DEFAULT_DASH_S
    mid = 0.5 * (time_s[1:] + time_s[:-1])
    return np.floor(mid / dash_s).astype(np.int64) % 2 == 0


def trajectory_period_s(meta: dict | None) -> float | None:
    """The reference's period from meta.json's trajectory (sine/square: 1/f; recorded: period_s)."""
    traj = (meta or {}).get("trajectory") or {}
    try:
        if traj.get("period_s"):
            return float(traj["period_s"])
        if traj.get("frequency_hz"):
            return 1.0 / float(traj["frequency_hz"])
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return None


class ViewerError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = status, message


class _Paths:
    """The ankle paths shown: time, measured and reference (x, y), bounded."""

    def __init__(self, capacity: int | None) -> None:
        self.capacity = capacity
        self.clear()

    def clear(self) -> None:
        self.time_s: deque | list = deque(maxlen=self.capacity) if self.capacity else []
        self.measured: deque | list = deque(maxlen=self.capacity) if self.capacity else []
        self.reference: deque | list = deque(maxlen=self.capacity) if self.capacity else []

    def append(self, t: float, measured, reference) -> None:
        self.time_s.append(t)
        self.measured.append(measured)
        self.reference.append(reference)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.time_s)
        return (np.array(self.time_s, dtype=float), np.array(self.measured, dtype=float).reshape(n, 2),
                np.array(self.reference, dtype=float).reshape(n, 2))

    def __len__(self) -> int:
        return len(self.time_s)


def _segments(points_xy: np.ndarray, lateral: float, keep: np.ndarray | None = None) -> np.ndarray:
    p = to_scene(points_xy, lateral).astype(np.float32)
    seg = np.stack([p[:-1], p[1:]], axis=1) if len(p) >= 2 else np.zeros((0, 2, 3), np.float32)
    return seg[keep] if keep is not None else seg


class ViewerService:
    """The viser server, its scene and the thread that keeps it live."""

    def __init__(self, manager, params: OrthosisParams, poll_hz: float = POLL_HZ,
                 live_points: int = LIVE_POINTS) -> None:
        self.manager = manager
        self.geometry = LegGeometry(params)
        self.poll_hz = poll_hz
        self.server = None
        self.port: int | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._paths = _Paths(live_points)
        self.mode = "idle"  # idle | live | finished
        self.session_id: str | None = None
        self.session_no: int | None = None
        self.period_s: float | None = None
        self.decimation = 1
        self.log_rows: int | None = None
        self.record: dict[str, Any] = {}
        self.pose = {"hip_rad": math.pi / 2, "knee_rad": 0.0, "hip_ref_rad": math.pi / 2, "knee_ref_rad": 0.0}
        self.pressures_mpa = [0.0] * len(MUSCLE_NAMES)
        self.update_count = 0  # states taken (live: new loop states; finished: shows)
        self.drawn_count = 0  # of them (and redraws) pushed to viser
        self._update_times: deque = deque(maxlen=256)
        self._last_seq: float | None = None
        self._shown_live_no: int | None = None
        self._meta_tries, self._meta_at = 0, 0.0
        self.relay = {"connections": 0, "open": 0, "to_browser_messages": 0, "to_browser_bytes": 0,
                      "from_browser_messages": 0}
        self.nodes: dict[str, Any] = {}

    # ------------------------------------------------------------------------ lifecycle
    def start(self, poll: bool = True) -> None:
        """Start viser and (``poll``) the thread that keeps the scene live; tests call
        :meth:`poll_once` themselves with ``poll=False``."""
        import viser
        from viser import _messages

        # viser prints a banner with its own (unauthenticated, loopback) address: not for users.
        with contextlib.redirect_stdout(io.StringIO()):
            server = viser.ViserServer(host=VIEWER_HOST, port=0, verbose=False)
        # No share tunnel (it would reach the internet): remove its handlers, and the button.
        for message in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
            with contextlib.suppress(Exception):
                server._websock_server.unregister_handler(message)
        server.request_share_url = lambda *a, **k: None  # type: ignore[method-assign]
        server.gui.configure_theme(show_logo=False, show_share_button=False)
        with contextlib.suppress(Exception):  # viser's own panel (scene tree, camera reset), folded away
            server.gui.main_panel.minimize()
        server.initial_camera.position = CAMERA_POSITION
        server.initial_camera.look_at = CAMERA_LOOK_AT
        server.initial_camera.up = CAMERA_UP
        self.server = server
        self.port = server.get_port()
        self._build_scene()
        server.on_client_connect(self.redraw)
        if poll:
            self._thread = threading.Thread(target=self._run, name="airgait-viewer", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
            self.server = None

    # ---------------------------------------------------------------------------- scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        cx, cy, w, h = self.geometry.pelvis_box
        n = self.nodes
        n["pelvis"] = scene.add_box("/orthosis/pelvis", color=(90, 95, 110), dimensions=(w, 0.08, h),
                                    position=(cx, Y_LEG, cy))
        n["hip_joint"] = scene.add_icosphere("/orthosis/hip_joint", radius=0.025, color=(60, 60, 70),
                                             position=(0.0, Y_LEG, 0.0))
        for name, rgb, opacity, lateral, prefix in (("thigh", LEG_RGB, None, Y_LEG, "/orthosis"),
                                                    ("shank", LEG_RGB, None, Y_LEG, "/orthosis"),
                                                    ("ref_thigh", REFERENCE_LEG_RGB, REFERENCE_OPACITY,
                                                     Y_REFERENCE, "/reference"),
                                                    ("ref_shank", REFERENCE_LEG_RGB, REFERENCE_OPACITY,
                                                     Y_REFERENCE, "/reference")):
            node = f"{prefix}/{name.removeprefix('ref_')}"
            n[name] = scene.add_cylinder(node, radius=SEGMENT_RADIUS_M, height=0.1, color=rgb, opacity=opacity,
                                         cast_shadow=False, receive_shadow=False)
        n["knee_joint"] = scene.add_icosphere("/orthosis/knee_joint", radius=0.022, color=(60, 60, 70))
        n["ankle"] = scene.add_icosphere("/orthosis/ankle", radius=0.02, color=MEASURED_RGB)
        n["muscles"] = scene.add_line_segments("/muscles", points=np.zeros((len(MUSCLE_NAMES), 2, 3), np.float32),
                                               colors=np.zeros((len(MUSCLE_NAMES), 2, 3), np.uint8),
                                               thickness=0.012)
        n["path_reference"] = scene.add_line_segments("/paths/reference", points=np.zeros((1, 2, 3), np.float32),
                                                      colors=REFERENCE_RGB, thickness=0.005, visible=False)
        n["path_measured"] = scene.add_line_segments("/paths/measured", points=np.zeros((1, 2, 3), np.float32),
                                                     colors=MEASURED_RGB, thickness=0.005, visible=False)
        self._draw_pose()
        self._draw_paths()

    def _place(self, node: str, start, end, lateral: float) -> None:
        wxyz, centre, length = segment_pose(start, end, lateral)
        handle = self.nodes[node]
        handle.wxyz = wxyz
        handle.position = centre
        length = max(length, 1e-6)
        if abs(handle.height - length) > 1e-9:  # a link's length is constant: sent once
            handle.height = length

    def _draw_pose(self) -> None:
        p = self.pose
        j = self.geometry.joints_m(p["hip_rad"], p["knee_rad"])
        r = self.geometry.joints_m(p["hip_ref_rad"], p["knee_ref_rad"])
        self._place("thigh", j["hip"], j["knee"], Y_LEG)
        self._place("shank", j["knee"], j["ankle"], Y_LEG)
        self._place("ref_thigh", r["hip"], r["knee"], Y_REFERENCE)
        self._place("ref_shank", r["knee"], r["ankle"], Y_REFERENCE)
        self.nodes["knee_joint"].position = (j["knee"][0], Y_LEG, j["knee"][1])
        self.nodes["ankle"].position = (j["ankle"][0], Y_PATHS, j["ankle"][1])
        ends = self.geometry.attachments_m(p["hip_rad"], p["knee_rad"])
        muscles = self.nodes["muscles"]
        muscles.points = to_scene(ends, Y_MUSCLES).astype(np.float32)
        colours = np.array([pressure_rgb(v) for v in self.pressures_mpa], dtype=np.uint8)
        muscles.colors = np.repeat(colours[:, None, :], 2, axis=1)

    def _draw_paths(self) -> None:
        t, measured, reference = self._paths.arrays()
        for key, xy, keep in (("path_measured", measured, None),
                              ("path_reference", reference, dash_mask(t, self.period_s))):
            seg = _segments(xy, Y_PATHS, keep)
            handle = self.nodes[key]
            if len(seg) == 0:
                handle.visible = False
                continue
            handle.points = seg
            handle.visible = True

    def watched(self) -> bool:
        """Whether a client is connected to viser (through the relay)."""
        try:
            return bool(self.server._websock_server._live_connections)
        except AttributeError:  # another viser: draw always
            return True

    def _draw(self, force: bool = False) -> None:
        """Push the state to viser's scene, and count the update.

        Unwatched (no client), the state moves on but viser is left alone: its updates cost the
        server process ~2 ms each, for nobody. A client that connects gets the scene redrawn
        (:meth:`redraw`, on viser's connect callback) and every update after."""
        if force or self.watched():
            # One atomic group: the client applies pose and paths together, and viser wakes its
            # event loop once per update instead of once per property.
            with self.server.atomic():
                self._draw_pose()
                self._draw_paths()
            self.drawn_count += 1
        self.update_count += 1
        self._update_times.append(time.monotonic())

    def redraw(self, *_args) -> None:
        with self._lock:
            if self.server is not None:
                with self.server.atomic():
                    self._draw_pose()
                    self._draw_paths()
                self.drawn_count += 1

    # ----------------------------------------------------------------------------- live
    def _run(self) -> None:
        period = 1.0 / self.poll_hz
        next_at = time.monotonic()
        while not self._stop.is_set():
            try:
                self.poll_once()
            except Exception:  # the view must never take the server down; try again next period
                pass
            next_at = max(next_at + period, time.monotonic())
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def poll_once(self) -> bool:
        """Read the live record; update the scene if it is a new loop state. True if updated."""
        rec = self.manager.live()
        if rec is None or rec.get("session_id") is None or rec.get("status") == "pending":
            return False  # pending: the loop has not written a state of this session yet
        seq = rec.get("seq")
        with self._lock:
            session_no = int(rec.get("session_no", 0))
            active = rec.get("status") in ACTIVE_STATUSES
            if self.mode == "finished":
                # A finished session stays shown until another session runs.
                if not active or session_no == self._shown_live_no:
                    return False
            if session_no != self.session_no or self.mode != "live":
                self._start_live(rec, session_no)  # a new session (or the server's first look)
            if self.period_s is None and self._meta_tries < 40 and time.monotonic() - self._meta_at > 0.5:
                # meta.json appears once the loop has started the session: look again, bounded.
                self._meta_tries += 1
                self._meta_at = time.monotonic()
                self.period_s = trajectory_period_s(self._read_meta(self.session_id))
            if seq == self._last_seq:
                return False
            self._last_seq = seq
            self.record = rec
            self.pose = {k: float(rec[k]) for k in ("hip_rad", "knee_rad", "hip_ref_rad", "knee_ref_rad")}
            self.pressures_mpa = [float(rec.get(f"p_{m}_mpa", 0.0)) for m in MUSCLE_NAMES]
            measured = ankle_position_m(self.geometry.links, self.pose["hip_rad"], self.pose["knee_rad"])
            reference = ankle_position_m(self.geometry.links, self.pose["hip_ref_rad"], self.pose["knee_ref_rad"])
            self._paths.append(float(rec["time_s"]), measured, reference)
            self._draw()
        return True

    def _start_live(self, rec: dict, session_no: int) -> None:
        self.mode = "live"
        self.session_no = session_no
        self.session_id = rec.get("session_id")
        self._paths = _Paths(self._paths.capacity or LIVE_POINTS)
        self._last_seq = None
        self.decimation, self.log_rows = 1, None
        self.period_s = trajectory_period_s(self._read_meta(self.session_id))
        self._meta_tries, self._meta_at = 0, time.monotonic()

    def _read_meta(self, session_id: str | None) -> dict | None:
        if session_id is None:
            return None
        try:
            folder = self.manager.store.session_dir(session_id)
            return json.loads((Path(folder) / "meta.json").read_text(encoding="utf-8"))
        except Exception:
            return None

    # ------------------------------------------------------------------------- finished
    def show_session(self, session_id: str) -> dict:
        """Show a session's whole paths from its log.csv (ViewerError 404/422 if it cannot)."""
        store = self.manager.store
        try:
            folder = Path(store.session_dir(session_id))
        except Exception as error:
            raise ViewerError(404, f"session_id: {error}") from None
        if store.get_session(session_id) is None:
            raise ViewerError(404, f"session_id: no session '{session_id}'")
        log = folder / "log.csv"
        if not log.is_file():
            raise ViewerError(404, f"session_id: session '{session_id}' has no log.csv")
        cur = self.manager.current
        live = self.manager.live()
        if cur is not None and cur.get("id") == session_id and live is not None \
                and live.get("session_id") == session_id:
            with self._lock:  # the running session: follow it live
                self.mode = "idle"
                self.session_no = None
            self.poll_once()
            return self.state()
        columns = read_log_paths(log)
        meta = self._read_meta(session_id)
        with self._lock:
            self.mode = "finished"
            self.session_id = session_id
            self.session_no = None
            self._shown_live_no = int(live["session_no"]) if live is not None else None
            self.period_s = trajectory_period_s(meta)
            self.decimation, self.log_rows = columns["decimation"], columns["rows"]
            paths = _Paths(None)
            t, hip, knee = columns["time_s"], columns["hip_rad"], columns["knee_rad"]
            href, kref = columns["hip_ref_rad"], columns["knee_ref_rad"]
            measured = np.stack(ankle_position_m(self.geometry.links, hip, knee), axis=-1)
            reference = np.stack(ankle_position_m(self.geometry.links, href, kref), axis=-1)
            paths.time_s, paths.measured, paths.reference = list(t), list(measured), list(reference)
            self._paths = paths
            last = -1
            self.pose = {"hip_rad": float(hip[last]), "knee_rad": float(knee[last]),
                         "hip_ref_rad": float(href[last]), "knee_ref_rad": float(kref[last])}
            self.pressures_mpa = [float(v) for v in columns["pressure_mpa"][last]]
            self.record = {"session_id": session_id, "time_s": float(t[last]), "phase": None,
                           "seq": None}
            self._last_seq = None
            self._draw(force=True)
        return self.state()

    # ---------------------------------------------------------------------------- state
    def updates_per_s(self, window_s: float = 2.0) -> float:
        now = time.monotonic()
        times = [t for t in self._update_times if now - t <= window_s]
        if len(times) < 2:
            return 0.0
        return (len(times) - 1) / max(times[-1] - times[0], 1e-9)

    def state(self, points: bool = False) -> dict:
        names = MUSCLE_NAMES
        with self._lock:
            p = dict(self.pose)
            j = self.geometry.joints_m(p["hip_rad"], p["knee_rad"])
            r = self.geometry.joints_m(p["hip_ref_rad"], p["knee_ref_rad"])
            ends = self.geometry.attachments_m(p["hip_rad"], p["knee_rad"])
            t, measured, reference = self._paths.arrays()
            keep = dash_mask(t, self.period_s)
            out = {
                "enabled": True, "host": VIEWER_HOST, "port": self.port,
                "mode": self.mode, "session_id": self.session_id,
                "time_s": self.record.get("time_s"),
                "seq": int(self.record["seq"]) if self.record.get("seq") is not None else None,
                "phase": self.record.get("phase"),
                "update_count": self.update_count, "drawn_count": self.drawn_count,
                "updates_per_s": self.updates_per_s(),
                "clients": len(self.server.get_clients()) if self.server is not None else 0,
                "relay": dict(self.relay),
                "pose": {**p, "knee_m": list(j["knee"]), "ankle_m": list(j["ankle"]),
                         "ankle_ref_m": list(r["ankle"])},
                "muscles": [{"name": name, "pressure_mpa": pm, "rgb": list(pressure_rgb(pm)),
                             "origin_m": ends[i, 0].tolist(), "insertion_m": ends[i, 1].tolist()}
                            for i, (name, pm) in enumerate(zip(names, self.pressures_mpa))],
                "paths": {"points": len(t), "capacity": self._paths.capacity, "decimation": self.decimation,
                          "log_rows": self.log_rows, "period_s": self.period_s,
                          "reference_dashes": int(keep.sum()), "reference_gaps": int((~keep).sum())},
                "nodes": sorted(h.name for h in self.nodes.values()),
            }
            if points:
                out["points"] = {"time_s": t.tolist(), "measured_m": measured.tolist(),
                                 "reference_m": reference.tolist()}
        return out


def disabled_state() -> dict:
    return {"enabled": False, "host": VIEWER_HOST, "port": None, "mode": "off", "session_id": None,
            "time_s": None, "seq": None, "phase": None, "update_count": 0, "drawn_count": 0, "updates_per_s": 0.0,
            "clients": 0,
            "relay": {"connections": 0, "open": 0, "to_browser_messages": 0, "to_browser_bytes": 0,
                      "from_browser_messages": 0},
            "pose": None, "muscles": [], "paths": None, "nodes": []}


def read_log_paths(path: Path, max_points: int = MAX_FINISHED_POINTS) -> dict:
    """The angles, reference angles and pressures of a log.csv, every k-th row (and the last).

    k = ceil(rows / max_points). Pressures: the measured ones when the log has them, else the
    commanded. ViewerError(422) when a column is missing, a value is not a number, or no row."""
    with open(path, "rb") as handle:
        rows = max(0, sum(chunk.count(b"\n") for chunk in iter(lambda: handle.read(1 << 20), b"")) - 1)
    k = max(1, math.ceil(rows / max_points)) if rows else 1
    need = ("time_s", "hip_rad", "knee_rad", "hip_ref_rad", "knee_ref_rad")
    with open(path, newline="", encoding="utf-8", errors="replace") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise ViewerError(422, f"session_id: {path.name} is empty")
        index = {name.strip(): i for i, name in enumerate(header)}
        missing = [c for c in need if c not in index]
        if missing:
            raise ViewerError(422, f"session_id: {path.name} has no column {', '.join(missing)}")
        pcols = []
        for m in MUSCLE_NAMES:
            col = f"p_meas_{m}_mpa" if f"p_meas_{m}_mpa" in index else f"p_cmd_{m}_mpa"
            pcols.append(index.get(col))
        cols = [index[c] for c in need]
        kept: list[list[float]] = []
        last = None
        n = 0
        for line_no, row in enumerate(reader, start=2):
            if not row:
                continue
            try:
                values = [float(row[i]) for i in cols] + [float(row[i]) if i is not None and i < len(row)
                                                          else math.nan for i in pcols]
            except (ValueError, IndexError):
                raise ViewerError(422, f"session_id: {path.name} line {line_no}: not a number where "
                                       f"{', '.join(need)} should be") from None
            if n % k == 0:
                kept.append(values)
                last = None
            else:
                last = values
            n += 1
        if last is not None:
            kept.append(last)
    if not kept:
        raise ViewerError(422, f"session_id: {path.name} has no rows yet")
    a = np.array(kept, dtype=float)
    return {"time_s": a[:, 0], "hip_rad": a[:, 1], "knee_rad": a[:, 2], "hip_ref_rad": a[:, 3],
            "knee_ref_rad": a[:, 4], "pressure_mpa": a[:, 5:], "decimation": k, "rows": n}
