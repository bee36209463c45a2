"""Sine and shaped-square references: exact derivatives, periodicity, bounded acceleration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.control.trajectories import SineTrajectory, SquareTrajectory, TrajectoryError

FD_STEP_S = 1e-5


def _fd_check(traj, t):
    """Central differences of position and velocity vs the exact derivatives."""
    a, b, c = traj.sample(t - FD_STEP_S), traj.sample(t), traj.sample(t + FD_STEP_S)
    for j in (0, 1):
        vel_fd = (c[j] - a[j]) / (2 * FD_STEP_S)
        acc_fd = (c[2 + j] - a[2 + j]) / (2 * FD_STEP_S)
        # Truncation error of a central difference: h^2/6 * third derivative.
        assert vel_fd == pytest.approx(b[2 + j], abs=1e-5 * (1 + abs(b[2 + j])))
        assert acc_fd == pytest.approx(b[4 + j], abs=1e-4 * (1 + abs(b[4 + j])))


@settings(max_examples=200, deadline=None)
@given(f=st.floats(0.05, 1.0), t=st.floats(0.0, 50.0))
def test_sine_derivatives_are_exact(f, t):
    _fd_check(SineTrajectory(f), t)


@settings(max_examples=100, deadline=None)
@given(f=st.floats(0.05, 1.0), t=st.floats(0.0, 50.0))
def test_sine_is_periodic_and_defaults_are_the_papers(f, t):
    s = SineTrajectory(f)
    assert (s.hip_mean_rad, s.hip_amplitude_rad, s.knee_mean_rad, s.knee_amplitude_rad) == (1.57, 0.4, 0.4, 0.4)
    a, b = s.sample(t), s.sample(t + s.period_s)
    assert np.allclose(a, b, atol=1e-9 * (1 + f * f * 100))


def test_sine_sample_equals_sample_array():
    s = SineTrajectory(0.7, hip_phase_rad=0.3)
    t = np.linspace(0, 5, 301)
    arr = s.sample_array(t)
    for i, ti in enumerate(t):
        assert np.allclose(s.sample(float(ti)), [arr[k][i] for k in range(1, 7)], atol=1e-12)


def test_square_reaches_its_levels_and_holds_them():
    sq = SquareTrajectory(0.5, transition_s=0.4)
    high = sq.sample(0.5)  # after the rising transition
    low = sq.sample(1.5)  # after the falling one
    assert high.hip_rad == pytest.approx(1.97) and high.knee_rad == pytest.approx(0.8)
    assert low.hip_rad == pytest.approx(1.17) and low.knee_rad == pytest.approx(0.0, abs=1e-12)
    assert high.hip_rad_s == 0.0 and high.hip_rad_s2 == 0.0


@settings(max_examples=200, deadline=None)
@given(t=st.floats(0.0, 20.0), tr=st.floats(0.1, 0.9))
def test_square_transitions_are_smooth_with_exact_derivatives(t, tr):
    sq = SquareTrajectory(0.5, transition_s=tr)
    # Away from the kinks of the acceleration at the transition ends (C2, not C3).
    phase = t % 1.0
    if min(abs(phase), abs(phase - tr), abs(phase - 1.0)) < 1e-3:
        return
    _fd_check(sq, t)


def test_square_acceleration_is_bounded_by_the_minimum_jerk_limit():
    tr = 0.5
    sq = SquareTrajectory(0.5, transition_s=tr)
    arr = sq.sample_array(np.linspace(0, 4, 40001))
    # Minimum-jerk step of height H over T: peak acceleration 10 / sqrt(3) H / T^2.
    bound = 10 / math.sqrt(3) * 0.8 / tr**2
    assert np.max(np.abs(arr.hip_rad_s2)) <= bound * (1 + 1e-9)
    assert np.max(np.abs(arr.hip_rad_s2)) >= 0.99 * bound
    # Position and velocity continuous at every sample (no jumps larger than a step would allow).
    dt = 1e-4
    assert np.max(np.abs(np.diff(arr.hip_rad))) <= np.max(np.abs(arr.hip_rad_s)) * dt * 1.01 + 1e-12


def test_square_sample_equals_sample_array():
    sq = SquareTrajectory(0.5, transition_s=0.3)
    t = np.linspace(0, 6, 601)
    arr = sq.sample_array(t)
    for i, ti in enumerate(t):
        assert np.allclose(sq.sample(float(ti)), [arr[k][i] for k in range(1, 7)], atol=1e-9)


@pytest.mark.parametrize(
    "make",
    [
        lambda: SineTrajectory(-0.1),
        lambda: SineTrajectory(0.0),
        lambda: SineTrajectory(float("nan")),
        lambda: SineTrajectory(0.1, hip_amplitude_rad=-0.1),
        lambda: SquareTrajectory(2.0, transition_s=0.3),  # 0.3 s does not fit in 0.25 s
        lambda: SquareTrajectory(0.5, transition_s=0.0),
    ],
)
def test_bad_parameters_are_refused_with_a_message(make):
    with pytest.raises(TrajectoryError) as info:
        make()
    assert "\n" not in str(info.value) and len(str(info.value)) > 10
