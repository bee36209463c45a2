"""A second, independently written plant of the orthosis, for testing the diagnosis (tests only).

It shares nothing numerical with controller/sim: the rigid body from its Lagrangian (gravity as
the gradient of the potential), muscle lengths from the attachment points and moment arms by
central differences of the length, regulators and the leg integrated together by scipy's
classic RK4 at 800 Hz (or scipy's adaptive RK45, solve_ivp, one solve per control period) on the
piecewise-constant commands, Coulomb friction and hysteresis
smoothed with arctan over other speeds, and sensors with a different noise: Gaussian plus a
potentiometer's quantization. It may also carry effects outside the catalogue (drifting sensor
gain, valve dead band, intermittent contact, muscle fatigue) and an initial state the log does
not record.

The commands come from the paper's controller (open loop: it does not read the measurement), so a
log is generated without a closed loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from controller.control.controllers import make_controller
from controller.interface.device import Measurement
from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES
from controller.model.orthosis import OrthosisModel

HANG = (math.pi / 2.0, 0.0)


@dataclass
class Rig:
    """Effects of the independent rig (catalogue causes by their estimate keys, and others)."""

    time_constant_s: list = field(default_factory=lambda: [None] * 6)  # None: nominal
    delay_s: list = field(default_factory=lambda: [0.0] * 6)
    hysteresis_n: list = field(default_factory=lambda: [0.0] * 6)
    force_factor: list = field(default_factory=lambda: [1.0] * 6)
    supply_mpa: float | None = None
    coulomb_nm: list = field(default_factory=lambda: [0.0, 0.0])
    damping_nms_per_rad: list = field(default_factory=lambda: [None, None])  # total; None: nominal
    stiffness_nm_per_rad: list = field(default_factory=lambda: [0.0, 0.0])
    extra_mass_kg: dict = field(default_factory=lambda: {"thigh": 0.0, "shank": 0.0})
    offset_rad: list = field(default_factory=lambda: [0.0, 0.0])
    # outside the catalogue
    gain_drift_per_s: float = 0.0  # sensor gain about the hanging posture grows by this per second
    dead_band_mpa: float = 0.0  # commands below it give no pressure; above, the excess minus it
    contact: tuple | None = None  # (hip angle below which a spring pushes back [rad], N m/rad, on-time fraction)
    fatigue_per_s: float = 0.0  # all muscles lose this force fraction per second

    def apply(self, cause: str, where: str, value: float) -> "Rig":
        muscles = range(6) if where == "all" else [MUSCLE_NAMES.index(where)] if where in MUSCLE_NAMES else []
        joints = range(2) if where == "all" else [JOINT_NAMES.index(where)] if where in JOINT_NAMES else []
        for i in muscles:
            {"pneumatic_lag": self.time_constant_s, "pneumatic_delay": self.delay_s, "hysteresis": self.hysteresis_n,
             "muscle_weakness": self.force_factor}.get(cause, [0] * 6)[i] = value
        for j in joints:
            {"coulomb_friction": self.coulomb_nm, "viscous_friction": self.damping_nms_per_rad,
             "passive_stiffness": self.stiffness_nm_per_rad, "sensor_offset": self.offset_rad}.get(cause, [0, 0])[j] = value
        if cause == "supply_limit":
            self.supply_mpa = value
        if cause == "extra_mass":
            self.extra_mass_kg[where] += value
        return self


def _point(segment: str, ab, th1: float, th2: float, l1: float):
    a, b = ab
    if segment == "pelvis":
        return np.array([a, b])
    phi = th1 if segment == "thigh" else th1 + th2
    base = np.zeros(2) if segment == "thigh" else l1 * np.array([math.cos(th1), -math.sin(th1)])
    return base + a * np.array([math.cos(phi), -math.sin(phi)]) + b * np.array([math.sin(phi), math.cos(phi)])


class IndependentPlant:
    def __init__(self, params, rig: Rig | None = None, method: str = "rk4") -> None:
        self.p = params
        self.method = method
        self.rig = rig or Rig()
        L = params.links
        self.m1 = L.thigh_mass_kg + self.rig.extra_mass_kg["thigh"]
        self.m2 = L.shank_mass_kg + self.rig.extra_mass_kg["shank"]
        self.i1, self.i2 = L.thigh_inertia_kgm2, L.shank_inertia_kgm2
        self.d1, self.d2, self.l1, self.g = L.thigh_com_m, L.shank_com_m, L.thigh_length_m, L.gravity_mps2
        self.coef = np.array(params.pam.coefficients, dtype=float)
        pn = params.pneumatics
        self.tau = np.array([t if t is not None else pn.time_constant_s for t in self.rig.time_constant_s])
        self.delay = np.array([d if d else pn.dead_time_s for d in self.rig.delay_s])
        self.supply = pn.pressure_max_mpa if self.rig.supply_mpa is None else min(self.rig.supply_mpa, pn.pressure_max_mpa)
        nominal_b = params.joints.damping_nms_per_rad
        self.b = np.array([b if b is not None else nb for b, nb in zip(self.rig.damping_nms_per_rad, nominal_b)])
        self.muscles = params.muscles

    # ----------------------------------------------------------------- pieces
    def _setup_points(self) -> None:
        self._o_seg = [m.origin.segment for m in self.muscles]
        self._i_seg = [m.insertion.segment for m in self.muscles]
        self._o_ab = [tuple(m.origin.point_m) for m in self.muscles]
        self._i_ab = [tuple(m.insertion.point_m) for m in self.muscles]

    def _points(self, seg, ab, th1, th2):
        """Positions (k, 6, 2) of attachment points for k postures th1, th2 (arrays (k,))."""
        out = np.empty((len(th1), 6, 2))
        for i, sname in enumerate(seg):
            a, b = ab[i]
            if sname == "pelvis":
                out[:, i] = (a, b)
                continue
            phi = th1 if sname == "thigh" else th1 + th2
            bx = np.zeros_like(th1) if sname == "thigh" else self.l1 * np.cos(th1)
            by = np.zeros_like(th1) if sname == "thigh" else -self.l1 * np.sin(th1)
            out[:, i, 0] = bx + a * np.cos(phi) + b * np.sin(phi)
            out[:, i, 1] = by - a * np.sin(phi) + b * np.cos(phi)
        return out

    def lengths_many(self, th1, th2) -> np.ndarray:
        if not hasattr(self, "_o_ab"):
            self._setup_points()
        d = self._points(self._i_seg, self._i_ab, th1, th2) - self._points(self._o_seg, self._o_ab, th1, th2)
        return np.hypot(d[..., 0], d[..., 1])

    def lengths(self, th1: float, th2: float) -> np.ndarray:
        return self.lengths_many(np.array([th1]), np.array([th2]))[0]

    def _lengths_scalar(self, th1: float, th2: float) -> list:
        if not hasattr(self, "_o_ab"):
            self._setup_points()
        c1, s1 = math.cos(th1), math.sin(th1)
        c12, s12 = math.cos(th1 + th2), math.sin(th1 + th2)
        kx, ky = self.l1 * c1, -self.l1 * s1

        def at(seg, a, b):
            if seg == "pelvis":
                return a, b
            if seg == "thigh":
                return a * c1 + b * s1, -a * s1 + b * c1
            return kx + a * c12 + b * s12, ky - a * s12 + b * c12

        out = []
        for i in range(6):
            ox, oy = at(self._o_seg[i], *self._o_ab[i])
            ex, ey = at(self._i_seg[i], *self._i_ab[i])
            out.append(math.hypot(ex - ox, ey - oy))
        return out

    def geometry(self, th1: float, th2: float):
        """Lengths and moment arms r = -dL/dq = -(d . dd/dq) / L, d = insertion - origin, with the
        points' derivatives from their rotation."""
        if not hasattr(self, "_o_ab"):
            self._setup_points()
        c1, s1 = math.cos(th1), math.sin(th1)
        c12, s12 = math.cos(th1 + th2), math.sin(th1 + th2)
        kx, ky = self.l1 * c1, -self.l1 * s1

        def at(seg, a, b):  # position, d/dth1, d/dth2
            if seg == "pelvis":
                return a, b, 0.0, 0.0, 0.0, 0.0
            if seg == "thigh":
                x, y = a * c1 + b * s1, -a * s1 + b * c1
                return x, y, y, -x, 0.0, 0.0
            x, y = a * c12 + b * s12, -a * s12 + b * c12
            return kx + x, ky + y, y + ky, -x - kx, y, -x

        L, r1, r2 = [], [], []
        for i in range(6):
            ox, oy, ox1, oy1, ox2, oy2 = at(self._o_seg[i], *self._o_ab[i])
            ex, ey, ex1, ey1, ex2, ey2 = at(self._i_seg[i], *self._i_ab[i])
            dx, dy = ex - ox, ey - oy
            length = math.hypot(dx, dy)
            L.append(length)
            r1.append(-(dx * (ex1 - ox1) + dy * (ey1 - oy1)) / length)
            r2.append(-(dx * (ex2 - ox2) + dy * (ey2 - oy2)) / length)
        return np.array(L), np.array(r1), np.array(r2)

    def pam(self, p, y):
        a = self.coef
        return a[0] + a[1] * p + a[2] * y + a[3] * p * p + a[4] * p * y + a[5] * y * y + a[6] * p * p * y \
            + a[7] * p * y * y + a[8] * y ** 3

    def accel(self, q1, q2, v1, v2, tau1, tau2):
        m1, m2, d1, d2, l1, g = self.m1, self.m2, self.d1, self.d2, self.l1, self.g
        c2 = math.cos(q2)
        M11 = self.i1 + self.i2 + m1 * d1 ** 2 + m2 * (l1 ** 2 + d2 ** 2 + 2 * l1 * d2 * c2)
        M12 = self.i2 + m2 * (d2 ** 2 + l1 * d2 * c2)
        M22 = self.i2 + m2 * d2 ** 2
        h = m2 * l1 * d2 * math.sin(q2)
        C1 = -h * (2 * v1 * v2 + v2 * v2)
        C2 = h * v1 * v1
        # V = -g [(m1 d1 + m2 l1) sin q1 + m2 d2 sin(q1 + q2)]  (y down is -sin)
        G1 = -g * ((m1 * d1 + m2 * l1) * math.cos(q1) + m2 * d2 * math.cos(q1 + q2))
        G2 = -g * m2 * d2 * math.cos(q1 + q2)
        r1, r2 = tau1 - C1 - G1, tau2 - C2 - G2
        det = M11 * M22 - M12 * M12
        return (M22 * r1 - M12 * r2) / det, (M11 * r2 - M12 * r1) / det

    # ------------------------------------------------------------- simulate
    def run(self, commands: np.ndarray, period_s: float, x0, p0, t_end_s: float | None = None) -> np.ndarray:
        """True angles (N, 2) at the start of each control period under ``commands`` (N, 6)."""
        n = len(commands)
        rig = self.rig
        rest = np.array([m.rest_length_m for m in self.muscles])

        def u_of(t):
            out = np.empty(6)
            for i in range(6):
                k = int(math.floor((t - self.delay[i]) / period_s + 1e-9))
                c = commands[min(max(k, 0), n - 1), i] if k >= 0 else p0[i]
                if rig.dead_band_mpa:
                    c = max(c - rig.dead_band_mpa, 0.0)
                out[i] = min(c, self.supply)
            return out

        def rhs(t, x):
            q1, q2, v1, v2 = x[:4]
            p = x[4:]
            dp = (u_of(t) - p) / self.tau
            lengths, r1, r2 = self.geometry(q1, q2)
            y = (rest - lengths) / rest
            ldot = -(r1 * v1 + r2 * v2)
            f = self.pam(p, y) + np.asarray(rig.hysteresis_n) * (2 / math.pi) * np.arctan(ldot / 0.006)
            f = np.maximum(f, 0.0) * np.asarray(rig.force_factor) * (1.0 - rig.fatigue_per_s * t)
            t1 = float(r1 @ f) - self.b[0] * v1 - rig.stiffness_nm_per_rad[0] * (q1 - HANG[0])
            t2 = float(r2 @ f) - self.b[1] * v2 - rig.stiffness_nm_per_rad[1] * (q2 - HANG[1])
            t1 -= rig.coulomb_nm[0] * (2 / math.pi) * math.atan(v1 / 0.03)
            t2 -= rig.coulomb_nm[1] * (2 / math.pi) * math.atan(v2 / 0.03)
            if rig.contact is not None:
                below, k, on = rig.contact
                if q1 < below and (t % 4.0) < 4.0 * on:
                    t1 += k * (below - q1)
            a1, a2 = self.accel(q1, q2, v1, v2, t1, t2)
            return np.concatenate([[v1, v2, a1, a2], dp])

        out = np.empty((n, 2))
        x = np.concatenate([np.asarray(x0, dtype=float), np.asarray(p0, dtype=float)])
        out[0] = x[:2]
        if self.method == "rk45":
            # One adaptive solve per control period (the commands jump at its boundaries).
            for k in range(n - 1):
                sol = solve_ivp(rhs, (k * period_s, (k + 1) * period_s), x, method="RK45", rtol=1e-5, atol=1e-7)
                x = sol.y[:, -1]
                out[k + 1] = x[:2]
            return out
        # Classic RK4 at four steps per control period (the project's plant: midpoint at 1 kHz).
        sub = 4
        h = period_s / sub
        for k in range(n - 1):
            for j in range(sub):
                t0 = k * period_s + j * h
                k1 = rhs(t0, x)
                k2 = rhs(t0 + h / 2, x + h / 2 * k1)
                k3 = rhs(t0 + h / 2, x + h / 2 * k2)
                k4 = rhs(t0 + h, x + h * k3)
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            out[k + 1] = x[:2]
        return out


def make_log(params, trajectory, duration_s: float, rig: Rig | None = None, seed: int = 0,
             rate_hz: float = 200.0, noise_rad: float = 1.5e-3, quantum_rad: float = 0.6e-3,
             transient: bool = True, method: str = "rk4") -> dict:
    """A log (arrays of the FORMATS.md columns) of the independent rig under the paper controller.

    With ``transient`` the rig starts from a state the log does not show: the leg moving at
    -0.3 rad/s at the hip, the regulators at 70 % of the first command."""
    model = OrthosisModel.from_params(params)
    ctrl = make_controller("paper", model, trajectory)
    period = 1.0 / rate_hz
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) * period
    refs = [trajectory.sample(float(x)) for x in t]
    commands = np.array([ctrl.compute(r, Measurement(float(x), r.hip_rad, r.knee_rad)).pressure_mpa
                         for x, r in zip(t, refs)])
    r0 = refs[0]
    x0 = [r0.hip_rad, r0.knee_rad, r0.hip_rad_s - (0.3 if transient else 0.0), r0.knee_rad_s]
    p0 = commands[0] * (0.7 if transient else 1.0)
    plant = IndependentPlant(params, rig, method)
    q = plant.run(commands, period, x0, p0)
    rng = np.random.default_rng(seed)
    rig = plant.rig
    gain = 1.0 + rig.gain_drift_per_s * t[:, None]
    meas = np.asarray(HANG) + (q - np.asarray(HANG)) * gain + np.asarray(rig.offset_rad)
    meas = meas + rng.normal(0.0, noise_rad, meas.shape)
    meas = np.round(meas / quantum_rad) * quantum_rad
    return {"time_s": t, "angles_rad": meas, "ref_rad": np.array([[r.hip_rad, r.knee_rad] for r in refs]),
            "commands_mpa": commands, "true_rad": q}
