"""Before a run: trajectories beyond the range of motion or the muscles are refused, and say why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.control.controllers import make_controller
from controller.control.feasibility import ScaledTrajectory, check_trajectory, scale_to_fit, torque_capacity_margin
from controller.model.orthosis import OrthosisModel
from controller.control.trajectories import RefArrays, SineTrajectory, SquareTrajectory

RATE_HZ = 200.0


@pytest.fixture(scope="module")
def model(params):
    return OrthosisModel.from_params(params)


@pytest.mark.parametrize("f", [0.05, 0.1, 0.5, 1.0])
def test_the_papers_sines_are_feasible(model, f):
    traj = SineTrajectory(f)
    for name in ("paper", "allocation", "feedback"):
        report = check_trajectory(traj, model, 2 / f, RATE_HZ, make_controller(name, model, traj))
        assert report.ok, report.first_message()


def test_leaving_the_range_of_motion_is_refused_naming_joint_time_and_limit(model):
    report = check_trajectory(SineTrajectory(0.5, hip_amplitude_rad=0.7), model, 4.0, RATE_HZ)
    assert not report.ok
    p = report.problems[0]
    assert p.joint == "hip" and p.limit == "range_of_motion"
    # First sample above pi/2 + 0.6: 1.57 + 0.7 sin(pi t) > 2.1708 from t = asin(0.6008/0.7)/pi.
    assert p.time_s == pytest.approx(math.asin((math.pi / 2 + 0.6 - 1.57) / 0.7) / math.pi, abs=1 / RATE_HZ)
    assert "hip" in p.message and "2.171" in p.message and "t = " in p.message


def test_a_knee_reference_below_zero_is_refused(model):
    report = check_trajectory(SineTrajectory(0.5, knee_mean_rad=0.3), model, 4.0, RATE_HZ)
    assert not report.ok and report.problems[0].joint == "knee"


def test_capacity_polygon_agrees_with_a_linear_program(model):
    """Membership in the zonotope of reachable torques vs an LP feasibility problem (scipy)."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(11)
    n = 300
    q1 = rng.uniform(1.07, 2.07, n)
    q2 = rng.uniform(0.0, 1.2, n)
    qd1, qd2 = rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    qdd1, qdd2 = rng.uniform(-400, 400, n), rng.uniform(-600, 600, n)
    ref = RefArrays(np.zeros(n), q1, q2, qd1, qd2, qdd1, qdd2)
    margin, _ = torque_capacity_margin(model, ref)
    geo = model.geometry.evaluate(q1, q2)
    lo, hi = model.pam.force_bounds_array(geo.contraction)
    id1, id2 = model.dynamics.inverse(q1, q2, qd1, qd2, qdd1, qdd2)
    b1, b2 = model.damping_nms_per_rad
    agree = 0
    for i in range(n):
        if abs(margin[i]) < 1e-6:
            continue
        a = np.array([geo.moment_arm_hip_m[i], geo.moment_arm_knee_m[i]])
        tau = np.array([id1[i] + b1 * qd1[i], id2[i] + b2 * qd2[i]])
        res = linprog(np.zeros(6), A_eq=a, b_eq=tau, bounds=list(zip(lo[i], hi[i])), method="highs")
        assert (res.status == 0) == (margin[i] > 0), i
        agree += 1
    assert agree > 250
    assert np.any(margin > 0) and np.any(margin < 0)  # both sides were exercised


def test_the_paper_controller_refuses_what_only_the_allocation_can_do(model):
    # A stiff co-contraction: the paper's agonist at C/l + 250 N exceeds what some PAM can pull.
    traj = SineTrajectory(0.5)
    paper = check_trajectory(traj, model, 4.0, RATE_HZ, make_controller("paper", model, traj, base_force_n=250.0))
    alloc = check_trajectory(traj, model, 4.0, RATE_HZ, make_controller("allocation", model, traj, base_force_n=250.0))
    assert not paper.ok and paper.problems[0].limit == "controller_saturation"
    assert "paper" in paper.problems[0].message and " N from " in paper.problems[0].message
    assert alloc.ok, alloc.first_message()


def test_scale_to_fit_finds_the_largest_feasible_shrink(model):
    traj = SineTrajectory(0.5, hip_amplitude_rad=0.9)
    scaled, report = scale_to_fit(traj, model, 4.0, RATE_HZ)
    assert report.ok and isinstance(scaled, ScaledTrajectory)
    # The hip excursion is limited by the range of motion: 0.6 rad about the mean 1.57 (+0.0008).
    assert scaled.factor * 0.9 == pytest.approx(0.6 + (math.pi / 2 - 1.57), abs=2e-3)
    bigger = ScaledTrajectory(traj, scaled.factor * 1.01, scaled.centre_rad)
    assert not check_trajectory(bigger, model, 4.0, RATE_HZ).ok
    # Scaling keeps the derivatives consistent.
    a, b = scaled.sample(0.3), traj.sample(0.3)
    assert a.hip_rad_s == pytest.approx(scaled.factor * b.hip_rad_s)


def test_only_one_period_needs_checking(model):
    # A long session of a periodic reference checks one period (the rest repeats it).
    report = check_trajectory(SquareTrajectory(0.5), model, 3600.0, RATE_HZ)
    assert report.ok and report.samples == int(2.0 * RATE_HZ) + 1
