"""Controllers: a reference sample and the measured state in, six muscle pressures out.

* ``paper``: the computed-torque feedforward of Prattico, Dzahir and Yamamoto. Newton-Euler
  torques of the reference; in each mono-articular pair the antagonist holds the base force R
  and the agonist pulls C/l + R; pressures by the closed-form inverse of the PAM fit. What the
  paper leaves open is filled as docs/controllers.md explains: the moment arm ``l`` is each
  muscle's own posture-dependent moment arm at the reference posture (the agonist's force is
  chosen so that the pair's net torque is exactly C, which is C/l + R when both arms are equal);
  the bi-articular pair holds R on both muscles, and the mono-articular pairs take the computed
  torque minus the torque that co-contraction produces; the nominal joint damping is part of the
  feedforward torque.
* ``allocation``: the same computed torque shared by all six muscles: the forces closest to the
  base force R (least squares) that produce the torque exactly with every force within what the
  muscle can deliver at its contraction; when no such forces exist, the reachable torque closest
  to the wanted one.
* ``feedback``: the classic computed-torque law tau = M(q)(qdd_ref + Kp e + Kd de) + C(q, qd) + g(q)
  on the measured angles (velocity from filtered differences), allocated as above.
* :class:`LagCompensated` wraps any of them: it inverts the regulators' known first-order lag
  and dead time by commanding p(t + d) + tau dp/dt(t + d), the derivative taken along the
  reference (not of the noisy measurement).

All three evaluate the muscle geometry at the *reference* posture: a muscle's force then
changes with the leg's deviation from the reference in the restoring direction (the PAMs'
intrinsic stiffness under co-contraction), which is what keeps the paper's open-loop scheme
stable. Using the measured posture would cancel that stiffness.

Outputs are not safe to send as they are: every command passes controller.control.safety first.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple, Sequence

from controller.model.orthosis import OrthosisModel
from controller.model.pam import SATURATED, PressureFlag
from controller.interface.device import Measurement
from controller.model.facts import CONTROLLER_NAMES, MUSCLE_NAMES, N_MUSCLES
from controller.control.trajectories import RefSample, Trajectory

HIP_FLEXOR, HIP_EXTENSOR, KNEE_FLEXOR, KNEE_EXTENSOR, BI_FLEXOR, BI_EXTENSOR = range(N_MUSCLES)
_ABOVE = int(PressureFlag.ABOVE_REACH)
_BELOW = int(PressureFlag.BELOW_REACH)


class ControlOutput(NamedTuple):
    pressure_mpa: tuple[float, ...]  # six commands [MPa], muscle order
    force_n: tuple[float, ...]  # the forces the controller asks of the muscles [N]
    flags: tuple[int, ...]  # PressureFlag bits per muscle (BELOW/ABOVE_REACH: saturated, see below)
    tau_ref_nm: tuple[float, float]  # inverse-dynamics torque of the reference (rigid body)
    # Wanted minus deliverable joint torque [N m] (hip, knee): non-zero when the muscles, each
    # within its force range at its contraction, cannot give the torque the controller computed.
    torque_shortfall_nm: tuple[float, float] = (0.0, 0.0)

    @property
    def saturation_mask(self) -> int:
        """Bit i set when muscle i could not deliver the force the controller wanted.

        That is: muscle i at the pressure limit while the controller wanted more from it
        (PressureFlag.ABOVE_REACH), or at the least pressure while it wanted less
        (BELOW_REACH), or its input was invalid. Every controller sets these bits, the clipping
        allocation included (it flags the muscles its bounds hold back).
        """
        mask = 0
        for i, f in enumerate(self.flags):
            if f & SATURATED:
                mask |= 1 << i
        return mask


class Controller(ABC):
    """Same interface for every controller: observe the measurement, compute six pressures."""

    name: str = "controller"

    def __init__(self, model: OrthosisModel, base_force_n: float | None = None) -> None:
        self.model = model
        self.base_force_n = model.params.control.base_force_n if base_force_n is None else float(base_force_n)
        if not (math.isfinite(self.base_force_n) and self.base_force_n >= 0.0):
            raise ValueError(f"base force must be a finite, non-negative force in N, got {base_force_n!r}")

    def reset(self) -> None:
        """Forget any state (velocity estimates) before a new run."""

    def observe(self, meas: Measurement) -> None:
        """Take in a new measurement (updates estimators; default: nothing to estimate)."""

    @abstractmethod
    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        """Pressures for a reference sample, given the latest measurement. No side effects."""

    def step(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        o1, o2 = self.model.params.effects.sensor_offset_rad
        if o1 or o2:  # a diagnosed sensor offset: the controller works on the true angles
            meas = meas._replace(hip_rad=meas.hip_rad - o1, knee_rad=meas.knee_rad - o2)
        self.observe(meas)
        return self.compute(ref, meas)

    def settled_pressure_mpa(self, ref: RefSample, meas: Measurement) -> tuple[float, ...]:
        """The regulator outputs this controller wants at ``ref``: where a simulated session
        starts its regulators, so that the run begins in the steady state of its first sample."""
        return self.compute(ref, meas).pressure_mpa

    def describe(self) -> dict:
        return {"name": self.name, "base_force_n": self.base_force_n}

    # ------------------------------------------------------------- helpers
    def _feedforward_torque(self, ref: RefSample) -> tuple[float, float, float, float]:
        """(ID hip, ID knee, hip + nominal damping, knee + nominal damping) [N m]."""
        t1, t2 = self.model.dynamics.inverse(*ref)
        b1, b2 = self.model.damping_nms_per_rad
        n1, n2 = t1 + b1 * ref.hip_rad_s, t2 + b2 * ref.knee_rad_s
        if self.model.has_effects:  # a diagnosed model: the muscles also overcome friction and springs
            p1, p2 = self.model.passive_torque_nm(ref.hip_rad, ref.knee_rad, ref.hip_rad_s, ref.knee_rad_s)
            n1, n2 = n1 - p1, n2 - p2
        return t1, t2, n1, n2

    def _pressures(self, forces: Sequence[float], contraction: Sequence[float], geometry=None,
                   ref: RefSample | None = None) -> tuple[tuple, tuple]:
        if geometry is not None and ref is not None and self.model.has_effects:
            forces = self.model.commanded_forces_n(forces, geometry.moment_arm_hip_m, geometry.moment_arm_knee_m,
                                                   ref.hip_rad_s, ref.knee_rad_s)
        inv = self.model.pam.scalar.pressure_for_force
        pressures, flags = zip(*[inv(f, y) for f, y in zip(forces, contraction)])
        return pressures, flags

    def _shortfall(self, forces, pressures, flags, g) -> tuple[float, float]:
        """Wanted minus delivered torque when some muscle is saturated (else exactly zero)."""
        if not any(f & SATURATED for f in flags):
            return (0.0, 0.0)
        force = self.model.pam.force_n
        d1 = d2 = 0.0
        for i, (f, p, y) in enumerate(zip(forces, pressures, g.contraction)):
            if flags[i] & SATURATED:
                miss = f - force(p, y)
                d1 += g.moment_arm_hip_m[i] * miss
                d2 += g.moment_arm_knee_m[i] * miss
        return (d1, d2)


def _pair_forces(torque_nm: float, r_pos_m: float, r_neg_m: float, base_n: float) -> tuple[float, float]:
    """Forces of an antagonist pair (arms r_pos > 0 > r_neg) giving ``torque_nm`` exactly.

    The antagonist holds the base force and the agonist takes the rest: the paper's C/l + R
    when the two arms are equal. The switch between agonists happens where both at the base
    force give the torque, so the forces are continuous in the torque.
    """
    if torque_nm >= base_n * (r_pos_m + r_neg_m):
        return (torque_nm - base_n * r_neg_m) / r_pos_m, base_n
    return base_n, (torque_nm - base_n * r_pos_m) / r_neg_m


class PaperController(Controller):
    """The paper's computed-torque feedforward (open loop: the measurement is not used)."""

    name = "paper"

    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        id1, id2, t1, t2 = self._feedforward_torque(ref)
        g = self.model.geometry.at(ref.hip_rad, ref.knee_rad)
        rh, rk = g.moment_arm_hip_m, g.moment_arm_knee_m
        base = self.base_force_n
        # Bi-articular pair at the base force; the mono pairs take what remains.
        t1 -= base * (rh[BI_FLEXOR] + rh[BI_EXTENSOR])
        t2 -= base * (rk[BI_FLEXOR] + rk[BI_EXTENSOR])
        f_hip_ext, f_hip_flex = _pair_forces(t1, rh[HIP_EXTENSOR], rh[HIP_FLEXOR], base)
        f_knee_flex, f_knee_ext = _pair_forces(t2, rk[KNEE_FLEXOR], rk[KNEE_EXTENSOR], base)
        forces = (f_hip_flex, f_hip_ext, f_knee_flex, f_knee_ext, base, base)
        pressures, flags = self._pressures(forces, g.contraction, g, ref)
        shortfall = self._shortfall(forces, pressures, flags, g)
        return ControlOutput(pressures, forces, flags, (id1, id2), shortfall)


def allocate_forces(
    torque_nm: tuple[float, float],
    moment_arms_hip_m: Sequence[float],
    moment_arms_knee_m: Sequence[float],
    lower_n: Sequence[float],
    upper_n: Sequence[float],
    base_n: float,
) -> tuple[tuple[float, ...], bool]:
    """Muscle forces closest to ``base_n`` that produce ``torque_nm`` within the bounds.

    minimize sum (F_i - R)^2  subject to  sum r_i F_i = tau  and  lower <= F <= upper.

    Solved in the dual: F(lambda) = clip(R + A^T lambda, lower, upper) with A = R(q)^T (2 x 6), and
    semismooth Newton on A F(lambda) = tau (a 2 x 2 system per iteration, a few iterations). When
    the torque is outside the reachable set or Newton stalls, scipy's bounded least squares gives
    the forces whose torque is closest to the wanted one. Returns (forces, exact).
    """
    forces, exact, _ = allocate_forces_saturation(torque_nm, moment_arms_hip_m, moment_arms_knee_m, lower_n,
                                                  upper_n, base_n)
    return forces, exact


def allocate_forces_saturation(
    torque_nm: tuple[float, float],
    moment_arms_hip_m: Sequence[float],
    moment_arms_knee_m: Sequence[float],
    lower_n: Sequence[float],
    upper_n: Sequence[float],
    base_n: float,
) -> tuple[tuple[float, ...], bool, tuple[int, ...]]:
    """:func:`allocate_forces` and, per muscle, which bound holds it back.

    Returns (forces, exact, side): side[i] = +1 when muscle i sits at its greatest force and the
    allocation wanted more of it, -1 at its least force wanting less, 0 when it is free. With the
    exact solution the wanted force is the unconstrained R + A^T lambda of the dual; when the
    torque is out of reach, a muscle at a bound is held back when moving it into its range would
    bring the torque closer to the wanted one (the sign of the least-squares gradient).
    """
    rh, rk = moment_arms_hip_m, moment_arms_knee_m
    t1, t2 = torque_nm
    muscles = list(zip(rh, rk, lower_n, upper_n))  # (hip arm, knee arm, least, greatest force)
    scale = 1e-6 * (1.0 + abs(t1) + abs(t2))
    l1 = l2 = 0.0
    for _ in range(30):
        free_11 = free_12 = free_22 = 0.0
        g1 = -t1
        g2 = -t2
        forces = []
        wanted = []  # the unconstrained R + A^T lambda of each muscle
        for a, b, lo, hi in muscles:
            z = base_n + a * l1 + b * l2
            if z <= lo:
                f = lo
            elif z >= hi:
                f = hi
            else:
                f = z
                free_11 += a * a
                free_12 += a * b
                free_22 += b * b
            forces.append(f)
            wanted.append(z)
            g1 += a * f
            g2 += b * f
        if abs(g1) + abs(g2) <= scale:
            side = tuple(1 if z > hi else (-1 if z < lo else 0) for z, (_, _, lo, hi) in zip(wanted, muscles))
            return tuple(forces), True, side
        det = free_11 * free_22 - free_12 * free_12
        if det <= 1e-14 * (free_11 + free_22 + 1e-30) ** 2:
            break  # the free muscles cannot move the torque in every direction
        l1 -= (free_22 * g1 - free_12 * g2) / det
        l2 -= (free_11 * g2 - free_12 * g1) / det
    return _closest_reachable(torque_nm, rh, rk, lower_n, upper_n, base_n)


def _closest_reachable(torque_nm, rh, rk, lower_n, upper_n, base_n) -> tuple[tuple[float, ...], bool]:
    import numpy as np
    from scipy.optimize import lsq_linear

    a = np.array([list(rh), list(rk)])
    n = a.shape[1]
    # Torque error first; a small pull towards the base force makes the answer unique.
    weight = 1e-3 * float(np.max(np.abs(a)))
    lhs = np.vstack([a, weight * np.eye(n)])
    rhs = np.concatenate([np.asarray(torque_nm, dtype=float), weight * base_n * np.ones(n)])
    lower = np.asarray(lower_n, dtype=float)
    upper = np.maximum(np.asarray(upper_n, dtype=float), lower)
    sol = lsq_linear(lhs, rhs, bounds=(lower, upper + 1e-12), method="bvls")
    forces = np.clip(sol.x, lower, upper)
    error = a @ forces - np.asarray(torque_nm, dtype=float)
    exact = bool(np.max(np.abs(error)) <= 1e-6 * (1.0 + np.abs(torque_nm).sum()))
    # d/dF_i of |A F - tau|^2 / 2: negative = more force from muscle i would help.
    grad = a.T @ error
    span = np.maximum(upper - lower, 1e-9)
    at_hi = forces >= upper - 1e-9 * span
    at_lo = forces <= lower + 1e-9 * span
    side = []
    for i in range(n):
        pull = base_n - forces[i] if exact else -grad[i]
        if at_hi[i] and pull > 0.0:
            side.append(1)
        elif at_lo[i] and pull < 0.0:
            side.append(-1)
        else:
            side.append(0)
    return tuple(float(f) for f in forces), exact, tuple(side)


class AllocationController(Controller):
    """Computed torque shared by all six muscles within their force range (see module doc)."""

    name = "allocation"

    def _allocate(self, torque_nm: tuple[float, float], ref: RefSample):
        """Forces, pressures, flags (saturation included) and the torque shortfall."""
        g = self.model.geometry.at(ref.hip_rad, ref.knee_rad)
        bounds = self.model.pam.scalar.force_bounds
        lower, upper = zip(*[bounds(y) for y in g.contraction])
        rh, rk = g.moment_arm_hip_m, g.moment_arm_knee_m
        forces, exact, side = allocate_forces_saturation(torque_nm, rh, rk, lower, upper, self.base_force_n)
        pressures, flags = self._pressures(forces, g.contraction, g, ref)
        if any(side):
            flags = tuple(f | (_ABOVE if s > 0 else _BELOW if s < 0 else 0) for f, s in zip(flags, side))
        shortfall = (0.0, 0.0)
        if not exact:
            shortfall = (torque_nm[0] - sum(r * f for r, f in zip(rh, forces)),
                         torque_nm[1] - sum(r * f for r, f in zip(rk, forces)))
        return pressures, forces, flags, shortfall

    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        id1, id2, t1, t2 = self._feedforward_torque(ref)
        pressures, forces, flags, shortfall = self._allocate((t1, t2), ref)
        return ControlOutput(pressures, forces, flags, (id1, id2), shortfall)


class VelocityEstimator:
    """Joint velocities from successive potentiometer readings: differences, first-order low-pass."""

    def __init__(self, cutoff_hz: float) -> None:
        self.cutoff_hz = float(cutoff_hz)
        self.reset()

    def reset(self) -> None:
        self._last: Measurement | None = None
        self.rad_s = (0.0, 0.0)

    def update(self, meas: Measurement) -> None:
        last = self._last
        if last is not None and meas.time_s > last.time_s and math.isfinite(meas.hip_rad + meas.knee_rad):
            dt = meas.time_s - last.time_s
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            v1, v2 = self.rad_s
            v1 += alpha * ((meas.hip_rad - last.hip_rad) / dt - v1)
            v2 += alpha * ((meas.knee_rad - last.knee_rad) / dt - v2)
            self.rad_s = (v1, v2)
        if math.isfinite(meas.hip_rad + meas.knee_rad):
            self._last = meas


class FeedbackController(AllocationController):
    """Computed-torque with PD on the measured angles: M(q)(qdd_ref + Kp e + Kd de) + C + g."""

    name = "feedback"

    def __init__(
        self,
        model: OrthosisModel,
        base_force_n: float | None = None,
        kp_per_s2: tuple[float, float] | None = None,
        kd_per_s: tuple[float, float] | None = None,
        velocity_filter_hz: float | None = None,
    ) -> None:
        super().__init__(model, base_force_n)
        c = model.params.control
        self.kp_per_s2 = tuple(c.feedback_kp_per_s2 if kp_per_s2 is None else kp_per_s2)
        self.kd_per_s = tuple(c.feedback_kd_per_s if kd_per_s is None else kd_per_s)
        for name, gains in (("kp_per_s2", self.kp_per_s2), ("kd_per_s", self.kd_per_s)):
            if len(gains) != 2 or not all(math.isfinite(g) and g >= 0.0 for g in gains):
                raise ValueError(f"{name} must be two finite, non-negative gains (hip, knee), got {gains!r}")
        self.velocity_filter_hz = c.velocity_filter_hz if velocity_filter_hz is None else float(velocity_filter_hz)
        self.velocity = VelocityEstimator(self.velocity_filter_hz)

    def reset(self) -> None:
        self.velocity.reset()

    def observe(self, meas: Measurement) -> None:
        self.velocity.update(meas)

    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        dyn = self.model.dynamics
        q1, q2 = meas.hip_rad, meas.knee_rad
        if not (math.isfinite(q1) and math.isfinite(q2)):
            q1, q2 = ref.hip_rad, ref.knee_rad  # the safety layer stops the run on a bad sensor
        v1, v2 = self.velocity.rad_s
        kp1, kp2 = self.kp_per_s2
        kd1, kd2 = self.kd_per_s
        a1 = ref.hip_rad_s2 + kp1 * (ref.hip_rad - q1) + kd1 * (ref.hip_rad_s - v1)
        a2 = ref.knee_rad_s2 + kp2 * (ref.knee_rad - q2) + kd2 * (ref.knee_rad_s - v2)
        t1, t2 = dyn.inverse(q1, q2, v1, v2, a1, a2)
        b1, b2 = self.model.damping_nms_per_rad
        t1 += b1 * v1
        t2 += b2 * v2
        if self.model.has_effects:
            p1, p2 = self.model.passive_torque_nm(q1, q2, v1, v2)
            t1, t2 = t1 - p1, t2 - p2
        pressures, forces, flags, shortfall = self._allocate((t1, t2), ref)
        id1, id2 = dyn.inverse(*ref)
        return ControlOutput(pressures, forces, flags, (id1, id2), shortfall)

    def describe(self) -> dict:
        return {
            **super().describe(),
            "kp_per_s2": list(self.kp_per_s2),
            "kd_per_s": list(self.kd_per_s),
            "velocity_filter_hz": self.velocity_filter_hz,
        }


class LagCompensated(Controller):
    """Pneumatic lag compensation around any controller.

    For regulators that behave as tau p_dot + p = u(t - d), the command u(t) = p*(t + d) +
    tau dp*/dt(t + d) makes the pressure follow the wanted p*. p* is the inner controller's output
    at time t + d: the reference sampled then, and the measured posture predicted to then with a
    filtered velocity estimate (which only controllers that use the measurement see). Its time
    derivative is a difference quotient over ``step_s``, along the reference and the predicted
    posture, so the raw sensor noise is not differentiated.
    """

    def __init__(
        self,
        inner: Controller,
        trajectory: Trajectory,
        time_constant_s: float | None = None,
        dead_time_s: float | None = None,
        step_s: float = 0.005,
        velocity_filter_hz: float | None = None,
    ) -> None:
        super().__init__(inner.model, inner.base_force_n)
        pn = inner.model.params.pneumatics
        self.inner = inner
        self.trajectory = trajectory
        self.time_constant_s = pn.time_constant_s if time_constant_s is None else float(time_constant_s)
        # Per-muscle lags of a diagnosed model ([effects] time_constant_s), else one for all.
        per_muscle = inner.model.params.effects.time_constant_s
        self.time_constants_s = (tuple(per_muscle) if per_muscle is not None and time_constant_s is None
                                 else (self.time_constant_s,) * N_MUSCLES)
        self.dead_time_s = pn.dead_time_s if dead_time_s is None else float(dead_time_s)
        self.step_s = float(step_s)
        self.velocity = VelocityEstimator(inner.model.params.control.velocity_filter_hz
                                          if velocity_filter_hz is None else velocity_filter_hz)
        self.name = f"{inner.name}+lag"

    def reset(self) -> None:
        self.inner.reset()
        self.velocity.reset()

    def observe(self, meas: Measurement) -> None:
        self.inner.observe(meas)
        self.velocity.update(meas)

    def _ahead(self, meas: Measurement, dt_s: float) -> tuple[RefSample, Measurement]:
        v1, v2 = self.velocity.rad_s
        t = meas.time_s + dt_s
        predicted = meas._replace(time_s=t, hip_rad=meas.hip_rad + dt_s * v1, knee_rad=meas.knee_rad + dt_s * v2)
        return self.trajectory.sample(t), predicted

    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        d, h = self.dead_time_s, self.step_s
        now = self.inner.compute(*self._ahead(meas, d))
        ahead = self.inner.compute(*self._ahead(meas, d + h))
        pressures = tuple(p0 + (tau / h) * (p1 - p0)
                          for p0, p1, tau in zip(now.pressure_mpa, ahead.pressure_mpa, self.time_constants_s))
        # A lead beyond the pressure range is clipped by the safety layer: the regulator then
        # cannot bring the muscle to its force on time, which is saturation too.
        pam = self.model.pam
        lo, hi = pam.pressure_min_mpa, pam.pressure_max_mpa
        flags = tuple(f | (_ABOVE if p > hi else _BELOW if p < lo else 0) for f, p in zip(now.flags, pressures))
        # The reference torque logged is the one at the current time, as for any controller.
        id1, id2 = self.model.dynamics.inverse(*ref)
        return ControlOutput(pressures, now.force_n, flags, (id1, id2), now.torque_shortfall_nm)

    def settled_pressure_mpa(self, ref: RefSample, meas: Measurement) -> tuple[float, ...]:
        # The wanted pressures, not the lead the regulators need to reach them.
        return self.inner.settled_pressure_mpa(ref, meas)

    def describe(self) -> dict:
        return {
            **self.inner.describe(),
            "name": self.name,
            "lag_compensation": {"time_constant_s": self.time_constant_s, "dead_time_s": self.dead_time_s},
        }


def make_controller(
    name: str,
    model: OrthosisModel,
    trajectory: Trajectory | None = None,
    base_force_n: float | None = None,
    lag_compensation: bool = False,
    rate_hz: float | None = None,
) -> Controller:
    """A controller by name (``paper``, ``allocation``, ``feedback``), optionally lag-compensated."""
    if name == "paper":
        ctrl: Controller = PaperController(model, base_force_n)
    elif name == "allocation":
        ctrl = AllocationController(model, base_force_n)
    elif name == "feedback":
        ctrl = FeedbackController(model, base_force_n)
    else:
        raise ValueError(f"unknown controller '{name}'; choose one of {', '.join(CONTROLLER_NAMES)}")
    if lag_compensation:
        if trajectory is None:
            raise ValueError("lag compensation needs the trajectory (it looks ahead along the reference)")
        period = 1.0 / (rate_hz or model.params.control.rate_hz)
        ctrl = LagCompensated(ctrl, trajectory, step_s=period)
    return ctrl
