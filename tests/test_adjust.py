"""Live adjustment, the pure layer (controller/control/adjust.py): the adjusted reference is the
trajectory until the first change, ramps in smoothly (exact derivatives, bounded jerk, the phase
kept through a speed change), the controller's base force and guidance follow it, and a change
is checked over the rest of the session as a new session is (refused with the field and why)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.control.adjust import (MAX_GUIDANCE, RAMP_S, AdjustableTrajectory, AdjustedController,
                                       AdjustmentRefused, Settings, check_adjustment, guidance_of, refusal_field)
from controller.control.controllers import FeedbackController, make_controller
from controller.control.feasibility import check_trajectory
from controller.control.recorded import RecordedTrajectory
from controller.control.trajectories import SineTrajectory, SquareTrajectory
from controller.interface.device import Measurement
from controller.model.orthosis import OrthosisModel

RATE_HZ = 200.0
TRAJECTORIES = {
    "sine 0.5 Hz": lambda: SineTrajectory(0.5),
    "square 0.5 Hz": lambda: SquareTrajectory(0.5),
    "walk 2 s": lambda: RecordedTrajectory.default(period_s=2.0),
}


@pytest.fixture(scope="module")
def model(params):
    return OrthosisModel.from_params(params)


def _fields(ref):
    return np.stack(ref[1:], axis=1)


def _adjusted(base, *changes):
    """An AdjustableTrajectory with changes [(start_s, {field: value}), ...]."""
    a = AdjustableTrajectory(base, 60.0)
    for start, values in changes:
        a.schedule(start, a.settings.replace(**values))
    return a


# ------------------------------------------------------------------------ the reference
@pytest.mark.parametrize("name", TRAJECTORIES)
def test_until_the_first_change_it_is_the_trajectory_bit_for_bit(name):
    base = TRAJECTORIES[name]()
    a = _adjusted(base, (3.0, {"hip_amplitude_fraction": 0.5}))
    t = np.linspace(0.0, 2.999, 997)
    assert np.array_equal(_fields(a.sample_array(t)), _fields(base.sample_array(t)))
    assert all(a.sample(x) == base.sample(x) for x in t[::37].tolist())
    plain = AdjustableTrajectory(base, 60.0)
    assert plain.derivative_bounds() == base.derivative_bounds()  # no change: the trajectory's own bounds
    assert plain.controller_settings(10.0) == (60.0, None)


def _dense(a, t0, t1, h=1e-4):
    t = np.arange(t0, t1, h)
    return t, a.sample_array(t)


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_a_ramp_has_exact_derivatives_and_no_step(name):
    base = TRAJECTORIES[name]()
    a = _adjusted(base, (1.3, {"hip_amplitude_fraction": 0.6, "period_s": 2.6}),
                  (1.7, {"knee_amplitude_fraction": 1.2, "base_force_n": 80.0}))
    t, ref = _dense(a, 1.0, 3.0)
    h = t[1] - t[0]
    for q, v, acc in ((ref.hip_rad, ref.hip_rad_s, ref.hip_rad_s2), (ref.knee_rad, ref.knee_rad_s, ref.knee_rad_s2)):
        # Central differences of the exact position and velocity (error ~ h^2 x the next derivatives).
        assert np.max(np.abs(np.gradient(q, h)[2:-2] - v[2:-2])) < 1e-5
        assert np.max(np.abs(np.gradient(v, h)[2:-2] - acc[2:-2])) < 0.05
        # No step: neighbours a tenth of a millisecond apart differ by at most what the speed allows.
        assert np.max(np.abs(np.diff(q))) <= h * np.max(np.abs(v)) * 1.01
        assert np.max(np.abs(np.diff(v))) <= h * np.max(np.abs(acc)) * 1.01
    # The scalar path (the loop's) and the vectorized one (the checks') agree.
    scalar = np.array([a.sample(x) for x in t[::50].tolist()])
    assert np.max(np.abs(scalar - _fields(ref)[::50])) < 1e-9


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(sorted(TRAJECTORIES)),
       hip=st.floats(0.0, 1.4), knee=st.floats(0.0, 1.4), period_factor=st.floats(0.6, 1.6),
       gap_s=st.floats(0.0, 1.0), second=st.floats(0.0, 1.4), start_s=st.floats(0.0, 3.0))
def test_the_derivative_bounds_hold_over_any_changes(name, hip, knee, period_factor, gap_s, second, start_s):
    base = TRAJECTORIES[name]()
    a = _adjusted(base, (start_s, {"hip_amplitude_fraction": hip, "period_s": base.period_s * period_factor}),
                  (start_s + gap_s, {"knee_amplitude_fraction": knee, "hip_amplitude_fraction": second}))
    bounds = a.derivative_bounds()
    t, ref = _dense(a, start_s - 0.2, start_s + gap_s + RAMP_S + 0.3, h=2e-4)
    window = a.window(start_s + 0.5 * gap_s)
    wb = window.derivative_bounds()
    tw = t[t >= window.start_s] - window.start_s
    wref = window.sample_array(tw)
    for b, r, times in ((bounds, ref, t), (wb, wref, tw)):
        h = times[1] - times[0]
        for j, (v, acc) in enumerate(((r.hip_rad_s, r.hip_rad_s2), (r.knee_rad_s, r.knee_rad_s2))):
            assert np.max(np.abs(v)) <= b.velocity_rad_s[j] * (1 + 1e-9) + 1e-12
            assert np.max(np.abs(acc)) <= b.acceleration_rad_s2[j] * (1 + 1e-9) + 1e-12
            # The jerk: a difference quotient of the exact acceleration is a mean of the jerk
            # over the step, so it cannot exceed the jerk's bound.
            assert np.max(np.abs(np.diff(acc)) / h) <= b.jerk_rad_s3[j] * (1 + 1e-6) + 1e-9


def test_the_jerk_bound_is_what_a_ramp_at_the_crest_reaches():
    """A slow sine (0.05 Hz: its own jerk 0.4 (0.1 pi)^3 = 0.012 rad/s^3) halved at its crest: the
    jerk is the ramp's, 60 x 0.5 x 0.4 / RAMP_S^3 at the ramp's ends, and the bound says so (the
    formula is tight where the ramp dominates, not only an upper bound)."""
    crest = 5.0  # 1.57 + 0.4 sin(2 pi 0.05 t) peaks at t = 5 s
    a = _adjusted(SineTrajectory(0.05), (crest, {"hip_amplitude_fraction": 0.5}))
    t, ref = _dense(a, crest - 0.1, crest + RAMP_S + 0.1, h=1e-4)
    jerk = np.max(np.abs(np.diff(ref.hip_rad_s2))) / 1e-4
    expected = 60.0 * 0.5 * 0.4 / RAMP_S ** 3
    assert jerk == pytest.approx(expected, rel=0.02)
    assert jerk <= a.derivative_bounds().jerk_rad_s3[0] <= 1.1 * expected


def test_the_phase_is_kept_through_a_speed_change():
    """A sine's speed from 0.5 to 0.3 Hz at t_c: the phase goes on from where it was. Over the
    ramp the frequency follows the minimum-jerk step, whose mean is half way, so after it the
    phase is f0 t_c + D (f0 + f1) / 2 + f1 (t - t_c - D) cycles (independent of the code)."""
    f0, f1, t_c, amp, mean = 0.5, 0.3, 2.3, 0.4, 1.57
    a = _adjusted(SineTrajectory(f0), (t_c, {"period_s": 1 / f1}))
    t = np.linspace(t_c + RAMP_S, t_c + RAMP_S + 5.0, 500)
    phase = f0 * t_c + RAMP_S * (f0 + f1) / 2 + f1 * (t - t_c - RAMP_S)
    assert np.max(np.abs(a.sample_array(t).hip_rad - (mean + amp * np.sin(2 * np.pi * phase)))) < 1e-9
    # A cycle restarted at the new speed (no warp) would be far off: the test can tell.
    restarted = mean + amp * np.sin(2 * np.pi * f1 * t)
    assert np.max(np.abs(a.sample_array(t).hip_rad - restarted)) > 0.3
    assert a.sample(t_c - 1e-9).hip_rad == pytest.approx(a.sample(t_c + 1e-9).hip_rad, abs=1e-8)


@settings(max_examples=40, deadline=None)
@given(values=st.lists(st.floats(0.0, 1.5), min_size=1, max_size=5),
       gaps=st.lists(st.floats(0.0, 1.2), min_size=5, max_size=5))
def test_overlapping_ramps_stay_between_the_values_asked_for(values, gaps):
    a = AdjustableTrajectory(SineTrajectory(0.5), 60.0)
    start = 1.0
    for v, gap in zip(values, gaps):
        a.schedule(start, a.settings.replace(hip_amplitude_fraction=v))
        start += gap
    lo, hi = min([1.0, *values]), max([1.0, *values])
    for t in np.linspace(0.0, start + RAMP_S + 0.1, 400).tolist():
        a_hip = a._channels(t)[0][0] if t >= 1.0 else 1.0
        assert lo - 1e-12 <= a_hip <= hi + 1e-12
    assert a._channels(start + RAMP_S)[0][0] == pytest.approx(values[-1])


def test_changes_are_scheduled_in_time_order_only():
    a = _adjusted(SineTrajectory(0.5), (2.0, {"hip_amplitude_fraction": 0.5}))
    with pytest.raises(ValueError):
        a.schedule(1.0, a.settings.replace(hip_amplitude_fraction=0.7))
    with pytest.raises(ValueError):  # a controller without guidance takes none
        a.schedule(3.0, a.settings.replace(guidance_fraction=0.5))


# ------------------------------------------------------------------------ the controller
def test_base_force_and_guidance_follow_the_ramp(model):
    traj = SineTrajectory(0.5)
    fb = make_controller("feedback", model, traj)
    assert guidance_of(fb) is not None and guidance_of(make_controller("paper", model, traj)) is None
    assert guidance_of(make_controller("feedback", model, traj, lag_compensation=True)) is not None
    kp0, kd0 = fb.kp_per_s2, fb.kd_per_s
    a = AdjustableTrajectory(traj, fb.base_force_n, guidance=True)
    a.schedule(1.0, a.settings.replace(base_force_n=100.0, guidance_fraction=0.25))
    ctrl = AdjustedController(fb, a, shift_s=-0.5)  # session time = trajectory time + 0.5 s

    def at(t_session):
        ref = a.sample(t_session - 0.5)
        ctrl.step(ref, Measurement(t_session, ref.hip_rad, ref.knee_rad))
        return fb.base_force_n, fb.kp_per_s2, fb.kd_per_s

    assert at(1.4) == (60.0, kp0, kd0)  # before the ramp (trajectory time 0.9 s)
    force, kp, kd = at(1.5 + RAMP_S / 2)  # half way: the minimum-jerk step is 1/2 there
    assert force == pytest.approx(80.0) and kp[0] == pytest.approx(0.625 * kp0[0])
    assert kd[1] == pytest.approx(math.sqrt(0.625) * kd0[1])
    force, kp, kd = at(1.5 + RAMP_S + 0.01)
    assert force == 100.0 and kp == pytest.approx((0.25 * kp0[0], 0.25 * kp0[1]))
    assert kd == pytest.approx((0.5 * kd0[0], 0.5 * kd0[1]))  # Kd x sqrt(g): the damping ratio kept


# ------------------------------------------------------------------------ the check
def _check(model, base, values, start_s=3.0, name="paper", duration_s=60.0, adjustable=None):
    a = adjustable or AdjustableTrajectory(base, model.params.control.base_force_n,
                                           guidance_of(make_controller(name, model, base)) is not None)
    new = a.settings.replace(**values)
    return a, check_adjustment(a, new, start_s, model, duration_s, RATE_HZ,
                               lambda traj: make_controller(name, model, traj, None, False, RATE_HZ),
                               controller_name=name)


def test_an_accepted_change_is_a_copy_and_the_original_stays(model):
    a, candidate = _check(model, SineTrajectory(0.5), {"hip_amplitude_fraction": 0.7, "period_s": 2.5})
    assert a.changes == [] and len(candidate.changes) == 1
    assert candidate.settings.hip_amplitude_fraction == 0.7 and candidate.settings.period_s == 2.5


@pytest.mark.parametrize("values, field, limit", [
    ({"hip_amplitude_fraction": 1.6}, "hip_amplitude_fraction", "range_of_motion"),  # 1.57 + 0.64 > pi/2 + 0.6
    ({"knee_amplitude_fraction": 1.2}, "knee_amplitude_fraction", "range_of_motion"),  # 0.4 - 0.48 < 0
    ({"period_s": 0.3}, "period_s", "controller_saturation"),
    ({"base_force_n": 400.0}, "base_force_n", "controller_saturation"),
    ({"guidance_fraction": 0.5}, "guidance_fraction", "no_guidance"),
    ({"hip_amplitude_fraction": -0.1}, "hip_amplitude_fraction", "value"),
    ({"period_s": float("nan")}, "period_s", "value"),
])
def test_a_refused_change_names_the_field_and_the_reason(model, values, field, limit):
    with pytest.raises(AdjustmentRefused) as info:
        _check(model, SineTrajectory(0.5), values)
    assert info.value.field == field and info.value.limit == limit
    assert str(info.value).startswith(f"{field}: ") and len(str(info.value)) > len(field) + 20


def test_guidance_is_checked_for_the_feedback_controller(model):
    _check(model, SineTrajectory(0.5), {"guidance_fraction": 0.5}, name="feedback")
    with pytest.raises(AdjustmentRefused) as info:
        _check(model, SineTrajectory(0.5), {"guidance_fraction": MAX_GUIDANCE + 0.2}, name="feedback")
    assert info.value.field == "guidance_fraction" and "oscillate" in info.value.message


def test_the_muscles_capacity_refuses_a_speed_the_square_cannot_reach(model):
    # The square's 0.5 s transitions at double speed need twice the speed and four times the
    # acceleration: beyond what the muscles can produce (checked as for a new session).
    square = SquareTrajectory(0.5)
    assert not check_trajectory(SquareTrajectory(2.0, transition_s=0.125), model, 10.0, RATE_HZ).ok
    with pytest.raises(AdjustmentRefused) as info:
        _check(model, square, {"period_s": 0.5})
    assert info.value.field == "period_s" and info.value.limit in ("muscle_capacity", "controller_saturation")


def test_the_patients_narrower_range_refuses_what_the_orthosis_allows(model):
    narrowed = model.params.model_copy(update={"joints": model.params.joints.model_copy(
        update={"knee_rom_rad": (0.0, 0.9)})})
    patient = OrthosisModel.from_params(narrowed)
    # 0.4 + 0.4 x 1.1 = 0.84 rad: inside both; 0.4 + 0.4 x 1.4 = 0.96 rad: beyond the patient's 0.9.
    grow = AdjustableTrajectory(SineTrajectory(0.5, knee_mean_rad=0.5, knee_amplitude_rad=0.3), 60.0)
    _check(model, None, {"knee_amplitude_fraction": 1.4}, adjustable=grow)
    _check(patient, None, {"knee_amplitude_fraction": 1.1}, adjustable=grow)
    with pytest.raises(AdjustmentRefused) as info:
        _check(patient, None, {"knee_amplitude_fraction": 1.4}, adjustable=grow)
    assert info.value.field == "knee_amplitude_fraction" and info.value.limit == "range_of_motion"
    assert info.value.joint == "knee" and "0.900 rad" in info.value.message


def test_a_change_after_the_run_is_refused_as_ended(model):
    with pytest.raises(AdjustmentRefused) as info:
        _check(model, SineTrajectory(0.5), {"hip_amplitude_fraction": 0.5}, start_s=20.0, duration_s=20.0)
    assert info.value.limit == "ended"


def test_the_check_covers_the_ramp_and_a_whole_period_after_it(model):
    a = AdjustableTrajectory(SineTrajectory(0.5), 60.0).with_change(3.0, Settings(0.5, 1.0, 3.0, 60.0, None))
    window = a.window(3.0)
    assert window.transient_s == pytest.approx(RAMP_S)
    report = check_trajectory(window, model, 60.0, RATE_HZ, transient_s=window.transient_s)
    assert report.ok and (report.samples - 1) * report.step_s == pytest.approx(RAMP_S + 3.0)
    plain = check_trajectory(window, model, 60.0, RATE_HZ)
    assert (plain.samples - 1) * plain.step_s == pytest.approx(3.0)


def test_a_refusal_names_the_changed_field_behind_the_limit():
    assert refusal_field("range_of_motion", "knee", ["hip_amplitude_fraction", "knee_amplitude_fraction"]) == \
        "knee_amplitude_fraction"
    assert refusal_field("muscle_capacity", "hip", ["base_force_n", "period_s"]) == "period_s"
    assert refusal_field("controller_saturation", "hip", ["period_s", "base_force_n"]) == "base_force_n"
    assert refusal_field("nominal_run", None, ["period_s"]) == "period_s"
