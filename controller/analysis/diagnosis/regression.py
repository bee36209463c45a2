"""Residual-torque regression: fit candidate causes on the measured motion, without simulating.

The measured angles, smoothed and differentiated (Savitzky-Golay), give posture q, velocity qd and
acceleration qdd at every row. The nominal model says which joint torques the muscles deliver
(regulator model on the commanded pressures, PAM force at the measured contraction, moment arms)
minus the joint's damping, and inverse dynamics says which torques that motion needs. Their
difference is the *residual torque*; a candidate cause is a named extra torque term Delta(theta)
that should cancel it. The misfit is weighed in acceleration space (M(q)^-1 residual), so that
both joints count as they move the leg.

Every cause is a function theta -> Delta(theta) (N, 2). Causes linear in theta (friction,
stiffness, masses, weakness, hysteresis) are fitted in closed form; the rest (lag, delay, supply,
sensor offset) on a grid with a parabolic refinement. Pairs are fitted by alternating the two.
Everything here is pure numpy on arrays: no files, no simulation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.signal import lfilter, savgol_filter

from controller.model.dynamics import LegDynamics
from controller.model.facts import HANGING_POSTURE_RAD, JOINT_NAMES, MUSCLE_NAMES, N_MUSCLES
from controller.model.geometry import MuscleGeometry
from controller.model.pam import PamModel
from controller.sim.effects import ESTIMATE_KEYS, coulomb_torque_nm, hysteresis_force_n

# Realistic search ranges of the grid-fitted causes (a rig outside them is not this orthosis).
LAG_GRID_S = np.geomspace(0.01, 0.6, 25)
DELAY_GRID_S = np.linspace(0.0, 0.2, 21)
OFFSET_GRID_RAD = np.linspace(-0.25, 0.25, 26)
# The smoothed motion has no content above ~10 Hz: the fits use every row of a 50 Hz grid.
FIT_RATE_HZ = 50.0


def smoothing_window(rate_hz: float, seconds: float = 0.15) -> int:
    n = max(7, int(round(seconds * rate_hz)))
    return n if n % 2 else n + 1


def regulator_pressure(cmd: np.ndarray, period_s: float, tau_s, delay_s=0.0, supply_mpa=math.inf,
                       p0: np.ndarray | None = None) -> np.ndarray:
    """Regulator outputs at the start of each control period for commands held over the period
    (zero-order hold), dead time ``delay_s`` and first-order lag ``tau_s``: exact discretization.
    ``tau_s``, ``delay_s`` scalars or per-muscle sequences. cmd (N, m) -> (N, m)."""
    cmd = np.minimum(np.asarray(cmd, dtype=float), supply_mpa)
    n, m = cmd.shape
    tau = np.broadcast_to(np.asarray(tau_s, dtype=float), (m,))
    delay = np.broadcast_to(np.asarray(delay_s, dtype=float), (m,))
    start = cmd[0] if p0 is None else np.minimum(np.asarray(p0, dtype=float), supply_mpa)
    out = np.empty_like(cmd)
    for i in range(m):
        whole = int(math.floor(delay[i] / period_s + 1e-9))
        frac = delay[i] / period_s - whole
        u = np.concatenate([np.full(whole + 1, start[i]), cmd[:, i]])[: n + 1]  # u[k] = cmd[k - whole]
        u2 = u[1:]  # input over the later part of period k: cmd[k - whole]
        u1 = u[:-1]  # over the first fraction: cmd[k - whole - 1]
        a = math.exp(-period_s / tau[i])
        a1 = math.exp(-frac * period_s / tau[i])
        a2 = math.exp(-(1.0 - frac) * period_s / tau[i])
        w = a2 * (1.0 - a1) * u1 + (1.0 - a2) * u2
        # p[k+1] = a p[k] + w[k], p[0] = start
        p, _ = lfilter([1.0], [1.0, -a], w, zi=[a * start[i]])
        out[0, i] = start[i]
        out[1:, i] = p[:-1]
    return out


def equivalent_commands(cmd: np.ndarray, period_s: float, tau_s, delay_s) -> np.ndarray:
    """Commands without dead time that bring a lag ``tau_s`` regulator to the same outputs at every
    control period boundary as ``cmd`` with dead time ``delay_s`` (the exact discretization's
    per-period input, divided by its gain)."""
    n, m = cmd.shape
    tau = np.broadcast_to(np.asarray(tau_s, dtype=float), (m,))
    delay = np.broadcast_to(np.asarray(delay_s, dtype=float), (m,))
    out = np.empty_like(cmd, dtype=float)
    for i in range(m):
        whole = int(math.floor(delay[i] / period_s + 1e-9))
        frac = delay[i] / period_s - whole
        u = np.concatenate([np.full(whole + 1, cmd[0, i]), cmd[:, i]])[: n + 1]
        a = math.exp(-period_s / tau[i])
        a1 = math.exp(-frac * period_s / tau[i])
        a2 = math.exp(-(1.0 - frac) * period_s / tau[i])
        out[:, i] = (a2 * (1.0 - a1) * u[:-1] + (1.0 - a2) * u[1:]) / (1.0 - a)
    return out


@dataclass
class Motion:
    """Smoothed measured motion and the nominal model's terms along it (arrays over rows)."""

    q: np.ndarray  # (N, 2)
    qd: np.ndarray
    qdd: np.ndarray
    contraction: np.ndarray  # (N, 6)
    arm_hip_m: np.ndarray  # (N, 6)
    arm_knee_m: np.ndarray
    lengthening_m_s: np.ndarray  # (N, 6)
    minv: np.ndarray  # (N, 2, 2)
    id_nm: np.ndarray  # (N, 2): inverse dynamics of the nominal rigid body
    did_dmass: dict  # segment -> (N, 2): d(ID)/d(point mass at the COM)


def motion_from_angles(y: np.ndarray, rate_hz: float, dynamics: LegDynamics, geometry: MuscleGeometry) -> Motion:
    w = smoothing_window(rate_hz)
    dt = 1.0 / rate_hz
    q = savgol_filter(y, w, 3, axis=0, mode="interp")
    qd = savgol_filter(y, w, 3, deriv=1, delta=dt, axis=0, mode="interp")
    qdd = savgol_filter(y, w, 3, deriv=2, delta=dt, axis=0, mode="interp")
    return motion_from_state(q, qd, qdd, dynamics, geometry)


def motion_from_state(q, qd, qdd, dynamics: LegDynamics, geometry: MuscleGeometry) -> Motion:
    g = geometry.evaluate(q[:, 0], q[:, 1])
    rh, rk = g.moment_arm_hip_m, g.moment_arm_knee_m
    lengthening = -(rh * qd[:, :1] + rk * qd[:, 1:])
    m11, m12, m22 = dynamics.mass_matrix(q[:, 0], q[:, 1])
    det = m11 * m22 - m12 * m12
    minv = np.stack([np.stack([m22, -m12], -1), np.stack([-m12, m11], -1)], -2) / det[:, None, None]
    args = (q[:, 0], q[:, 1], qd[:, 0], qd[:, 1], qdd[:, 0], qdd[:, 1])
    id_nm = np.stack(dynamics.inverse(*args), axis=1)
    did = {}
    for seg, extra in (("thigh", (1.0, 0.0)), ("shank", (0.0, 1.0))):
        did[seg] = np.stack(dynamics.with_point_masses(*extra).inverse(*args), axis=1) - id_nm
    return Motion(q, qd, qdd, g.contraction, rh, rk, lengthening, minv, id_nm, did)


@dataclass
class Candidate:
    """One named cause with where it acts: Delta(theta) and how to fit theta."""

    cause: str
    where: str
    kind: str  # "linear" (Delta = theta * phi) or "grid" (Delta(theta) recomputed)
    nominal: float  # theta of the nominal model (no effect)
    phi: np.ndarray | None = None  # linear: (N, 2) torque per unit theta
    delta: Callable[[float, np.ndarray], np.ndarray] | None = None  # grid: (theta, rows) -> (n, 2)
    grid: np.ndarray | None = None
    bounds: tuple[float, float] = (-math.inf, math.inf)

    @property
    def name(self) -> str:
        return f"{self.cause}:{self.where}"

    @property
    def key(self) -> str:
        return ESTIMATE_KEYS[self.cause]


@dataclass
class Problem:
    """The residual torque on the measured motion and everything a fit needs."""

    motion: Motion
    residual_nm: np.ndarray  # (N, 2): model torque minus needed torque (nominal)
    train: np.ndarray  # bool rows
    held: np.ndarray
    candidates: list[Candidate] = field(default_factory=list)


def build_problem(motion: Motion, cmd: np.ndarray, period_s: float, pam: PamModel, nominal: dict,
                  train: np.ndarray, held: np.ndarray, p0: np.ndarray | None = None) -> Problem:
    """The nominal residual and the candidate catalogue on one log's motion.

    ``nominal``: time_constant_s, dead_time_s, supply_mpa, damping (2,) of the nominal model.
    """
    m = motion
    tau0, dead0, supply0 = nominal["time_constant_s"], nominal["dead_time_s"], nominal["supply_mpa"]
    damping = np.asarray(nominal["damping"], dtype=float)
    p_nom = regulator_pressure(cmd, period_s, tau0, dead0, supply0, p0)
    f_nom = pam.force_array(p_nom, m.contraction)
    tau_muscle = np.stack([np.sum(m.arm_hip_m * f_nom, 1), np.sum(m.arm_knee_m * f_nom, 1)], 1)
    residual = tau_muscle - damping * m.qd - m.id_nm
    prob = Problem(m, residual, train, held)
    cands = prob.candidates

    def on_joint(j, column):
        out = np.zeros((len(column), 2))
        out[:, j] = column
        return out

    hang = np.asarray(HANGING_POSTURE_RAD)
    for j, joint in enumerate(JOINT_NAMES):
        cands.append(Candidate("coulomb_friction", joint, "linear", 0.0,
                               on_joint(j, coulomb_torque_nm(1.0, m.qd[:, j], np.tanh)), bounds=(0.0, 20.0)))
        cands.append(Candidate("viscous_friction", joint, "linear", float(damping[j]),
                               on_joint(j, -m.qd[:, j]), bounds=(0.0, 50.0)))
        cands.append(Candidate("passive_stiffness", joint, "linear", 0.0,
                               on_joint(j, -(m.q[:, j] - hang[j])), bounds=(0.0, 500.0)))
    for seg in ("thigh", "shank"):
        cands.append(Candidate("extra_mass", seg, "linear", 0.0, -m.did_dmass[seg], bounds=(0.0, 20.0)))

    wheres = ("all",) + MUSCLE_NAMES
    for where in wheres:
        idx = list(range(N_MUSCLES)) if where == "all" else [MUSCLE_NAMES.index(where)]
        sel = np.zeros(N_MUSCLES)
        sel[idx] = 1.0
        fr = f_nom * sel
        cands.append(Candidate("muscle_weakness", where, "linear", 1.0,
                               np.stack([np.sum(m.arm_hip_m * fr, 1), np.sum(m.arm_knee_m * fr, 1)], 1),
                               bounds=(0.05, 2.0)))
        h = np.tanh(m.lengthening_m_s / 0.01) * sel * (f_nom > 0)
        cands.append(Candidate("hysteresis", where, "linear", 0.0,
                               np.stack([np.sum(m.arm_hip_m * h, 1), np.sum(m.arm_knee_m * h, 1)], 1),
                               bounds=(0.0, 500.0)))

        def pneu(kind, idx=idx):
            def delta(theta, rows):
                tau = np.full(N_MUSCLES, tau0)
                dead = np.full(N_MUSCLES, dead0)
                supply = supply0
                if kind == "lag":
                    tau[idx] = theta
                elif kind == "delay":
                    dead[idx] = theta
                else:
                    supply = min(theta, supply0)
                cols = idx if kind != "supply" else list(range(N_MUSCLES))
                p = regulator_pressure(cmd[:, cols], period_s, tau[cols], dead[cols], supply,
                                       None if p0 is None else np.asarray(p0)[cols])[rows]
                df = pam.force_array(p, m.contraction[rows][:, cols]) - f_nom[rows][:, cols]
                return np.stack([np.sum(m.arm_hip_m[rows][:, cols] * df, 1),
                                 np.sum(m.arm_knee_m[rows][:, cols] * df, 1)], 1)
            return delta

        cands.append(Candidate("pneumatic_lag", where, "grid", float(np.broadcast_to(tau0, (N_MUSCLES,))[idx[0]]), delta=pneu("lag"), grid=LAG_GRID_S,
                               bounds=(0.005, 2.0)))
        cands.append(Candidate("pneumatic_delay", where, "grid", float(np.broadcast_to(dead0, (N_MUSCLES,))[idx[0]]), delta=pneu("delay"), grid=DELAY_GRID_S,
                               bounds=(0.0, 0.5)))
        if where == "all":
            top = float(np.max(cmd))
            grid = np.linspace(0.1, top, 41) if top > 0.1 else np.array([top])
            cands.append(Candidate("supply_limit", "all", "grid", supply0, delta=pneu("supply"), grid=grid,
                                   bounds=(0.01, supply0)))
    return prob


def add_offset_candidates(prob: Problem, residual_at: Callable[[int, float, np.ndarray], np.ndarray]) -> None:
    """Sensor offsets: the residual recomputed with the angles shifted (true = measured - offset)."""
    for j, joint in enumerate(JOINT_NAMES):
        def delta(theta, rows, j=j):
            return residual_at(j, theta, rows) - prob.residual_nm[rows]
        prob.candidates.append(Candidate("sensor_offset", joint, "grid", 0.0, delta=delta, grid=OFFSET_GRID_RAD,
                                         bounds=(-0.5, 0.5)))


# --------------------------------------------------------------------------- fitting
def _accel(prob: Problem, torque: np.ndarray, rows: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nj->ni", prob.motion.minv[rows], torque)


def sse(prob: Problem, torque: np.ndarray, rows: np.ndarray) -> float:
    return float(np.sum(_accel(prob, torque, rows) ** 2))


def _grid_delta(c: Candidate, theta: float, rows: np.ndarray) -> np.ndarray:
    """Delta(theta) of a grid candidate, remembered per (theta, row set): pair fits revisit the
    same grid values many times."""
    cache = c.__dict__.setdefault("_cache", {})
    key = (float(theta), id(rows))
    out = cache.get(key)
    if out is None:
        out = cache[key] = c.delta(theta, rows)
    return out


def _delta(c: Candidate, theta: float, rows: np.ndarray) -> np.ndarray:
    if c.kind == "linear":
        return (theta - c.nominal) * c.phi[rows]
    return _grid_delta(c, theta, rows)


def fit_one(prob: Problem, c: Candidate, base: np.ndarray, rows: np.ndarray) -> tuple[float, float]:
    """theta minimizing |M^-1 (base + Delta(theta))|^2 over rows; returns (theta, sse)."""
    lo, hi = c.bounds
    if c.kind == "linear":
        a = _accel(prob, c.phi[rows], rows).ravel()
        b = _accel(prob, base, rows).ravel()
        den = float(a @ a)
        if den <= 0.0:
            return c.nominal, float(b @ b)
        theta = c.nominal - float(a @ b) / den
        theta = min(max(theta, lo), hi)
        r = b + (theta - c.nominal) * a
        return theta, float(r @ r)
    grid = c.grid
    costs = np.array([sse(prob, base + _grid_delta(c, t, rows), rows) for t in grid])
    k = int(np.argmin(costs))
    theta = float(grid[k])
    if 0 < k < len(grid) - 1:  # parabola through the three points (in the grid's own spacing)
        x0, x1, x2 = grid[k - 1], grid[k], grid[k + 1]
        y0, y1, y2 = costs[k - 1], costs[k], costs[k + 1]
        den = (x0 - x1) * (x0 - x2) * (x1 - x2)
        A = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
        B = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den
        if A > 0:
            cand = -B / (2 * A)
            if x0 <= cand <= x2:
                c_cost = sse(prob, base + _grid_delta(c, cand, rows), rows)
                if c_cost < costs[k]:
                    return float(cand), c_cost
    return theta, float(costs[k])


@dataclass
class Fit:
    candidates: tuple[Candidate, ...]
    thetas: tuple[float, ...]
    train_sse: float
    held_sse: float

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.candidates)


def fit_set(prob: Problem, cands: tuple[Candidate, ...], start: tuple[float, ...] | None = None,
            sweeps: int = 2) -> Fit:
    """Fit a set of candidates jointly on the training rows (alternating), judge on held-out."""
    tr, ho = prob.train, prob.held
    thetas = [c.nominal for c in cands] if start is None else list(start)
    for _ in range(sweeps if len(cands) > 1 else 1):
        for i, c in enumerate(cands):
            base = prob.residual_nm[tr] + sum((_delta(o, thetas[k], tr) for k, o in enumerate(cands) if k != i),
                                              np.zeros((int(tr.sum()), 2)))
            thetas[i], train_cost = fit_one(prob, c, base, tr)
    total_tr = prob.residual_nm[tr] + sum((_delta(c, t, tr) for c, t in zip(cands, thetas)), 0.0)
    total_ho = prob.residual_nm[ho] + sum((_delta(c, t, ho) for c, t in zip(cands, thetas)), 0.0)
    return Fit(tuple(cands), tuple(thetas), sse(prob, total_tr, tr), sse(prob, total_ho, ho))


def screen(prob: Problem, top_k: int = 6) -> tuple[list[Fit], list[Fit], float, float]:
    """Every single candidate, then pairs among the best ``top_k`` singles.

    Returns (singles, pairs) sorted by held-out misfit, and the nominal train / held-out misfit."""
    nom_tr = sse(prob, prob.residual_nm[prob.train], prob.train)
    nom_ho = sse(prob, prob.residual_nm[prob.held], prob.held)
    singles = sorted((fit_set(prob, (c,)) for c in prob.candidates), key=lambda f: f.held_sse)
    best = [f for f in singles if f.held_sse < nom_ho][:top_k]
    pairs = []
    seen = set()

    def add(fa: Fit, fb: Fit) -> None:
        ca, cb = fa.candidates[0], fb.candidates[0]
        if ca.cause == cb.cause and (ca.where == "all" or cb.where == "all" or ca.where == cb.where):
            return  # the same cause twice over the same muscles
        key = frozenset((ca.name, cb.name))
        if key in seen:
            return
        seen.add(key)
        pairs.append(fit_set(prob, (ca, cb), (fa.thetas[0], fb.thetas[0])))

    # The best single with every other cause (a second fault hides behind the first), then pairs
    # among the best few.
    if best:
        for f in singles[1:]:
            add(best[0], f)
    for a in range(len(best)):
        for b in range(a + 1, len(best)):
            add(best[a], best[b])
    pairs.sort(key=lambda f: f.held_sse)
    return singles, pairs, nom_tr, nom_ho
