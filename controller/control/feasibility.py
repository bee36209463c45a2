"""Before a run: can the orthosis follow this trajectory at all?

Checks along the reference, sampled at the control rate over the session (over one period when
the session is longer: the reference repeats):

* **Range of motion**: every reference angle inside the software limits.
* **Muscle capacity**: at every sample, the computed torque (inverse dynamics plus the nominal
  joint damping) must lie in the set of torques the six muscles can produce at that posture,
  each muscle anywhere between the least and the greatest force it can pull at its contraction
  within the pressure range. That set is a zonotope (sum of the six segments r_i [F_min, F_max]),
  a convex polygon in the torque plane; membership is exact with its edge normals.

* **The chosen controller** (when given): a dry run along the reference, as if the leg followed
  it exactly, must never ask a muscle for more force than it can pull at the pressure limit. The
  paper's controller, which loads only the mono-articular pairs, runs out of force before the
  polygon above does.

A failure names the joint (or muscle), the time and the limit. :func:`scale_to_fit` shrinks the
motion about its mean (the largest feasible factor, by bisection) when the user asked for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller.model.orthosis import OrthosisModel
from controller.model.pam import PressureFlag
from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES
from controller.control.trajectories import RefArrays, RefSample, Trajectory, TrajectoryError


@dataclass
class Infeasibility:
    joint: str | None
    time_s: float
    limit: str  # "range_of_motion" | "muscle_capacity" | "controller_saturation"
    message: str


@dataclass
class FeasibilityReport:
    problems: list[Infeasibility] = field(default_factory=list)
    samples: int = 0
    worst_capacity_margin: float = math.inf  # > 0 inside; fraction of the polygon's half-width

    @property
    def ok(self) -> bool:
        return not self.problems

    def first_message(self) -> str:
        return self.problems[0].message if self.problems else "feasible"


def _check_times(trajectory: Trajectory, duration_s: float, rate_hz: float) -> np.ndarray:
    """The control instants to check: the session, or one period of it (the reference repeats)."""
    span = min(duration_s, trajectory.period_s)
    return np.arange(int(math.floor(span * rate_hz)) + 1) / rate_hz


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


def check_trajectory(
    trajectory: Trajectory,
    model: OrthosisModel,
    duration_s: float,
    rate_hz: float,
    controller=None,
) -> FeasibilityReport:
    t = _check_times(trajectory, duration_s, rate_hz)
    ref = trajectory.sample_array(t)
    report = FeasibilityReport(samples=len(t))
    values = (ref.hip_rad, ref.knee_rad)
    for j, (name, (lo, hi)) in enumerate(zip(JOINT_NAMES, model.params.joints.rom_rad)):
        q = values[j]
        if not np.all(np.isfinite(q)):
            i = int(np.argmax(~np.isfinite(q)))
            report.problems.append(Infeasibility(name, float(t[i]), "range_of_motion",
                                                 f"{name} reference is not a number at t = {t[i]:.3f} s"))
            continue
        # A hair of tolerance for references that touch a limit exactly (the paper's knee sine).
        bad = (q < lo - 1e-9) | (q > hi + 1e-9)
        if np.any(bad):
            i = int(np.argmax(bad))
            side, limit = ("below", lo) if q[i] < lo else ("above", hi)
            worst = float(q.min()) if side == "below" else float(q.max())
            report.problems.append(Infeasibility(
                name, float(t[i]), "range_of_motion",
                f"{name} reference {q[i]:.3f} rad at t = {t[i]:.3f} s is {side} the range-of-motion limit "
                f"{limit:.3f} rad (reaches {worst:.3f} rad)"))
    if report.problems:
        return report
    margin, joint = torque_capacity_margin(model, ref)
    report.worst_capacity_margin = float(margin.min())
    bad = margin < 0.0
    if np.any(bad):
        idx = np.nonzero(bad)[0]
        for i in idx[:1]:
            name = JOINT_NAMES[int(joint[i])]
            id_ = model.dynamics.inverse(*(float(v[i]) for v in ref[1:]))
            report.problems.append(Infeasibility(
                name, float(t[i]), "muscle_capacity",
                f"{name}: the muscles cannot produce the torque the reference needs at t = {t[i]:.3f} s "
                f"(hip {id_[0]:.1f} N m, knee {id_[1]:.1f} N m at hip {ref.hip_rad[i]:.3f} rad, "
                f"knee {ref.knee_rad[i]:.3f} rad; {len(idx)} of {len(t)} samples out of reach)"))
    if report.problems or controller is None:
        return report
    _dry_run(trajectory, controller, t, report)
    return report


def _dry_run(trajectory: Trajectory, controller, t: np.ndarray, report: FeasibilityReport) -> None:
    from controller.interface.device import Measurement

    above = int(PressureFlag.ABOVE_REACH)
    controller.reset()
    count, first = 0, None
    for time_s in t.tolist():
        ref = trajectory.sample(time_s)
        out = controller.step(ref, Measurement(time_s, ref.hip_rad, ref.knee_rad))
        bad = [i for i, f in enumerate(out.flags) if f & above]
        if bad:
            count += 1
            if first is None:
                first = (time_s, bad[0], out.force_n[bad[0]])
    controller.reset()
    if first is not None:
        time_s, i, force = first
        name = getattr(controller, "name", "the")
        report.problems.append(Infeasibility(
            MUSCLE_NAMES[i], time_s, "controller_saturation",
            f"the {name} controller would need {force:.0f} N from {MUSCLE_NAMES[i]} at t = {time_s:.3f} s, more than it "
            f"can pull at the pressure limit ({count} of {len(t)} samples out of reach)"))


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
                 controller=None) -> tuple[Trajectory, FeasibilityReport]:
    """The trajectory itself if feasible, else the largest feasible shrink about its mean posture."""
    report = check_trajectory(trajectory, model, duration_s, rate_hz, controller)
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
        return check_trajectory(ScaledTrajectory(trajectory, factor, centre), model, duration_s, rate_hz,
                                controller).ok

    if not feasible(0.0):
        raise TrajectoryError("cannot scale to fit: even holding the mean posture is beyond the muscles")
    for _ in range(12):  # 1/4096 of the amplitude
        mid = 0.5 * (lo_s + hi_s)
        if feasible(mid):
            lo_s = mid
        else:
            hi_s = mid
    scaled = ScaledTrajectory(trajectory, lo_s, centre)
    return scaled, check_trajectory(scaled, model, duration_s, rate_hz, controller)
