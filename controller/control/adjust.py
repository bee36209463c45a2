"""Live adjustment of a running session: what may change, how a change ramps in, its check.

Pure (no I/O, threads or clock): the runtime hands changes to :class:`AdjustableTrajectory` at
the session times it chooses; the server checks them first with :func:`check_adjustment`.

What the operator may change while a session runs (:data:`FIELDS`):

* ``hip_amplitude_fraction``, ``knee_amplitude_fraction``: each joint's amplitude as a fraction
  of the amplitude the session was set with, about the set mean (1: as set; 0: hold the mean);
* ``period_s``: the speed, as the cycle period;
* ``base_force_n``: the controller's base (co-contraction) force R;
* ``guidance_fraction``: the controller's guidance, where it has one (:func:`guidance_of`): the
  ``feedback`` controller's PD gains, Kp scaled by g and Kd by sqrt(g) (the stiffness about the
  reference scales by g and the damping ratio Kd / (2 sqrt Kp) is kept), 0 <= g <= 1 (1: the
  tuned gains, the largest the 50 ms regulator lag allows, docs/controllers.md). The ``paper``
  and ``allocation`` controllers are feedforward (the measurement is not used): no guidance.

The reference (``b`` the session's trajectory, sine, square or recorded walk, ``m_j`` its set mean)::

    q_j(t) = m_j + a_j(t) (b_j(tau(t)) - m_j),    dtau/dt = s(t) = T_set / T(t)

``tau`` is the trajectory's own clock: a speed change warps time through the phase
``tau / T_set`` (continuous with its first two derivatives), so the cycle goes on where it was.

A change at ``t0`` moves each channel c (the two amplitude fractions, the speed s, the base
force, the guidance) by its step d_c along the minimum-jerk step ``g(x) = 10x^3 - 15x^4 + 6x^5``,
``x = (t - t0) / RAMP_S``: value, rate and second derivative continuous, so the reference and its
velocity and acceleration (and so the computed torque and the pressures) have no step; the jerk
is bounded (:meth:`AdjustableTrajectory.derivative_bounds`). Changes that overlap add their steps;
all ramps last ``RAMP_S``, so a later one lags an earlier one and every channel stays a convex
combination of the values asked for (it never overshoots them).

The bounds (per joint; B_n the n-th derivative bound of the trajectory at its set speed, B_0
the largest |b - m|; A_0 the largest amplitude fraction and S_0 the largest speed asked for;
A_n, S_n the ramps' n-th derivative bounds, sum over the ramps of |d| c_n / RAMP_S^n with
c = 15/8, 10/sqrt(3), 60, the minimum-jerk step's peaks)::

    |dq/dt|    <= A1 B0 + A0 B1 S0
    |d2q/dt2|  <= A2 B0 + 2 A1 B1 S0 + A0 (B2 S0^2 + B1 S1)
    |d3q/dt3|  <= A3 B0 + 3 A2 B1 S0 + 3 A1 (B2 S0^2 + B1 S1) + A0 (B3 S0^3 + 3 B2 S0 S1 + B1 S2)

Honest bounds, so the feasibility check (controller/control/feasibility.py) samples the adjusted
reference as finely as it needs. :func:`check_adjustment` checks a change as a new session is
checked (range of motion, the muscles' capacity, the controller's force, the nominal simulator),
over the rest of the session under the new settings, the ramp included.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import asdict, dataclass, fields, replace
from typing import Callable, Sequence

import numpy as np

from controller.control.controllers import ControlOutput, Controller, FeedbackController
from controller.control.trajectories import (MIN_JERK_PEAKS, DerivativeBounds, RefArrays, RefSample, Trajectory,
                                             _min_jerk)
from controller.interface.device import Measurement

# Every change ramps in over this long (a whole ramp within 1 s of the request, docs/runtime.md).
RAMP_S = 0.8
# The feedback controller's gains are tuned as high as the regulators' lag allows: no more.
MAX_GUIDANCE = 1.0

FIELDS: tuple[str, ...] = ("hip_amplitude_fraction", "knee_amplitude_fraction", "period_s", "base_force_n",
                           "guidance_fraction")
FIELD_UNITS: dict[str, str] = {
    "hip_amplitude_fraction": "fraction of the set hip amplitude",
    "knee_amplitude_fraction": "fraction of the set knee amplitude",
    "period_s": "s (cycle period)",
    "base_force_n": "N (co-contraction)",
    "guidance_fraction": "fraction of the tuned feedback gains",
}
_HIP, _KNEE, _SPEED, _FORCE, _GUIDE = range(5)  # the channels
_N_CHANNELS = 5
_JERK_PEAK = MIN_JERK_PEAKS[2]


class AdjustmentRefused(ValueError):
    """A change that is not applied: the field it concerns (None: the request as a whole), why
    (one line), and the kind of limit (``value``, ``no_guidance``, ``ended``, or a feasibility
    limit: ``range_of_motion``, ``muscle_capacity``, ``too_fast``, ``controller_saturation``,
    ``nominal_run``)."""

    def __init__(self, field: str | None, message: str, limit: str = "value", joint: str | None = None,
                 beyond: str | None = None) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field, self.message, self.limit, self.joint = field, message, limit, joint
        self.beyond = beyond  # a range-of-motion refusal with a narrower range given: "orthosis" or "narrower"


@dataclass(frozen=True)
class Settings:
    """What a live adjustment sets (see the module doc); ``guidance_fraction`` None: the controller has none."""

    hip_amplitude_fraction: float
    knee_amplitude_fraction: float
    period_s: float
    base_force_n: float
    guidance_fraction: float | None

    def as_dict(self) -> dict:
        return asdict(self)

    def replace(self, **changes) -> "Settings":
        return replace(self, **{k: v for k, v in changes.items() if v is not None})

    def changed(self, other: "Settings") -> list[str]:
        """The fields whose value differs in ``other``, in FIELDS order."""
        return [f.name for f in fields(self) if getattr(self, f.name) != getattr(other, f.name)]


@dataclass(frozen=True)
class Change:
    """An accepted change: it ramps from ``old`` to ``new`` over [start_s, start_s + ramp_s],
    ``start_s`` on the trajectory's clock (the run phase's: session time minus the approach)."""

    start_s: float
    ramp_s: float
    old: Settings
    new: Settings

    @property
    def end_s(self) -> float:
        return self.start_s + self.ramp_s

    @property
    def fields(self) -> list[str]:
        return self.old.changed(self.new)


def guidance_of(controller: Controller) -> str | None:
    """What the controller's guidance is, in words, or None when it has none (feedforward)."""
    inner = _chain(controller)[-1]
    if isinstance(inner, FeedbackController):
        return "the feedback gains: Kp x g, Kd x sqrt(g) (stiffness about the reference x g, damping ratio kept)"
    return None


def _chain(controller) -> list:
    out = [controller]
    while getattr(out[-1], "inner", None) is not None:
        out.append(out[-1].inner)
    return out


def base_shape(trajectory: Trajectory) -> tuple[tuple[float, float], tuple[float, float]]:
    """(set mean per joint, bound on |q - mean| per joint) of a trajectory [rad].

    Sine and square: their mean and amplitude; a recorded walk: its series' mean and the sum of
    its harmonics' magnitudes (an exact bound); anything else: its mean over a period and the
    largest deviation on a 1 ms grid, plus what its velocity bound allows between two samples."""
    from controller.control.recorded import RecordedTrajectory

    if isinstance(trajectory, RecordedTrajectory):
        c = trajectory.cycle
        dev = (float(np.sum(np.hypot(c.hip_cos_rad, c.hip_sin_rad))),
               float(np.sum(np.hypot(c.knee_cos_rad, c.knee_sin_rad))))
        return (c.hip_mean_rad, c.knee_mean_rad), dev
    if all(hasattr(trajectory, n) for n in ("hip_mean_rad", "knee_mean_rad", "hip_amplitude_rad", "knee_amplitude_rad")):
        return ((trajectory.hip_mean_rad, trajectory.knee_mean_rad),
                (trajectory.hip_amplitude_rad, trajectory.knee_amplitude_rad))
    h = 1e-3
    t = np.arange(0.0, trajectory.period_s, h)
    ref = trajectory.sample_array(t)
    bounds = trajectory.derivative_bounds()
    centre, dev = [], []
    for j, q in enumerate((ref.hip_rad, ref.knee_rad)):
        m = float(np.mean(q))
        slack = 0.5 * h * bounds.velocity_rad_s[j] if bounds is not None else 0.0
        centre.append(m)
        dev.append(float(np.max(np.abs(q - m))) + slack)
    return (centre[0], centre[1]), (dev[0], dev[1])


def _integral_step(x: float) -> float:
    """The minimum-jerk step's integral from 0 to x in [0, 1] (x^3 (10 - 15x + 6x^2) integrates to this; 1/2 at 1)."""
    x4 = x * x * x * x
    return x4 * (2.5 - 3.0 * x + x * x)


class AdjustableTrajectory(Trajectory):
    """A session's trajectory whose amplitudes and speed (and the controller's base force and
    guidance, read by :class:`AdjustedController`) change over time by :meth:`schedule`.

    Until the first change it is the trajectory itself, sample for sample. Times are the
    trajectory's own (the run phase's clock)."""

    def __init__(self, base: Trajectory, base_force_n: float, guidance: bool = False, ramp_s: float = RAMP_S) -> None:
        if not (math.isfinite(ramp_s) and ramp_s > 0.0):
            raise ValueError(f"a ramp lasts a positive time, got {ramp_s}")
        self.base = base
        self.kind = base.kind
        self.ramp_s = float(ramp_s)
        self.set_period_s = float(base.period_s)
        self.centre_rad, self.deviation_rad = base_shape(base)
        self.initial = Settings(1.0, 1.0, self.set_period_s, float(base_force_n), 1.0 if guidance else None)
        self.changes: list[Change] = []
        self._starts: list[float] = []
        self._ends: list[float] = []
        self._deltas: list[tuple[float, ...]] = []
        v0 = self._values(self.initial)
        self._prefix: list[tuple[float, ...]] = [v0]  # channel values after i completed ramps
        self._warp: list[tuple[float, float]] = [(0.0, 0.0)]  # (sum d_s, sum d_s (start + ramp/2)) of them
        self._cache_settled()

    # ------------------------------------------------------------------ settings
    @property
    def settings(self) -> Settings:
        """The latest settings asked for (where the channels end once every ramp is done)."""
        return self.changes[-1].new if self.changes else self.initial

    @property
    def has_guidance(self) -> bool:
        return self.initial.guidance_fraction is not None

    @property
    def period_s(self) -> float:
        return self.settings.period_s

    def _values(self, s: Settings) -> tuple[float, ...]:
        g = s.guidance_fraction if s.guidance_fraction is not None else 0.0
        return (s.hip_amplitude_fraction, s.knee_amplitude_fraction, self.set_period_s / s.period_s,
                s.base_force_n, g)

    def schedule(self, start_s: float, new: Settings) -> Change:
        """Ramp from the current settings to ``new`` from ``start_s`` on (not before the latest
        change's start). Returns the change (its ``fields`` may be empty: nothing moves)."""
        start_s = float(start_s)
        if not math.isfinite(start_s):
            raise ValueError(f"a change starts at a finite time, got {start_s}")
        if self._starts and start_s < self._starts[-1]:
            raise ValueError(f"a change at {start_s} s cannot start before the previous one ({self._starts[-1]} s)")
        if (new.guidance_fraction is None) != (self.initial.guidance_fraction is None):
            raise ValueError("guidance_fraction must be None exactly when the controller has no guidance")
        old = self.settings
        change = Change(start_s, self.ramp_s, old, new)
        delta = tuple(b - a for a, b in zip(self._values(old), self._values(new)))
        self.changes.append(change)
        self._starts.append(start_s)
        self._ends.append(start_s + self.ramp_s)
        self._deltas.append(delta)
        last = self._prefix[-1]
        self._prefix.append(tuple(v + d for v, d in zip(last, delta)))
        w1, w2 = self._warp[-1]
        ds = delta[_SPEED]
        self._warp.append((w1 + ds, w2 + ds * (start_s + 0.5 * self.ramp_s)))
        self._cache_settled()
        return change

    def _cache_settled(self) -> None:
        """What the hot path reads once every ramp is done (and before the first)."""
        v, (w1, w2) = self._prefix[-1], self._warp[-1]
        self._settled = (v[_HIP], v[_KNEE], v[_SPEED], w1, w2)
        s0 = self.initial
        self._initial_controller = (s0.base_force_n, s0.guidance_fraction)
        self._final_controller = (v[_FORCE], v[_GUIDE] if self.has_guidance else None)

    def copy(self) -> "AdjustableTrajectory":
        out = AdjustableTrajectory.__new__(AdjustableTrajectory)
        out.__dict__.update(self.__dict__)
        for name in ("changes", "_starts", "_ends", "_deltas", "_prefix", "_warp"):
            setattr(out, name, list(getattr(self, name)))
        return out

    def with_change(self, start_s: float, new: Settings) -> "AdjustableTrajectory":
        """A copy with the change scheduled (this one is left as it is)."""
        out = self.copy()
        out.schedule(start_s, new)
        return out

    # ------------------------------------------------------------------ evaluation
    def _channels(self, t_s: float):
        """(values, rates, second derivatives, tau) of the channels at t (some ramp started)."""
        n = bisect_right(self._starts, t_s)
        c = bisect_right(self._ends, t_s)
        v = list(self._prefix[c])
        dv = [0.0] * _N_CHANNELS
        ddv = [0.0] * _N_CHANNELS
        w1, w2 = self._warp[c]
        tau = t_s + w1 * t_s - w2
        d = self.ramp_s
        for k in range(c, n):
            x = (t_s - self._starts[k]) / d
            g, dg, ddg = _min_jerk(x)
            delta = self._deltas[k]
            for ch in range(_N_CHANNELS):
                dk = delta[ch]
                if dk:
                    v[ch] += dk * g
                    dv[ch] += dk * dg / d
                    ddv[ch] += dk * ddg / (d * d)
            tau += delta[_SPEED] * d * _integral_step(x)
        return v, dv, ddv, tau

    def controller_settings(self, t_s: float) -> tuple[float, float | None]:
        """(base force [N], guidance fraction or None) at t."""
        if not self._starts or t_s < self._starts[0]:
            return self._initial_controller
        if t_s >= self._ends[-1]:
            return self._final_controller
        v = self._channels(t_s)[0]
        return v[_FORCE], (v[_GUIDE] if self.has_guidance else None)

    def sample(self, t_s: float) -> RefSample:
        if not self._starts or t_s < self._starts[0]:
            return self.base.sample(t_s)
        if t_s >= self._ends[-1]:  # every ramp done: constant amplitudes and speed
            a1, a2, s, w1, w2 = self._settled
            b = self.base.sample(t_s + w1 * t_s - w2)
            m1, m2 = self.centre_rad
            return RefSample(m1 + a1 * (b.hip_rad - m1), m2 + a2 * (b.knee_rad - m2), a1 * s * b.hip_rad_s,
                             a2 * s * b.knee_rad_s, a1 * s * s * b.hip_rad_s2, a2 * s * s * b.knee_rad_s2)
        v, dv, ddv, tau = self._channels(t_s)
        b = self.base.sample(tau)
        s, ds = v[_SPEED], dv[_SPEED]
        (m1, m2) = self.centre_rad
        e1, e2 = b.hip_rad - m1, b.knee_rad - m2
        a1, a2 = v[_HIP], v[_KNEE]
        da1, da2 = dv[_HIP], dv[_KNEE]
        dda1, dda2 = ddv[_HIP], ddv[_KNEE]
        v1, v2 = b.hip_rad_s * s, b.knee_rad_s * s
        return RefSample(
            m1 + a1 * e1,
            m2 + a2 * e2,
            da1 * e1 + a1 * v1,
            da2 * e2 + a2 * v2,
            dda1 * e1 + 2.0 * da1 * v1 + a1 * (b.hip_rad_s2 * s * s + b.hip_rad_s * ds),
            dda2 * e2 + 2.0 * da2 * v2 + a2 * (b.knee_rad_s2 * s * s + b.knee_rad_s * ds),
        )

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        if not self._starts:
            return self.base.sample_array(t)
        d = self.ramp_s
        v0 = self._prefix[0]
        v = [np.full(t.shape, v0[ch]) for ch in range(_N_CHANNELS)]
        dv = [np.zeros(t.shape) for _ in range(_N_CHANNELS)]
        ddv = [np.zeros(t.shape) for _ in range(_N_CHANNELS)]
        tau = t.copy()
        for start, delta in zip(self._starts, self._deltas):
            x = np.clip((t - start) / d, 0.0, 1.0)
            g, dg, ddg = _min_jerk(x)
            for ch in (_HIP, _KNEE, _SPEED):
                if delta[ch]:
                    v[ch] = v[ch] + delta[ch] * g
                    dv[ch] = dv[ch] + delta[ch] * dg / d
                    ddv[ch] = ddv[ch] + delta[ch] * ddg / (d * d)
            if delta[_SPEED]:
                x4 = x ** 4
                tau = tau + delta[_SPEED] * (d * x4 * (2.5 - 3.0 * x + x * x) + np.maximum(0.0, t - start - d))
        b = self.base.sample_array(tau)
        s, ds = v[_SPEED], dv[_SPEED]
        out = []
        for q, qd, qdd, m, a, da, dda in ((b.hip_rad, b.hip_rad_s, b.hip_rad_s2, self.centre_rad[0], v[_HIP],
                                           dv[_HIP], ddv[_HIP]),
                                          (b.knee_rad, b.knee_rad_s, b.knee_rad_s2, self.centre_rad[1], v[_KNEE],
                                           dv[_KNEE], ddv[_KNEE])):
            e = q - m
            out.append((m + a * e, da * e + a * qd * s, dda * e + 2.0 * da * qd * s + a * (qdd * s * s + qd * ds)))
        (p1, v1, a1), (p2, v2, a2) = out
        columns = [p1, p2, v1, v2, a1, a2]
        before = t < self._starts[0]
        if np.any(before):  # the trajectory itself there, sample for sample (as sample() gives)
            plain = self.base.sample_array(t[before])
            for column, value in zip(columns, plain[1:]):
                column[before] = value
        return RefArrays(t, *columns)

    # ------------------------------------------------------------------ bounds
    def _bounds_from(self, first: int, start_values: tuple[float, ...]) -> DerivativeBounds | None:
        """The module doc's bounds, over the ramps from index ``first`` on, the channels starting
        at ``start_values`` (what they hold before those ramps)."""
        base = self.base.derivative_bounds()
        if base is None:
            return None
        d = self.ramp_s
        c1, c2, c3 = MIN_JERK_PEAKS[0] / d, MIN_JERK_PEAKS[1] / d ** 2, _JERK_PEAK / d ** 3
        hull = [list(start_values)]
        value = list(start_values)
        total = [0.0] * _N_CHANNELS
        for delta in self._deltas[first:]:
            value = [x + y for x, y in zip(value, delta)]
            hull.append(value)
            total = [x + abs(y) for x, y in zip(total, delta)]
        s0 = max(abs(h[_SPEED]) for h in hull)
        s1, s2 = total[_SPEED] * c1, total[_SPEED] * c2
        out = ([], [], [])
        for j, ch in ((0, _HIP), (1, _KNEE)):
            b0 = self.deviation_rad[j]
            b1, b2, b3 = base.velocity_rad_s[j], base.acceleration_rad_s2[j], base.jerk_rad_s3[j]
            a0 = max(abs(h[ch]) for h in hull)
            a1, a2, a3 = total[ch] * c1, total[ch] * c2, total[ch] * c3
            out[0].append(a1 * b0 + a0 * b1 * s0)
            out[1].append(a2 * b0 + 2.0 * a1 * b1 * s0 + a0 * (b2 * s0 * s0 + b1 * s1))
            out[2].append(a3 * b0 + 3.0 * a2 * b1 * s0 + 3.0 * a1 * (b2 * s0 * s0 + b1 * s1)
                          + a0 * (b3 * s0 ** 3 + 3.0 * b2 * s0 * s1 + b1 * s2))
        return DerivativeBounds(*(tuple(x) for x in out))

    def derivative_bounds(self) -> DerivativeBounds | None:
        return self._bounds_from(0, self._prefix[0])

    def window(self, start_s: float) -> "AdjustedWindow":
        """The rest of the reference from ``start_s`` on, on a clock that starts there."""
        return AdjustedWindow(self, start_s)

    def summary(self, time_offset_s: float = 0.0, until_s: float = math.inf) -> dict:
        """The adjustments, JSON-ready (meta.json ``adjustments``): times + ``time_offset_s`` (the
        approach: session time); only those whose ramp began by ``until_s`` (same clock)."""
        began = [c for c in self.changes if c.fields and c.start_s + time_offset_s <= until_s + 1e-9]
        return {
            "count": len(began),
            "ramp_s": self.ramp_s,
            "initial": self.initial.as_dict(),
            "final": (began[-1].new if began else self.initial).as_dict(),
            "changes": [{"time_s": c.start_s + time_offset_s, "ramp_end_s": c.end_s + time_offset_s,
                         "fields": c.fields, "old": {f: getattr(c.old, f) for f in c.fields},
                         "new": {f: getattr(c.new, f) for f in c.fields}} for c in began],
        }

    def describe(self) -> dict:
        return self.base.describe()


class AdjustedWindow(Trajectory):
    """An adjustable trajectory from ``start_s`` on, time counted from there: what a change's
    check looks at. ``transient_s``: how long until every ramp in it is done; ``period_s``: the
    period after that (the settings asked for last)."""

    def __init__(self, parent: AdjustableTrajectory, start_s: float) -> None:
        self.parent = parent
        self.start_s = float(start_s)
        self.kind = parent.kind
        ends = parent._ends
        self.transient_s = max(0.0, ends[-1] - self.start_s) if ends else 0.0

    @property
    def period_s(self) -> float:
        return self.parent.period_s

    def sample(self, t_s: float) -> RefSample:
        return self.parent.sample(self.start_s + t_s)

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        ref = self.parent.sample_array(self.start_s + t)
        return ref._replace(time_s=t)

    def derivative_bounds(self) -> DerivativeBounds | None:
        p = self.parent
        first = bisect_right(p._ends, self.start_s)  # ramps still moving at or after start_s
        return p._bounds_from(first, p._prefix[first])

    def describe(self) -> dict:
        return {**self.parent.describe(), "from_s": self.start_s}


class AdjustedController(Controller):
    """Any controller whose base force (and guidance, where it has one) follow an adjustable
    trajectory's settings: before each step they are set for the measurement's time plus
    ``shift_s`` on the trajectory's clock (the loop: minus the approach; a check's window: plus
    the window's start). Outputs are the inner controller's."""

    def __init__(self, inner: Controller, adjustable: AdjustableTrajectory, shift_s: float = 0.0) -> None:
        super().__init__(inner.model, inner.base_force_n)
        self.inner = inner
        self.adjustable = adjustable
        self.shift_s = float(shift_s)
        self.name = inner.name
        self._levels = _chain(inner)
        last = self._levels[-1]
        self._feedback = last if isinstance(last, FeedbackController) else None
        if self._feedback is not None:
            self._kp0, self._kd0 = tuple(last.kp_per_s2), tuple(last.kd_per_s)
        self._applied: tuple | None = None

    def _apply(self, time_s: float) -> None:
        now = self.adjustable.controller_settings(time_s + self.shift_s)
        if now == self._applied:
            return
        self._applied = now
        force, guidance = now
        self.base_force_n = force
        for level in self._levels:
            level.base_force_n = force
        fb = self._feedback
        if fb is not None and guidance is not None:
            g = max(0.0, guidance)
            r = math.sqrt(g)
            fb.kp_per_s2 = (g * self._kp0[0], g * self._kp0[1])
            fb.kd_per_s = (r * self._kd0[0], r * self._kd0[1])

    def reset(self) -> None:
        self.inner.reset()

    def observe(self, meas: Measurement) -> None:
        self.inner.observe(meas)

    def compute(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        self._apply(meas.time_s)
        return self.inner.compute(ref, meas)

    def step(self, ref: RefSample, meas: Measurement) -> ControlOutput:
        self._apply(meas.time_s)
        return self.inner.step(ref, meas)

    def settled_pressure_mpa(self, ref: RefSample, meas: Measurement) -> tuple[float, ...]:
        self._apply(meas.time_s)
        return self.inner.settled_pressure_mpa(ref, meas)

    def describe(self) -> dict:
        return self.inner.describe()


# ------------------------------------------------------------------------ the check
def validate_settings(new: Settings, adjustable: AdjustableTrajectory, controller_name: str = "session's") -> None:
    """Values a change may take at all (whether the orthosis can follow them is the check's).
    Raises AdjustmentRefused naming the field."""
    def bad(field: str, why: str) -> AdjustmentRefused:
        return AdjustmentRefused(field, why)

    for name in ("hip_amplitude_fraction", "knee_amplitude_fraction"):
        v = getattr(new, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
            raise bad(name, f"{v!r} is not a fraction of the set amplitude (a finite number >= 0; 1 = as set)")
    if not (math.isfinite(new.period_s) and new.period_s > 0.0):
        raise bad("period_s", f"{new.period_s!r} is not a cycle period (a positive number of seconds)")
    if not (math.isfinite(new.base_force_n) and new.base_force_n >= 0.0):
        raise bad("base_force_n", f"{new.base_force_n!r} is not a base force (a finite number of N >= 0)")
    g = new.guidance_fraction
    if not adjustable.has_guidance:
        if g is not None:
            raise AdjustmentRefused("guidance_fraction", f"the {controller_name} controller has no guidance: it is "
                                    "feedforward (the measurement is not used); only the feedback controller has "
                                    "one (its gains)", "no_guidance")
        return
    if g is None or not (math.isfinite(g) and 0.0 <= g <= MAX_GUIDANCE):
        raise bad("guidance_fraction", f"{g!r} is outside 0..{MAX_GUIDANCE:g} (1 = the tuned feedback gains, the "
                  "largest the 50 ms regulator lag allows: larger gains oscillate)")


# Which field a refusal names, by the limit hit: the first of these the request changed.
_BLAME: dict[str, tuple[str, ...]] = {
    "range_of_motion": ("{joint}_amplitude_fraction", "hip_amplitude_fraction", "knee_amplitude_fraction"),
    "muscle_capacity": ("period_s", "{joint}_amplitude_fraction", "hip_amplitude_fraction", "knee_amplitude_fraction"),
    "too_fast": ("period_s", "{joint}_amplitude_fraction", "hip_amplitude_fraction", "knee_amplitude_fraction"),
    "controller_saturation": ("base_force_n", "guidance_fraction", "period_s", "{joint}_amplitude_fraction",
                              "hip_amplitude_fraction", "knee_amplitude_fraction"),
    "nominal_run": ("guidance_fraction", "base_force_n", "{joint}_amplitude_fraction", "period_s",
                    "hip_amplitude_fraction", "knee_amplitude_fraction"),
}


def refusal_field(limit: str, joint: str | None, changed: Sequence[str]) -> str | None:
    """The field a feasibility refusal names: the changed field most likely behind the limit."""
    for pattern in _BLAME.get(limit, ()):
        name = pattern.format(joint=joint or "")
        if name in changed:
            return name
    return changed[0] if changed else None


def check_adjustment(
    adjustable: AdjustableTrajectory,
    new: Settings,
    start_s: float,
    model,
    duration_s: float,
    rate_hz: float,
    controller_for: Callable[[Trajectory], Controller],
    seed: int = 0,
    controller_name: str = "session's",
    orthosis_model=None,
) -> AdjustableTrajectory:
    """Check a change that would ramp in from ``start_s`` (run-phase time) as a new session is
    checked (controller.control.feasibility.check_trajectory: range of motion, muscle capacity,
    the controller's force, the nominal simulator with the safety layer) over the rest of the
    run (``duration_s`` is the run's whole length) under the new settings, the ramp included,
    starting from the reference's state at ``start_s``. ``controller_for(trajectory)`` builds the
    session's controller (as set, before any change) on a trajectory; ``model`` carries the
    session's range of motion (a patient's narrower one included); ``orthosis_model``, when that
    range is narrower than the orthosis's, its own: a range-of-motion refusal then says which
    range the change leaves (``beyond``), with that range's limit in the message.

    Returns a copy of ``adjustable`` with the change scheduled; raises AdjustmentRefused (the
    field, the reason; ``adjustable`` unchanged) otherwise."""
    from controller.control.feasibility import check_trajectory

    validate_settings(new, adjustable, controller_name)
    changed = adjustable.settings.changed(new)
    left = duration_s - start_s
    if left <= 0.0:
        raise AdjustmentRefused(None, f"the run ends at {duration_s:g} s of its clock, before a change at "
                                f"{start_s:.3f} s could ramp in", "ended")
    candidate = adjustable.with_change(start_s, new)
    if not changed:
        return candidate
    window = candidate.window(start_s)
    controller = AdjustedController(controller_for(window), candidate, shift_s=start_s)
    report = check_trajectory(window, model, left, rate_hz, controller, seed, transient_s=window.transient_s)
    if not report.ok:
        problem = report.problems[0]
        beyond = None
        if problem.limit == "range_of_motion" and orthosis_model is not None:
            own = check_trajectory(window, orthosis_model, left, rate_hz, transient_s=window.transient_s)
            beyond = "orthosis" if own.problems and own.problems[0].limit == "range_of_motion" else "narrower"
            if beyond == "orthosis":
                problem = own.problems[0]
        field = refusal_field(problem.limit, problem.joint, changed)
        raise AdjustmentRefused(field, f"the orthosis cannot follow the session with this change: "
                                f"{problem.message} (times from the change's start)", problem.limit,
                                problem.joint, beyond)
    return candidate
