"""A session's phases: approach, run, retreat, as one reference on the session's clock.

* **approach**: from where the leg is (the measured angles, at rest) to the trajectory's first
  state, along the minimum-jerk path for those boundary conditions: the quintic that starts at
  rest (zero velocity and acceleration) and ends at the first reference sample's angle, velocity
  and acceleration. At least ``min_s`` long (1 s), longer when the peak speed would exceed
  ``max_speed_rad_s`` or the path would leave the range of motion; a whole number of control
  periods, so that the trajectory's clock starts on a sample.
* **run**: the trajectory, its clock starting when the approach ends.
* **retreat**: from the reference's state at that moment (angle, velocity, acceleration) to rest
  (the hanging posture, where gravity holds the vented leg), a quintic of at most 2 s; then the
  loop vents. Used at the end of a session (when asked) and on a soft stop.

:class:`SessionReference` is a :class:`~controller.control.trajectories.Trajectory` (controllers
that look ahead along the reference, like lag compensation, see the phases too). Without an
approach and a retreat it is the trajectory itself, sample for sample.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from controller.control.trajectories import RefArrays, RefSample, Trajectory, TrajectoryError
from controller.model.facts import HANGING_POSTURE_RAD

PHASES: tuple[str, ...] = ("approach", "run", "retreat")
DEFAULT_APPROACH_MIN_S = 1.0
DEFAULT_APPROACH_SPEED_RAD_S = 0.5
MAX_RETREAT_S = 2.0
DEFAULT_PRELOAD_S = 1.0  # from vented regulators: the pressure ramp before the approach moves (loop.Preload)


class Quintic(NamedTuple):
    """x(t) = sum c_i t^i on [0, duration_s], one joint."""

    c: tuple[float, float, float, float, float, float]
    duration_s: float

    @classmethod
    def between(cls, p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, duration_s: float) -> "Quintic":
        """The minimum-jerk path from (p0, v0, a0) at 0 to (p1, v1, a1) at ``duration_s``."""
        T = float(duration_s)
        if not (math.isfinite(T) and T > 0):
            raise ValueError(f"duration must be positive, got {duration_s}")
        h = p1 - p0
        c3 = (20 * h - (8 * v1 + 12 * v0) * T - (3 * a0 - a1) * T * T) / (2 * T**3)
        c4 = (-30 * h + (14 * v1 + 16 * v0) * T + (3 * a0 - 2 * a1) * T * T) / (2 * T**4)
        c5 = (12 * h - 6 * (v1 + v0) * T + (a1 - a0) * T * T) / (2 * T**5)
        return cls((p0, v0, 0.5 * a0, c3, c4, c5), T)

    def at(self, t_s: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration); held at the end state beyond ``duration_s``."""
        if t_s >= self.duration_s:
            t_s = self.duration_s
        elif t_s < 0.0:
            t_s = 0.0
        c0, c1, c2, c3, c4, c5 = self.c
        t = t_s
        p = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        v = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
        a = 2 * c2 + t * (6 * c3 + t * (12 * c4 + t * 20 * c5))
        return p, v, a

    def extremes(self, n: int = 400) -> tuple[float, float, float]:
        """(min position, max position, max |velocity|) over the path (dense samples)."""
        c0, c1, c2, c3, c4, c5 = self.c
        t = np.linspace(0.0, self.duration_s, n)
        p = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        v = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
        return float(p.min()), float(p.max()), float(np.abs(v).max())


class JointPath(NamedTuple):
    """Both joints' quintics over the same duration, after an optional hold at the start."""

    hip: Quintic
    knee: Quintic
    hold_s: float = 0.0  # at rest at the start state before the quintics begin

    @property
    def duration_s(self) -> float:
        return self.hold_s + self.hip.duration_s

    def sample(self, t_s: float) -> RefSample:
        t = t_s - self.hold_s
        p1, v1, a1 = self.hip.at(t)
        p2, v2, a2 = self.knee.at(t)
        return RefSample(p1, p2, v1, v2, a1, a2)

    @classmethod
    def between(cls, start: RefSample, end: RefSample, duration_s: float, hold_s: float = 0.0) -> "JointPath":
        return cls(Quintic.between(start.hip_rad, start.hip_rad_s, start.hip_rad_s2,
                                   end.hip_rad, end.hip_rad_s, end.hip_rad_s2, duration_s),
                   Quintic.between(start.knee_rad, start.knee_rad_s, start.knee_rad_s2,
                                   end.knee_rad, end.knee_rad_s, end.knee_rad_s2, duration_s), hold_s)

    def leaves(self, rom_rad: Sequence[tuple[float, float]] | None, margin_rad: float = 0.0) -> float:
        """How far [rad] the path goes outside the range of motion (0: it stays inside)."""
        if rom_rad is None:
            return 0.0
        worst = 0.0
        for q, (lo, hi) in zip((self.hip, self.knee), rom_rad):
            qmin, qmax, _ = q.extremes()
            worst = max(worst, (lo - margin_rad) - qmin, qmax - (hi + margin_rad))
        return worst

    def peak_speed_rad_s(self) -> float:
        return max(q.extremes()[2] for q in (self.hip, self.knee))

    def held(self, hold_s: float) -> "JointPath":
        """The same path after ``hold_s`` more at rest at its start (the pre-load)."""
        return self._replace(hold_s=self.hold_s + hold_s)


class StagedPath(NamedTuple):
    """A rest-to-rest move to a staging posture, then a run-up from rest there to the end state."""

    stage: JointPath
    run_up: JointPath

    @property
    def duration_s(self) -> float:
        return self.stage.duration_s + self.run_up.duration_s

    def sample(self, t_s: float) -> RefSample:
        d = self.stage.duration_s
        return self.stage.sample(t_s) if t_s < d else self.run_up.sample(t_s - d)

    def leaves(self, rom_rad, margin_rad: float = 0.0) -> float:
        return max(self.stage.leaves(rom_rad, margin_rad), self.run_up.leaves(rom_rad, margin_rad))

    def peak_speed_rad_s(self) -> float:
        return max(self.stage.peak_speed_rad_s(), self.run_up.peak_speed_rad_s())

    def held(self, hold_s: float) -> "StagedPath":
        return self._replace(stage=self.stage.held(hold_s))


def _whole_periods(duration_s: float, period_s: float) -> float:
    return math.ceil(duration_s / period_s - 1e-9) * period_s


def plan_approach(
    start_rad: Sequence[float],
    first: RefSample,
    period_s: float,
    min_s: float = DEFAULT_APPROACH_MIN_S,
    max_speed_rad_s: float = DEFAULT_APPROACH_SPEED_RAD_S,
    rom_rad: Sequence[tuple[float, float]] | None = None,
    rom_margin_rad: float = 0.0,
) -> JointPath:
    """The approach from ``start_rad`` (at rest) to the reference's first state ``first``.

    The shortest duration >= ``min_s`` (whole control periods) whose path keeps its peak speed
    within ``max_speed_rad_s`` (or the end speed, if that is higher) and stays in the range of
    motion. A fast first state close to a limit (the paper's knee sine starts at 0.4 rad with
    1.26 rad/s, the leg rests at the 0 rad limit) has no such quintic of 1 s or more: the path
    is then a rest-to-rest move to a staging posture a run-up before the first state, and the
    longest run-up quintic (shorter than ``min_s``) from there that stays inside; the whole lasts
    >= ``min_s``. Raises TrajectoryError when no path does.
    """
    if not (math.isfinite(min_s) and min_s >= 1.0):
        raise TrajectoryError(f"an approach lasts at least 1 s, got {min_s}")
    rest = RefSample(float(start_rad[0]), float(start_rad[1]), 0.0, 0.0, 0.0, 0.0)
    distance = max(abs(first.hip_rad - rest.hip_rad), abs(first.knee_rad - rest.knee_rad))
    end_speed = max(abs(first.hip_rad_s), abs(first.knee_rad_s))
    speed_limit = max(max_speed_rad_s, 1.05 * end_speed)
    duration = max(min_s, 1.875 * distance / max_speed_rad_s)  # 1.875: a rest-to-rest quintic's peak
    best: tuple[float, JointPath] | None = None
    while duration <= 60.0:
        path = JointPath.between(rest, first, _whole_periods(duration, period_s))
        out = path.leaves(rom_rad, rom_margin_rad)
        if out <= 0.0 and path.peak_speed_rad_s() <= speed_limit:
            return path
        if best is None or out < best[0]:
            best = (out, path)
        duration *= 1.1
    # A fast first state near a limit: stage at rest a run-up's length before it (inside the
    # range of motion), then run up to it in less than min_s; the whole lasts >= min_s.
    lims = rom_rad or ((-math.inf, math.inf),) * 2
    for frac in np.arange(0.95, 0.05, -0.05):
        t2 = _whole_periods(frac * min_s, period_s)
        stage_q = []
        for p1, v1, (lo, hi) in ((first.hip_rad, first.hip_rad_s, lims[0]), (first.knee_rad, first.knee_rad_s, lims[1])):
            stage_q.append(min(max(p1 - 0.5 * v1 * t2, lo), hi))
        staged = RefSample(stage_q[0], stage_q[1], 0.0, 0.0, 0.0, 0.0)
        move = max(abs(staged.hip_rad - rest.hip_rad), abs(staged.knee_rad - rest.knee_rad))
        t1 = _whole_periods(max(min_s - t2, 1.875 * move / max_speed_rad_s, 2 * period_s), period_s)
        path = StagedPath(JointPath.between(rest, staged, t1), JointPath.between(staged, first, t2))
        if path.leaves(rom_rad, rom_margin_rad) <= 0.0 and path.peak_speed_rad_s() <= speed_limit:
            return path
    raise TrajectoryError(
        f"no approach from hip {rest.hip_rad:.3f}, knee {rest.knee_rad:.3f} rad to the trajectory's first state "
        f"(hip {first.hip_rad:.3f}, knee {first.knee_rad:.3f} rad, speed {end_speed:.2f} rad/s) stays within "
        f"{speed_limit:.2f} rad/s and the range of motion")


def plan_retreat(
    state: RefSample,
    period_s: float,
    max_s: float = MAX_RETREAT_S,
    rest_rad: Sequence[float] = HANGING_POSTURE_RAD,
    rom_rad: Sequence[tuple[float, float]] | None = None,
    rom_margin_rad: float = 0.0,
) -> JointPath:
    """The retreat from a reference ``state`` to rest at ``rest_rad``, within ``max_s``.

    The longest (gentlest) duration from ``max_s`` down to a quarter of it, in whole control
    periods, whose path stays in the range of motion; if none does, the one that leaves it least.
    """
    rest = RefSample(float(rest_rad[0]), float(rest_rad[1]), 0.0, 0.0, 0.0, 0.0)
    best: tuple[float, JointPath] | None = None
    n_max = max(1, int(math.floor(max_s / period_s + 1e-9)))
    for frac in (1.0, 0.875, 0.75, 0.625, 0.5, 0.375, 0.25):
        n = max(1, int(round(n_max * frac)))
        path = JointPath.between(state, rest, n * period_s)
        out = path.leaves(rom_rad, rom_margin_rad)
        if out <= 0.0:
            return path
        if best is None or out < best[0]:
            best = (out, path)
    return best[1]


class SessionReference(Trajectory):
    """The trajectory on the session's clock, with an approach before it and a retreat after.

    ``sample(t)`` for session time t: the approach for t < approach_s, then the trajectory at
    t - approach_s, or the retreat once :meth:`begin_retreat` was called for a time <= t.
    """

    kind = "session"

    def __init__(self, trajectory: Trajectory, approach: JointPath | StagedPath | None = None) -> None:
        self.trajectory = trajectory
        self.approach = approach
        self.approach_s = approach.duration_s if approach is not None else 0.0
        self.retreat: JointPath | None = None
        self.retreat_start_s = math.inf

    @property
    def period_s(self) -> float:
        return self.trajectory.period_s

    def begin_retreat(self, time_s: float, period_s: float, max_s: float = MAX_RETREAT_S,
                      rom_rad: Sequence[tuple[float, float]] | None = None, rom_margin_rad: float = 0.0,
                      rest_rad: Sequence[float] = HANGING_POSTURE_RAD) -> JointPath:
        """From the reference's state at ``time_s`` to rest; later samples follow the retreat."""
        state = self.sample(time_s)
        self.retreat = plan_retreat(state, period_s, max_s, rest_rad, rom_rad, rom_margin_rad)
        self.retreat_start_s = time_s
        return self.retreat

    def phase_at(self, t_s: float) -> str:
        if t_s >= self.retreat_start_s:
            return "retreat"
        if t_s < self.approach_s:
            return "approach"
        return "run"

    def sample(self, t_s: float) -> RefSample:
        if t_s >= self.retreat_start_s:
            return self.retreat.sample(t_s - self.retreat_start_s)
        if self.approach is not None:
            if t_s < self.approach_s:
                return self.approach.sample(t_s)
            return self.trajectory.sample(t_s - self.approach_s)
        return self.trajectory.sample(t_s)

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        rows = np.array([self.sample(float(x)) for x in t.ravel()]).reshape(-1, 6)
        return RefArrays(t, *(rows[:, i] for i in range(6)))

    def describe(self) -> dict:
        return self.trajectory.describe()
