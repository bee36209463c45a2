"""Reference trajectories: sine, shaped square and recorded walk, with exact derivatives.

Every trajectory gives, for a time, the reference posture (hip_rad = th1, knee_rad = th2, the
orthosis convention of docs/conventions.md) and its first and second time derivatives: the
computed-torque controllers differentiate nothing themselves.

``sample(t_s)`` is plain Python (the control loop calls it once per period);
``sample_array(t_s)`` is the vectorized form (feasibility checks, figures, batch runs).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from controller.model.facts import MAX_SIGNAL_FREQUENCY_HZ, MIN_FREQUENCY_HZ, MIN_TRANSITION_S, PAPER_SINE_RAD


class TrajectoryError(ValueError):
    """A trajectory that cannot be built or run; the message says what and where."""


class RefSample(NamedTuple):
    """One reference sample: posture [rad], velocity [rad/s], acceleration [rad/s^2]."""

    hip_rad: float
    knee_rad: float
    hip_rad_s: float
    knee_rad_s: float
    hip_rad_s2: float
    knee_rad_s2: float


class RefArrays(NamedTuple):
    """Reference samples at many times: arrays of shape (N,)."""

    time_s: np.ndarray
    hip_rad: np.ndarray
    knee_rad: np.ndarray
    hip_rad_s: np.ndarray
    knee_rad_s: np.ndarray
    hip_rad_s2: np.ndarray
    knee_rad_s2: np.ndarray


class DerivativeBounds(NamedTuple):
    """Upper bounds, over all time, of a reference's derivatives (hip, knee).

    Exact bounds from the trajectory's closed form (not estimates from samples): the
    feasibility check uses them to say what the reference can do between two samples.
    """

    velocity_rad_s: tuple[float, float]
    acceleration_rad_s2: tuple[float, float]
    jerk_rad_s3: tuple[float, float]

    def scaled(self, factor: float) -> "DerivativeBounds":
        f = abs(float(factor))
        return DerivativeBounds(*(tuple(f * v for v in pair) for pair in self))


class Trajectory(ABC):
    """A reference for both joints. Periodic ones repeat forever with ``period_s``."""

    kind: str = "trajectory"

    def derivative_bounds(self) -> DerivativeBounds | None:
        """Bounds of |dq/dt|, |d2q/dt2|, |d3q/dt3| over all time; None when not known."""
        return None

    @property
    @abstractmethod
    def period_s(self) -> float:
        """Period of the repeating pattern [s]."""

    @abstractmethod
    def sample(self, t_s: float) -> RefSample:
        """Reference at one time (plain floats)."""

    @abstractmethod
    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        """Reference at many times (vectorized)."""

    @abstractmethod
    def describe(self) -> dict:
        """The trajectory and its parameters, JSON-ready (for meta.json)."""


def _check_positive(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise TrajectoryError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def _check_range(name: str, value: float, low: float, high: float, unit: str) -> float:
    """A positive finite number within [low, high] (the physical domain of a cycle's numbers)."""
    value = _check_positive(name, value)
    if not low <= value <= high:
        raise TrajectoryError(f"{name} must be between {low:g} and {high:g} {unit}, got {value:g}")
    return value


def _check_finite(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value)):
        raise TrajectoryError(f"{name} must be a finite number, got {value!r}")
    return float(value)


class _PeriodicAboutMean(Trajectory):
    """Both joints oscillating about a mean posture at one frequency (the paper's tests).

    Defaults are the paper's section 5: hip 1.57 +- 0.4 rad, knee 0.4 +- 0.4 rad.
    """

    def __init__(self, frequency_hz: float, hip_mean_rad: float, hip_amplitude_rad: float,
                 knee_mean_rad: float, knee_amplitude_rad: float) -> None:
        self.frequency_hz = _check_range("frequency_hz", frequency_hz, MIN_FREQUENCY_HZ, MAX_SIGNAL_FREQUENCY_HZ, "Hz")
        self.hip_mean_rad = _check_finite("hip_mean_rad", hip_mean_rad)
        self.knee_mean_rad = _check_finite("knee_mean_rad", knee_mean_rad)
        self.hip_amplitude_rad = _check_finite("hip_amplitude_rad", hip_amplitude_rad)
        self.knee_amplitude_rad = _check_finite("knee_amplitude_rad", knee_amplitude_rad)
        if self.hip_amplitude_rad < 0 or self.knee_amplitude_rad < 0:
            raise TrajectoryError("amplitudes must not be negative")

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "frequency_hz": self.frequency_hz,
            "hip_mean_rad": self.hip_mean_rad,
            "hip_amplitude_rad": self.hip_amplitude_rad,
            "knee_mean_rad": self.knee_mean_rad,
            "knee_amplitude_rad": self.knee_amplitude_rad,
        }


class SineTrajectory(_PeriodicAboutMean):
    """q_j(t) = mean_j + amplitude_j sin(2 pi f t + phase_j), exact derivatives."""

    kind = "sine"

    def __init__(
        self,
        frequency_hz: float,
        hip_mean_rad: float = PAPER_SINE_RAD["hip_mean_rad"],
        hip_amplitude_rad: float = PAPER_SINE_RAD["hip_amplitude_rad"],
        knee_mean_rad: float = PAPER_SINE_RAD["knee_mean_rad"],
        knee_amplitude_rad: float = PAPER_SINE_RAD["knee_amplitude_rad"],
        hip_phase_rad: float = 0.0,
        knee_phase_rad: float = 0.0,
    ) -> None:
        super().__init__(frequency_hz, hip_mean_rad, hip_amplitude_rad, knee_mean_rad, knee_amplitude_rad)
        self.hip_phase_rad = _check_finite("hip_phase_rad", hip_phase_rad)
        self.knee_phase_rad = _check_finite("knee_phase_rad", knee_phase_rad)
        self._w = 2.0 * math.pi * self.frequency_hz

    def sample(self, t_s: float) -> RefSample:
        w = self._w
        a1, a2 = self.hip_amplitude_rad, self.knee_amplitude_rad
        x1, x2 = w * t_s + self.hip_phase_rad, w * t_s + self.knee_phase_rad
        s1, c1, s2, c2 = math.sin(x1), math.cos(x1), math.sin(x2), math.cos(x2)
        return RefSample(
            self.hip_mean_rad + a1 * s1,
            self.knee_mean_rad + a2 * s2,
            a1 * w * c1,
            a2 * w * c2,
            -a1 * w * w * s1,
            -a2 * w * w * s2,
        )

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        w = self._w
        x1, x2 = w * t + self.hip_phase_rad, w * t + self.knee_phase_rad
        a1, a2 = self.hip_amplitude_rad, self.knee_amplitude_rad
        return RefArrays(
            t,
            self.hip_mean_rad + a1 * np.sin(x1),
            self.knee_mean_rad + a2 * np.sin(x2),
            a1 * w * np.cos(x1),
            a2 * w * np.cos(x2),
            -a1 * w * w * np.sin(x1),
            -a2 * w * w * np.sin(x2),
        )

    def derivative_bounds(self) -> DerivativeBounds:
        w, a = self._w, (self.hip_amplitude_rad, self.knee_amplitude_rad)
        return DerivativeBounds(tuple(x * w for x in a), tuple(x * w ** 2 for x in a), tuple(x * w ** 3 for x in a))

    def describe(self) -> dict:
        return {**super().describe(), "hip_phase_rad": self.hip_phase_rad, "knee_phase_rad": self.knee_phase_rad}


# Peaks of the minimum-jerk step's derivatives on [0, 1]: ds = 30 t^2 (1 - t)^2 is largest at
# t = 1/2 (15/8); dds = 60 t (1 - t)(1 - 2 t) at t = 1/2 -+ 1/(2 sqrt 3) (10/sqrt 3); the third,
# 60 (1 - 6 t + 6 t^2), at t = 0 and 1 (60).
MIN_JERK_PEAKS = (15.0 / 8.0, 10.0 / math.sqrt(3.0), 60.0)


def _min_jerk(tau):
    """Minimum-jerk step s(tau) on [0, 1] and its derivatives ds/dtau, d2s/dtau2."""
    t2 = tau * tau
    s = t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2)
    ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2)
    dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2)
    return s, ds, dds


class SquareTrajectory(_PeriodicAboutMean):
    """Square wave between mean - amplitude and mean + amplitude with shaped transitions.

    Each half period starts with a minimum-jerk transition (the quintic 10 s^3 - 15 s^4 + 6 s^5)
    of ``transition_s`` seconds: position, velocity and acceleration are continuous and the
    acceleration is bounded by 5.77 * (2 amplitude) / transition_s^2. An ideal square wave has
    unbounded acceleration, which no computed-torque controller can feed forward. The cycle
    starts at the low level: [0, T/2) rises then holds high, [T/2, T) falls then holds low.
    """

    kind = "square"

    def __init__(
        self,
        frequency_hz: float,
        hip_mean_rad: float = PAPER_SINE_RAD["hip_mean_rad"],
        hip_amplitude_rad: float = PAPER_SINE_RAD["hip_amplitude_rad"],
        knee_mean_rad: float = PAPER_SINE_RAD["knee_mean_rad"],
        knee_amplitude_rad: float = PAPER_SINE_RAD["knee_amplitude_rad"],
        transition_s: float = 0.5,
    ) -> None:
        super().__init__(frequency_hz, hip_mean_rad, hip_amplitude_rad, knee_mean_rad, knee_amplitude_rad)
        self.transition_s = _check_positive("transition_s", transition_s)
        if self.transition_s < MIN_TRANSITION_S:
            raise TrajectoryError(f"transition_s must be at least {MIN_TRANSITION_S:g} s, got {self.transition_s:g}")
        if self.transition_s > 0.5 / self.frequency_hz:
            raise TrajectoryError(
                f"transition_s = {self.transition_s} s does not fit in half a period "
                f"({0.5 / self.frequency_hz:.3f} s at {self.frequency_hz} Hz)"
            )

    def _level(self, t_s):
        """Normalized level in [-1, 1] and its first and second time derivatives."""
        period = 1.0 / self.frequency_hz
        half = 0.5 * period
        tt = self.transition_s
        phase = t_s % period
        rising = phase < half
        local = phase if rising else phase - half
        if local >= tt:
            return (1.0 if rising else -1.0), 0.0, 0.0
        s, ds, dds = _min_jerk(local / tt)
        sign = 1.0 if rising else -1.0
        return sign * (2.0 * s - 1.0), sign * 2.0 * ds / tt, sign * 2.0 * dds / (tt * tt)

    def sample(self, t_s: float) -> RefSample:
        v, dv, ddv = self._level(t_s)
        a1, a2 = self.hip_amplitude_rad, self.knee_amplitude_rad
        return RefSample(
            self.hip_mean_rad + a1 * v, self.knee_mean_rad + a2 * v, a1 * dv, a2 * dv, a1 * ddv, a2 * ddv
        )

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        period = 1.0 / self.frequency_hz
        half = 0.5 * period
        tt = self.transition_s
        phase = np.mod(t, period)
        rising = phase < half
        local = np.where(rising, phase, phase - half)
        sign = np.where(rising, 1.0, -1.0)
        s, ds, dds = _min_jerk(np.clip(local / tt, 0.0, 1.0))
        moving = local < tt
        v = sign * (2.0 * s - 1.0)
        dv = np.where(moving, sign * 2.0 * ds / tt, 0.0)
        ddv = np.where(moving, sign * 2.0 * dds / (tt * tt), 0.0)
        a1, a2 = self.hip_amplitude_rad, self.knee_amplitude_rad
        return RefArrays(
            t,
            self.hip_mean_rad + a1 * v,
            self.knee_mean_rad + a2 * v,
            a1 * dv,
            a2 * dv,
            a1 * ddv,
            a2 * ddv,
        )

    def derivative_bounds(self) -> DerivativeBounds:
        # q = mean + amplitude (2 s(tau) - 1), tau = local time / transition_s.
        tt = self.transition_s
        steps = (2.0 * self.hip_amplitude_rad, 2.0 * self.knee_amplitude_rad)
        v, a, j = MIN_JERK_PEAKS
        return DerivativeBounds(tuple(x * v / tt for x in steps), tuple(x * a / tt ** 2 for x in steps),
                                tuple(x * j / tt ** 3 for x in steps))

    def transition_times_s(self, duration_s: float) -> np.ndarray:
        """Start times of the transitions within [0, duration_s)."""
        half = 0.5 / self.frequency_hz
        return np.arange(0.0, duration_s, half)

    def describe(self) -> dict:
        return {**super().describe(), "transition_s": self.transition_s, "transition_shape": "minimum_jerk_quintic"}
