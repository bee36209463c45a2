"""Before a run: trajectories beyond the range of motion or the muscles are refused, and say why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.control import feasibility
from controller.control.controllers import make_controller
from controller.control.feasibility import (
    ROM_BETWEEN_SAMPLES_RAD,
    ScaledTrajectory,
    check_step_s,
    check_trajectory,
    scale_to_fit,
    torque_capacity_margin,
)
from controller.control.recorded import RecordedTrajectory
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


@pytest.mark.parametrize("traj", [SquareTrajectory(0.5), RecordedTrajectory.default(period_s=2.0)],
                         ids=["square 0.5 Hz", "walk 2 s"])
@pytest.mark.parametrize("name", ["paper", "allocation", "feedback"])
def test_the_papers_square_and_walk_are_feasible(model, traj, name):
    for lag in (False, True):
        report = check_trajectory(traj, model, 10.0, RATE_HZ, make_controller(name, model, traj, lag_compensation=lag))
        assert report.ok, report.first_message()
        assert report.dry_run_s > traj.period_s  # the nominal simulator ran more than a period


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


def test_only_one_period_needs_checking(model, params):
    # A long session of a periodic reference checks one period (the rest repeats it), on a grid
    # at least as fine as the plant's steps.
    report = check_trajectory(SquareTrajectory(0.5), model, 3600.0, RATE_HZ)
    assert report.ok and report.step_s <= 1.0 / params.simulator.plant_rate_hz + 1e-12
    assert report.samples == round(2.0 / report.step_s) + 1


# ------------------------------------------------------------------ between the samples
# The examples: accepted by a check at the control instants, stopped mid-run.

@pytest.mark.parametrize("name", ["paper", "allocation", "feedback"])
@pytest.mark.parametrize("traj", [SquareTrajectory(0.5, transition_s=0.001), SineTrajectory(100.0)],
                         ids=["square, 1 ms transition", "sine 100 Hz"])
def test_too_fast_references_are_refused_for_their_torque(model, name, traj):
    report = check_trajectory(traj, model, 4.0, RATE_HZ, make_controller(name, model, traj))
    assert not report.ok
    p = report.problems[0]
    assert p.limit == "muscle_capacity" and p.joint in ("hip", "knee") and "t = " in p.message


@pytest.mark.parametrize("name, limit, where", [("paper", "controller_saturation", "hip_flexor"),
                                                ("allocation", "nominal_run", None),
                                                ("feedback", "nominal_run", None)])
def test_a_3_hz_sine_is_refused_before_the_run(model, name, limit, where):
    traj = SineTrajectory(3.0)
    report = check_trajectory(traj, model, 4.0, RATE_HZ, make_controller(name, model, traj))
    assert not report.ok
    p = report.problems[0]
    assert p.limit == limit and p.joint == where
    if limit == "nominal_run":
        # Where (joint, time) and why (the angle and the limit), in rad and in degrees.
        assert "outside the range of motion" in p.message and " deg)" in p.message and "t = " in p.message
        assert 0.0 < p.time_s < 1.0 / 3.0  # within the first cycle


def test_a_limit_crossed_only_between_control_instants_is_refused(model):
    # Knee 0.4 + 0.40015 sin(2 pi 2 t + phase): it dips 0.15 mrad below the 0 rad limit at the
    # trough, placed half-way between two 200 Hz control instants. 2.5 ms either side the sine
    # has risen by 0.4 (1 - cos(4 pi 0.0025)) = 0.2 mrad: every control instant is inside.
    f, amp = 2.0, 0.40015
    trough_s = 0.3 + 0.5 / RATE_HZ
    phase = 1.5 * math.pi - 2 * math.pi * f * trough_s
    traj = SineTrajectory(f, knee_amplitude_rad=amp, knee_phase_rad=phase)
    at_instants = traj.sample_array(np.arange(0, 2 * RATE_HZ + 1) / RATE_HZ).knee_rad
    assert at_instants.min() > 0.0
    report = check_trajectory(traj, model, 2.0, RATE_HZ)
    assert not report.ok and report.problems[0].joint == "knee" and report.problems[0].limit == "range_of_motion"
    # The first sample below the limit is within the dip around the trough (+-1.6 ms).
    assert report.problems[0].time_s == pytest.approx(trough_s, abs=0.002)


@settings(max_examples=60, deadline=None)
@given(f=st.floats(0.05, 2.0), amp=st.floats(0.0, 0.8), mean=st.floats(0.0, 1.25), phase=st.floats(0, 2 * math.pi))
def test_the_range_of_motion_verdict_is_the_exact_extreme(model, f, amp, mean, phase):
    """Between samples too: the knee sine's true extremes are mean -+ amplitude (its period is
    checked whole); the verdict may differ from them only within the documented 0.1 mrad."""
    traj = SineTrajectory(f, hip_amplitude_rad=0.1, knee_mean_rad=mean, knee_amplitude_rad=amp, knee_phase_rad=phase)
    report = check_trajectory(traj, model, 1.0 / f, RATE_HZ)
    rom_bad = [p for p in report.problems if p.limit == "range_of_motion"]
    excess = max(0.0 - (mean - amp), (mean + amp) - 1.25)
    if excess > ROM_BETWEEN_SAMPLES_RAD:
        assert rom_bad, f"reaches {excess:.2e} rad beyond a limit"
    elif excess <= 0.0:
        assert not rom_bad, rom_bad[0].message


def test_a_transition_between_control_instants_is_checked_for_its_torque(model):
    # A 4 ms transition at t = 0 lies between the 200 Hz instants 0 and 5 ms, where the reference
    # is at rest (the minimum-jerk step starts and ends with zero acceleration): a check at the
    # instants saw nothing. Its acceleration peaks at 5.77 * 0.8 / 0.004^2 = 2.9e5 rad/s^2.
    traj = SquareTrajectory(0.5, transition_s=0.004)
    instants = traj.sample_array(np.arange(0, 2 * RATE_HZ + 1) / RATE_HZ)
    assert np.all(torque_capacity_margin(model, instants)[0] > 0.0)
    report = check_trajectory(traj, model, 4.0, RATE_HZ)
    assert not report.ok and report.problems[0].limit == "muscle_capacity"
    assert 0.0 < report.problems[0].time_s < 0.004


def test_the_grid_bounds_what_the_reference_does_between_samples(model, params):
    """A h^2 / 8 <= 0.1 mrad and the acceleration resolved: from the exact derivative bounds."""
    for traj in (SineTrajectory(1.0), SquareTrajectory(0.5, transition_s=0.05), RecordedTrajectory.default(1.1)):
        h = check_step_s(traj, params.simulator.plant_rate_hz, RATE_HZ)
        b = traj.derivative_bounds()
        assert h <= 1.0 / params.simulator.plant_rate_hz
        assert max(b.acceleration_rad_s2) * h * h / 8 <= ROM_BETWEEN_SAMPLES_RAD * (1 + 1e-9)
        # The bounds hold: a dense sampling never exceeds them.
        r = traj.sample_array(np.linspace(0, traj.period_s, 20001))
        assert np.abs(r.hip_rad_s2).max() <= b.acceleration_rad_s2[0] * (1 + 1e-9)
        assert np.abs(r.knee_rad_s2).max() <= b.acceleration_rad_s2[1] * (1 + 1e-9)
        assert np.abs(r.knee_rad_s).max() <= b.velocity_rad_s[1] * (1 + 1e-9)


# ------------------------------------------------------------------ the nominal simulator

def test_the_dry_run_is_the_session_on_the_nominal_rig(model, tmp_path, monkeypatch):
    """Cross-check against the runtime: run the 3 Hz allocation session with the check's dry
    run switched off; it is stopped exactly when and why the dry run said it would be."""
    from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

    traj = SineTrajectory(3.0)
    report = check_trajectory(traj, model, 4.0, RATE_HZ, make_controller("allocation", model, traj), seed=5)
    assert report.problems[0].limit == "nominal_run"
    monkeypatch.setattr(feasibility, "nominal_dry_run", lambda *a, **k: None)
    cfg = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=3.0), controller="allocation",
                        duration_s=4.0, seed=5, name="unchecked")
    result = run_session(cfg, tmp_path)
    assert result.loop.ended == "aborted"
    assert result.loop.duration_s == pytest.approx(report.problems[0].time_s)
    assert result.loop.reason.split(" outside")[0] in report.problems[0].message


def test_a_long_session_near_the_stop_tolerance_is_refused_with_the_chance_of_a_stop(model):
    # The feedback controller overshoots the knee's 0 rad limit at each square step by ~25 mrad
    # (tolerance 30 mrad, noise 2 mrad). Ten seconds are simulated whole and pass; an hour is
    # not, and the noise bound over the rest is far above 0.1 %.
    traj = SquareTrajectory(0.5)
    short = check_trajectory(traj, model, 10.0, RATE_HZ, make_controller("feedback", model, traj))
    assert short.ok and short.dry_run_s == pytest.approx(10.0) and short.stop_probability == 0.0
    assert 0.015 < short.dry_run_excess_rad[1] < 0.03
    long = check_trajectory(traj, model, 3600.0, RATE_HZ, make_controller("feedback", model, traj))
    assert not long.ok and long.problems[0].limit == "nominal_run" and long.problems[0].joint == "knee"
    assert "chance" in long.problems[0].message
    assert long.dry_run_s <= feasibility.DRY_RUN_CAP_S + 1e-9  # a fraction of the hour
    # The paper's controller stays well inside: an hour is accepted after a short dry run.
    paper = check_trajectory(traj, model, 3600.0, RATE_HZ, make_controller("paper", model, traj))
    assert paper.ok and paper.dry_run_s <= traj.period_s + feasibility.SETTLE_S + 1e-9
    assert paper.stop_probability <= feasibility.STOP_PROBABILITY_MAX


def test_scale_to_fit_shrinks_until_the_nominal_run_completes(tmp_path):
    from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

    cfg = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=3.0), controller="allocation",
                        lag_compensation=True, duration_s=2.0, scale_to_fit=True, name="fit")
    result = run_session(cfg, tmp_path)
    assert result.loop.ended == "completed"
    assert 0.0 < result.meta["trajectory"]["scaled_by"] < 1.0


trajectories = st.one_of(
    st.builds(lambda f, a1, a2, m1, m2: SineTrajectory(f, m1, a1, m2, a2),
              st.floats(0.2, 4.0), st.floats(0.0, 0.6), st.floats(0.0, 0.6),
              st.floats(1.0, 2.1), st.floats(0.05, 1.2)),
    st.builds(lambda f, a1, a2, m1, m2, tt: SquareTrajectory(f, m1, a1, m2, a2, transition_s=tt * 0.5 / f),
              st.floats(0.2, 2.0), st.floats(0.0, 0.6), st.floats(0.0, 0.6),
              st.floats(1.0, 2.1), st.floats(0.05, 1.2), st.floats(0.02, 1.0)),
)


# derandomize: the noise bound that vouches for the rest of a session allows a stop in about 1 %
# of accepted sessions, so a fresh random draw each run would fail now and then by design; the
# same 25 generated cases every run keep the property checked without a coin toss in CI.
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(traj=trajectories, name=st.sampled_from(["paper", "allocation", "feedback"]), lag=st.booleans(),
       duration=st.floats(1.0, 5.0), seed=st.integers(0, 1000))
def test_an_accepted_trajectory_is_not_stopped_for_its_range_of_motion(model, params, traj, name, lag, duration,
                                                                       seed, monkeypatch):
    """Property: whatever the check accepts runs on the nominal simulator (the runtime's own
    loop, device and safety layer) without a range-of-motion stop. The dry run is cut to one
    period plus 0.5 s, so the noise bound, not the dry run, vouches for the rest."""
    from controller.devices.simulated import SimulatedDevice
    from controller.interface.device import Measurement
    from controller.control.safety import SafetyLayer
    from controller.runtime.loop import ControlLoop

    monkeypatch.setattr(feasibility, "SETTLE_S", 0.5)
    monkeypatch.setattr(feasibility, "DRY_RUN_CAP_S", 0.0)
    ctrl = make_controller(name, model, traj, lag_compensation=lag)
    if not check_trajectory(traj, model, duration, RATE_HZ, ctrl, seed).ok:
        return
    r0 = traj.sample(0.0)
    first = ctrl.settled_pressure_mpa(r0, Measurement(0.0, r0.hip_rad, r0.knee_rad))
    start = SafetyLayer(params).filter(0.0, r0[:2], first).pressure_mpa
    device = SimulatedDevice(params, 1.0 / RATE_HZ, (), seed, initial_state=r0[:4], initial_pressure_mpa=start)
    device.open()
    result = ControlLoop(device, ctrl, traj, SafetyLayer(params), RATE_HZ, duration).run()
    assert result.ended == "completed", result.reason
