"""Before a run: can the orthosis follow this trajectory, and will the run be allowed to finish?

Checks, in order (the first that fails refuses the trajectory with one line saying where and why):

1. **Range of motion, between samples too.** The reference is sampled over the session (over one
   period when the session is longer: the reference repeats) on a grid at least as fine as the
   plant's rate and fine enough that, with the trajectory's exact bound A on |d2q/dt2|, the angle
   between two samples cannot pass the straight line through them by more than A h^2 / 8 <=
   ``ROM_BETWEEN_SAMPLES_RAD`` (0.1 mrad). Every sample must lie inside the software limits.
2. **Muscle capacity, between samples too.** On the same grid (also fine enough that, with the
   bound J on the jerk, the acceleration between a sample and its neighbours changes by at most
   ``ACCEL_RESOLUTION`` of its peak), the computed torque (inverse dynamics plus the nominal joint
   damping) must lie in the set of torques the six muscles can produce at that posture, each
   muscle anywhere between the least and the greatest force it can pull at its contraction
   within the pressure range. That set is a zonotope (sum of the six segments r_i [F_min, F_max]),
   a convex polygon in the torque plane; membership is exact with its edge normals.
3. **The chosen controller's force** (when a controller is given): a dry run along the reference
   at the control instants, as if the leg followed it exactly: the torque the controller computes
   must be within what its muscles can give (``ControlOutput.torque_shortfall_nm`` zero). The
   paper's controller, which loads only the mono-articular pairs, runs out of force before the
   polygon above does; the feedback controller's velocity filter lags the reference.
4. **The nominal simulator, controller in the loop** (when a controller is given): the session
   as it would run on the nominal rig (no effects, the session's seed) with the same safety
   layer. It must not stop. It runs one period plus ``SETTLE_S`` (transients die out), and then
   a bound argument covers the rest of the session: the reference repeats, so the motion repeats
   to within delta, the largest difference between the last stretch and one period earlier; with
   e_i the true excess over a limit in the last period, the chance that sensor noise (sigma) pushes
   a measured angle beyond the tolerance in the remaining cycles is at most
   (cycles left) x sum_i Q((tolerance - e_i - delta) / sigma) (a union bound). While that bound is
   above ``STOP_PROBABILITY_MAX``, the dry run goes on, period by period, up to the session's end
   or ``DRY_RUN_CAP_S`` (what it covers it checks exactly); at the cap it refuses.

A failure names the joint (or muscle), the time and the limit, in rad and degrees.
:func:`scale_to_fit` shrinks the motion about its mean (the largest feasible factor, by
bisection) when the user asked for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.model.orthosis import OrthosisModel
from controller.model.pam import PressureFlag
from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES
from controller.control.trajectories import DerivativeBounds, RefArrays, RefSample, Trajectory, TrajectoryError

# How far the reference may pass a limit between two grid samples (0.1 mrad: far below the
# potentiometers' 2 mrad noise and the safety layer's tolerance).
ROM_BETWEEN_SAMPLES_RAD = 1e-4
# The grid resolves the reference's acceleration to this fraction of its peak.
ACCEL_RESOLUTION = 0.05
# More grid samples than this: the reference changes too fast to check (and to follow).
MAX_CHECK_SAMPLES = 20_000_000
_CHUNK = 1 << 16
# A torque the muscles cannot give by more than this [N m] is running out of force.
SHORTFALL_TOLERANCE_NM = 1e-3
# The nominal dry run: the first period plus this (the start-up transient dies out within it).
SETTLE_S = 2.0
# It goes on while the noise bound is too high, up to this much simulated time (or the session).
DRY_RUN_CAP_S = 30.0
# Accepted: the chance that sensor noise stops the rest of the session is below this.
STOP_PROBABILITY_MAX = 1e-3


def _deg(rad: float) -> str:
    return f"{math.degrees(rad):.1f} deg"


@dataclass
class Infeasibility:
    joint: str | None
    time_s: float
    limit: str  # "range_of_motion" | "muscle_capacity" | "controller_saturation" | "too_fast" | "nominal_run"
    message: str


@dataclass
class FeasibilityReport:
    problems: list[Infeasibility] = field(default_factory=list)
    samples: int = 0  # reference samples checked (the grid of checks 1 and 2)
    step_s: float = math.nan  # the grid's spacing [s]
    worst_capacity_margin: float = math.inf  # > 0 inside; fraction of the polygon's half-width
    # The nominal dry run (check 4), when a controller was given.
    dry_run_s: float = 0.0  # simulated time it covered
    dry_run_excess_rad: tuple[float, float] = (-math.inf, -math.inf)  # worst true excess over a limit
    dry_run_saturated_s: float = 0.0  # time with any muscle saturated (ControlOutput.saturation_mask)
    stop_probability: float = 0.0  # bound on a noise stop in the part the dry run did not cover

    @property
    def ok(self) -> bool:
        return not self.problems

    def first_message(self) -> str:
        return self.problems[0].message if self.problems else "feasible"


def _span_s(trajectory: Trajectory, duration_s: float, transient_s: float = 0.0) -> float:
    """The stretch of reference to check: the session, or one period of it (it repeats) after
    the ``transient_s`` that does not repeat (a live adjustment's ramp)."""
    return min(duration_s, transient_s + trajectory.period_s)


def _check_times(trajectory: Trajectory, duration_s: float, rate_hz: float, transient_s: float = 0.0) -> np.ndarray:
    """The control instants to check (the controller runs only at these)."""
    span = _span_s(trajectory, duration_s, transient_s)
    return np.arange(int(math.floor(span * rate_hz + 1e-9)) + 1) / rate_hz


def check_step_s(trajectory: Trajectory, plant_rate_hz: float, rate_hz: float) -> float:
    """The grid spacing for checks 1 and 2 (see the module doc)."""
    h = min(1.0 / plant_rate_hz, 1.0 / rate_hz)
    bounds = trajectory.derivative_bounds()
    if bounds is None:
        return h
    for acc, jerk in zip(bounds.acceleration_rad_s2, bounds.jerk_rad_s3):
        if acc > 0.0 and math.isfinite(acc):
            h = min(h, math.sqrt(8.0 * ROM_BETWEEN_SAMPLES_RAD / acc))
            if jerk > 0.0 and math.isfinite(jerk):
                h = min(h, 2.0 * ACCEL_RESOLUTION * acc / jerk)
        elif not math.isfinite(acc):
            return 0.0
    return h


def torque_capacity_margin(model: OrthosisModel, ref: RefArrays) -> tuple[np.ndarray, np.ndarray]:
    """For each sample: (margin, joint index most at fault).

    margin = min over edge normals of 1 - |n.(tau - c)| / h_n: positive inside the polygon of
    reachable torques, negative outside.
    """
    geo = model.geometry.evaluate(ref.hip_rad, ref.knee_rad)
    lo, hi = model.pam.force_bounds_array(geo.contraction)
    arms = geo.moment_arms_m  # (N, 6, 2)
    id1, id2 = model.dynamics.inverse(ref.hip_rad, ref.knee_rad, ref.hip_rad_s, ref.knee_rad_s,
                                      ref.hip_rad_s2, ref.knee_rad_s2)
    b1, b2 = model.damping_nms_per_rad
    tau = np.stack([id1 + b1 * ref.hip_rad_s, id2 + b2 * ref.knee_rad_s], axis=-1)  # (N, 2)
    centre = np.einsum("nij,ni->nj", arms, 0.5 * (lo + hi))
    gens = arms * (hi - lo)[..., None]  # (N, 6, 2)
    normals = np.stack([-gens[..., 1], gens[..., 0]], axis=-1)  # (N, 6, 2)
    support = 0.5 * np.abs(np.einsum("nkj,nij->nki", normals, gens)).sum(axis=-1)  # (N, 6)
    offset = np.abs(np.einsum("nkj,nj->nk", normals, tau - centre))  # (N, 6)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(support > 1e-12, offset / support, 0.0)
    margin = 1.0 - ratio.max(axis=1)
    # The joint at fault: the larger component of the excess along the worst edge normal.
    worst = ratio.argmax(axis=1)
    n_worst = normals[np.arange(len(worst)), worst]
    excess = np.abs(n_worst * (tau - centre))
    return margin, excess.argmax(axis=1)


def _reference_checks(trajectory: Trajectory, model: OrthosisModel, duration_s: float, rate_hz: float,
                      report: FeasibilityReport, transient_s: float = 0.0) -> None:
    """Checks 1 and 2 on the fine grid, chunk by chunk (bounded memory)."""
    span = _span_s(trajectory, duration_s, transient_s)
    h = check_step_s(trajectory, model.params.simulator.plant_rate_hz, rate_hz)
    n = int(math.ceil(span / h - 1e-9)) + 1 if h > 0.0 else MAX_CHECK_SAMPLES + 1
    bounds = trajectory.derivative_bounds()
    if n > MAX_CHECK_SAMPLES:
        acc = max(bounds.acceleration_rad_s2) if bounds is not None else math.inf
        report.problems.append(Infeasibility(
            None, 0.0, "too_fast",
            f"the reference changes too fast to check or follow: accelerations up to {acc:.3g} rad/s^2 "
            f"need a sample every {1e6 * h:.3g} us over {span:.3g} s"))
        return
    report.samples, report.step_s = n, (span / (n - 1) if n > 1 else h)
    times = np.linspace(0.0, span, n) if n > 1 else np.zeros(1)
    rom = model.params.joints.rom_rad
    first_rom: dict[int, tuple[float, float]] = {}
    worst_q = [[math.inf, -math.inf], [math.inf, -math.inf]]
    cap_first = None
    cap_bad = 0
    checked_to = None
    margin_min = math.inf
    for start in range(0, n, _CHUNK):
        t = times[start:start + _CHUNK]
        ref = trajectory.sample_array(t)
        rom_ok = True
        for j, (q, (lo, hi)) in enumerate(zip((ref.hip_rad, ref.knee_rad), rom)):
            if not np.all(np.isfinite(q)):
                i = int(np.argmax(~np.isfinite(q)))
                report.problems.append(Infeasibility(JOINT_NAMES[j], float(t[i]), "range_of_motion",
                                                     f"{JOINT_NAMES[j]} reference is not a number at t = {t[i]:.3f} s"))
                return
            worst_q[j][0] = min(worst_q[j][0], float(q.min()))
            worst_q[j][1] = max(worst_q[j][1], float(q.max()))
            # A hair of tolerance for references that touch a limit exactly (the paper's knee sine).
            bad = (q < lo - 1e-9) | (q > hi + 1e-9)
            if np.any(bad):
                rom_ok = False
                if j not in first_rom:
                    i = int(np.argmax(bad))
                    first_rom[j] = (float(t[i]), float(q[i]))
        if not rom_ok or first_rom:
            continue  # the range of motion comes first; its messages need the worst values only
        margin, joint = torque_capacity_margin(model, ref)
        margin_min = min(margin_min, float(margin.min()))
        bad = margin < 0.0
        if np.any(bad):
            cap_bad += int(bad.sum())
            if cap_first is None:
                i = int(np.argmax(bad))
                cap_first = (float(t[i]), int(joint[i]), tuple(float(v[i]) for v in ref[1:]))
            if n > 4 * _CHUNK:
                checked_to = float(t[-1])
                break  # a long fine grid: the first chunk out of reach is enough to say so
    for j in sorted(first_rom):
        name, (lo, hi) = JOINT_NAMES[j], rom[j]
        t_i, q_i = first_rom[j]
        side, limit = ("below", lo) if q_i < lo else ("above", hi)
        worst = worst_q[j][0] if side == "below" else worst_q[j][1]
        report.problems.append(Infeasibility(
            name, t_i, "range_of_motion",
            f"{name} reference {q_i:.3f} rad ({_deg(q_i)}) at t = {t_i:.3f} s is {side} the range-of-motion limit "
            f"{limit:.3f} rad ({_deg(limit)}); it reaches {worst:.3f} rad ({_deg(worst)})"))
    if report.problems:
        return
    report.worst_capacity_margin = margin_min
    if cap_first is not None:
        t_i, j, state = cap_first
        name = JOINT_NAMES[j]
        id1, id2 = model.dynamics.inverse(*state)
        report.problems.append(Infeasibility(
            name, t_i, "muscle_capacity",
            f"{name}: the muscles cannot produce the torque the reference needs at t = {t_i:.3f} s "
            f"(hip {id1:.4g} N m, knee {id2:.4g} N m at hip {state[0]:.3f} rad, knee {state[1]:.3f} rad, "
            f"accelerations {state[4] + 0.0:.4g} and {state[5] + 0.0:.4g} rad/s^2; {cap_bad} "
            + (f"of {n} samples" if checked_to is None else f"samples up to t = {checked_to:.3g} s")
            + f" {1e3 * report.step_s:.3g} ms apart out of reach)"))


def check_trajectory(
    trajectory: Trajectory,
    model: OrthosisModel,
    duration_s: float,
    rate_hz: float,
    controller=None,
    seed: int = 0,
    nominal_run: bool = True,
    transient_s: float = 0.0,
) -> FeasibilityReport:
    """Checks 1 and 2; with a controller also 3 and 4 (module doc). ``seed``: the session's.

    ``transient_s``: the trajectory's first stretch does not repeat (the rest of a session from
    a live adjustment on: its ramp, controller/control/adjust.py); checks 1-3 cover it and a whole
    period after it, check 4 simulates it whole before the period its noise bound looks at.

    ``nominal_run=False`` leaves check 4 to the caller: only for a session that itself runs on the
    nominal simulator (no effects, this seed, started at the reference's first state), whose run
    is then check 4 over the whole session, every sample exactly (a safety stop in it is the
    refusal check 4 would give; see controller.analysis.validation)."""
    report = FeasibilityReport()
    _reference_checks(trajectory, model, duration_s, rate_hz, report, transient_s)
    if report.problems or controller is None:
        return report
    t = _check_times(trajectory, duration_s, rate_hz, transient_s)
    _ideal_dry_run(trajectory, controller, t, report)
    if report.problems or not nominal_run:
        return report
    nominal_dry_run(trajectory, controller, model, duration_s, rate_hz, seed, report, transient_s)
    return report


def _ideal_dry_run(trajectory: Trajectory, controller, t: np.ndarray, report: FeasibilityReport) -> None:
    """Check 3: the controller along the reference, the leg on it; torque within reach."""
    from controller.interface.device import Measurement

    above = int(PressureFlag.ABOVE_REACH)
    controller.reset()
    count, first = 0, None
    for time_s in t.tolist():
        ref = trajectory.sample(time_s)
        out = controller.step(ref, Measurement(time_s, ref.hip_rad, ref.knee_rad))
        short = getattr(out, "torque_shortfall_nm", (0.0, 0.0))
        if max(abs(short[0]), abs(short[1])) > SHORTFALL_TOLERANCE_NM:
            count += 1
            if first is None:
                first = (time_s, out, short)
    controller.reset()
    if first is None:
        return
    time_s, out, short = first
    name = getattr(controller, "name", "the")
    over = [i for i, f in enumerate(out.flags) if f & above]
    if over:
        i = over[0]
        message = (f"the {name} controller would need {out.force_n[i]:.0f} N from {MUSCLE_NAMES[i]} at "
                   f"t = {time_s:.3f} s, more than it can pull at the pressure limit")
        where = MUSCLE_NAMES[i]
    else:
        held = [MUSCLE_NAMES[i] for i in range(len(out.flags)) if out.saturation_mask >> i & 1]
        message = (f"the {name} controller cannot produce the torque it computes at t = {time_s:.3f} s: "
                   f"short by {short[0]:.1f} N m at the hip and {short[1]:.1f} N m at the knee"
                   + (f" ({', '.join(held)} at the end of their range)" if held else ""))
        where = held[0] if held else None
    report.problems.append(Infeasibility(where, time_s, "controller_saturation",
                                         f"{message} ({count} of {len(t)} samples out of reach)"))


def _noise_stop_bound(excess: np.ndarray, delta: np.ndarray, tolerance: float, sigma: float,
                      cycles_left: float) -> float:
    """Union bound on a noise-made stop: cycles_left x sum over the last period of Q(.).

    The sum is the expected number of measured samples beyond the tolerance (it may exceed 1;
    the chance of a stop is at most min(1, sum)).
    """
    if cycles_left <= 0.0:
        return 0.0
    gap = tolerance - (excess + delta)  # (m, 2)
    if sigma <= 0.0:
        return math.inf if np.any(gap <= 0.0) else 0.0
    # Q(g / sigma) = erfc(g / (sigma sqrt 2)) / 2, with the standard library's erfc: importing
    # scipy.special for it would cost a third of a second of every session's start.
    scale = 1.0 / (sigma * math.sqrt(2.0))
    return float(cycles_left * sum(0.5 * math.erfc(g * scale) for g in gap.ravel().tolist()))


def _envelope(excess: np.ndarray, k: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The last period's excess and how far later cycles may differ from it (delta).

    Where a sample has its twin one period earlier: the larger of the two, and their
    difference as delta (the motion repeats to within what it changed last time). Elsewhere
    (the first period is not over yet): the sample, and the largest such difference.
    """
    window = min(m, k)
    env = excess[k - window:k].copy()
    tail = min(window, k - m) if k > m else 0
    if tail == 0:
        return env, np.full_like(env, math.inf)
    cur, prev = excess[k - tail:k], excess[k - tail - m:k - m]
    diff = np.abs(cur - prev)
    delta = np.broadcast_to(diff.max(axis=0), env.shape).copy()
    delta[window - tail:] = diff
    env[window - tail:] = np.maximum(cur, prev)
    return env, delta


def nominal_dry_run(trajectory: Trajectory, controller, model: OrthosisModel, duration_s: float, rate_hz: float,
                    seed: int = 0, report: FeasibilityReport | None = None,
                    transient_s: float = 0.0) -> FeasibilityReport:
    """Check 4: the session on the nominal simulator, controller and safety layer in the loop.
    ``transient_s``: a first stretch that does not repeat, simulated whole (within the settling time).

    Mirrors controller.runtime.session.run_session on a simulated device: start at the
    reference's first state with the regulators settled at the first command, then per control
    period advance, read, control, filter, command. (tests/test_feasibility.py checks that the
    two give the same angles.)
    """
    from controller.control.safety import SafetyLayer
    from controller.interface.device import Measurement
    from controller.sim.plant import Plant, PlantModel

    report = report if report is not None else FeasibilityReport()
    params = model.params
    period = 1.0 / rate_hz
    n_total = int(math.floor(duration_s * rate_hz + 1e-9)) + 1
    m = max(1, int(round(trajectory.period_s * rate_hz)))  # samples per reference period
    # A transient (a live adjustment's ramp) runs while the start-up one dies out: the period the
    # noise bound looks at begins once both are over.
    n_min = min(n_total, m + int(math.ceil(max(SETTLE_S, transient_s) * rate_hz)))
    n_cap = min(n_total, max(n_min, int(math.ceil(DRY_RUN_CAP_S * rate_hz))))
    plant = Plant(PlantModel.build(params), period, seed=seed)
    r0 = trajectory.sample(0.0)
    first = controller.settled_pressure_mpa(r0, Measurement(0.0, r0.hip_rad, r0.knee_rad))
    safe0 = SafetyLayer(params).filter(0.0, (r0.hip_rad, r0.knee_rad), first)
    plant.reset(r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s, pressure_mpa=safe0.pressure_mpa)
    safety = SafetyLayer(params)
    (h_lo, h_hi), (k_lo, k_hi) = params.joints.rom_rad
    tolerance, sigma = params.safety.rom_tolerance_rad, params.sensors.potentiometer_noise_rad
    angles: list[tuple[float, float]] = []  # true angles per control instant
    saturated = 0
    name = getattr(controller, "name", "the")
    controller.reset()
    k, n_run, probability = 0, n_min, 1.0
    try:
        while True:
            while k < n_run:
                t = k * period
                plant.advance_to(t)
                hip, knee = plant.sense()
                meas = Measurement(plant.time_s, hip, knee, tuple(plant.state.pressure_mpa))
                out = controller.step(trajectory.sample(t), meas)
                verdict = safety.filter(t, (hip, knee), out.pressure_mpa)
                plant.command(verdict.pressure_mpa)
                st = plant.state
                angles.append((st.hip_rad, st.knee_rad))
                if out.saturation_mask:
                    saturated += 1
                k += 1
                if verdict.stop:
                    report.dry_run_s = t
                    report.problems.append(Infeasibility(
                        None, t, "nominal_run",
                        f"on the nominal simulator the {name} controller would be stopped at t = {t:.3f} s: "
                        f"{_readable_stop(verdict.reason)}"))
                    return report
            q = np.asarray(angles)
            excess = np.stack([np.maximum(h_lo - q[:, 0], q[:, 0] - h_hi),
                               np.maximum(k_lo - q[:, 1], q[:, 1] - k_hi)], axis=-1)
            report.dry_run_excess_rad = (float(excess[:, 0].max()), float(excess[:, 1].max()))
            left = n_total - k
            if left <= 0:
                probability = 0.0
            else:
                probability = _noise_stop_bound(*_envelope(excess, k, m), tolerance, sigma, left / m)
            if probability <= STOP_PROBABILITY_MAX or k >= n_cap:
                break
            n_run = min(n_cap, k + m)
    finally:
        controller.reset()
    report.dry_run_s = (k - 1) * period
    report.dry_run_saturated_s = saturated * period
    report.stop_probability = min(1.0, probability)
    if probability > STOP_PROBABILITY_MAX:
        j = int(np.argmax(report.dry_run_excess_rad))
        e = report.dry_run_excess_rad[j]
        report.problems.append(Infeasibility(
            JOINT_NAMES[j], report.dry_run_s, "nominal_run",
            f"on the nominal simulator the {name} controller brings the {JOINT_NAMES[j]} "
            f"{1e3 * abs(e):.1f} mrad ({_deg(abs(e))}) {'beyond' if e > 0 else 'inside'} its range-of-motion limit, "
            f"{1e3 * (tolerance - e):.1f} mrad from the {1e3 * tolerance:.0f} mrad stop tolerance: sensor noise "
            f"({1e3 * sigma:.1f} mrad) would stop the remaining {(n_total - k) * period:.0f} s of the session "
            + (f"with a chance up to {100 * probability:.2g} %" if probability < 1.0 else
               "almost surely" if math.isinf(probability) else
               f"almost surely ({probability:.2g} crossings of the tolerance expected)")
            + f" (accepted: a chance below {100 * STOP_PROBABILITY_MAX:.2g} %)"))
    return report


def _readable_stop(reason: str | None) -> str:
    """The safety layer's reason, with the angles also in degrees."""
    import re

    if not reason:
        return "the safety layer stopped it"

    def deg(match: re.Match) -> str:
        value = float(match.group(1))
        return f"{match.group(0)} ({_deg(value)})"

    return re.sub(r"(-?\d+\.\d+) rad(?!/)", deg, reason, count=1)


class ScaledTrajectory(Trajectory):
    """A trajectory shrunk about a centre posture: q = c + s (q_inner - c)."""

    def __init__(self, inner: Trajectory, factor: float, centre_rad: tuple[float, float]) -> None:
        self.inner = inner
        self.factor = float(factor)
        self.centre_rad = centre_rad
        self.kind = inner.kind

    @property
    def period_s(self) -> float:
        return self.inner.period_s

    def derivative_bounds(self) -> DerivativeBounds | None:
        bounds = self.inner.derivative_bounds()
        return None if bounds is None else bounds.scaled(self.factor)

    def sample(self, t_s: float) -> RefSample:
        r = self.inner.sample(t_s)
        s, (c1, c2) = self.factor, self.centre_rad
        return RefSample(c1 + s * (r.hip_rad - c1), c2 + s * (r.knee_rad - c2), s * r.hip_rad_s,
                         s * r.knee_rad_s, s * r.hip_rad_s2, s * r.knee_rad_s2)

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        r = self.inner.sample_array(t_s)
        s, (c1, c2) = self.factor, self.centre_rad
        return RefArrays(r.time_s, c1 + s * (r.hip_rad - c1), c2 + s * (r.knee_rad - c2), s * r.hip_rad_s,
                         s * r.knee_rad_s, s * r.hip_rad_s2, s * r.knee_rad_s2)

    def describe(self) -> dict:
        return {**self.inner.describe(), "scaled_by": self.factor, "scaled_about_rad": list(self.centre_rad)}


def scale_to_fit(trajectory: Trajectory, model: OrthosisModel, duration_s: float, rate_hz: float,
                 controller=None, seed: int = 0, controller_for=None) -> tuple[Trajectory, FeasibilityReport]:
    """The trajectory itself if feasible, else the largest feasible shrink about its mean posture.

    ``controller_for(trajectory)``, when given, builds the controller for each candidate (a
    lag-compensated controller looks ahead along the very reference it runs).
    """
    def check(traj: Trajectory) -> FeasibilityReport:
        ctrl = controller_for(traj) if controller_for is not None else controller
        return check_trajectory(traj, model, duration_s, rate_hz, ctrl, seed)

    report = check(trajectory)
    if report.ok:
        return trajectory, report
    t = _check_times(trajectory, duration_s, rate_hz)
    ref = trajectory.sample_array(t)
    centre = (float(np.mean(ref.hip_rad)), float(np.mean(ref.knee_rad)))
    for (lo, hi), c, name in zip(model.params.joints.rom_rad, centre, JOINT_NAMES):
        if not lo <= c <= hi:
            raise TrajectoryError(f"cannot scale to fit: the mean {name} posture {c:.3f} rad is itself outside "
                                  f"the range of motion [{lo:.3f}, {hi:.3f}] rad")
    lo_s, hi_s = 0.0, 1.0

    def feasible(factor: float) -> bool:
        return check(ScaledTrajectory(trajectory, factor, centre)).ok

    if not feasible(0.0):
        raise TrajectoryError("cannot scale to fit: even holding the mean posture is beyond the muscles")
    for _ in range(12):  # 1/4096 of the amplitude
        mid = 0.5 * (lo_s + hi_s)
        if feasible(mid):
            lo_s = mid
        else:
            hi_s = mid
    scaled = ScaledTrajectory(trajectory, lo_s, centre)
    return scaled, check(scaled)
