"""Muscle geometry: lengths, contractions and moment arms (controller/model/geometry.py).

Frame (docs/conventions.md): hip at the origin, x forward, y up, u(phi) = (cos phi, -sin phi);
th1 = pi/2 hangs down, flexion of the hip is th1 decreasing, th2 > 0 is knee flexion.
Moment arm r_ij = -dL_i/dq_j: positive when tension drives q_j up.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.model.geometry import MuscleGeometry, paper_lengths
from controller.model.facts import MUSCLE_NAMES

HALF_PI = math.pi / 2.0
HIP_FLEXOR, HIP_EXTENSOR, KNEE_FLEXOR, KNEE_EXTENSOR, BI_FLEXOR, BI_EXTENSOR = range(6)
HIP_MONO = (HIP_FLEXOR, HIP_EXTENSOR)
KNEE_MONO = (KNEE_FLEXOR, KNEE_EXTENSOR)

# Boxes of docs/conventions.md
END_STOP_HIP = (HALF_PI - 0.7, HALF_PI + 0.7)
END_STOP_KNEE = (-0.05, 1.3)
ROM_HIP = (HALF_PI - 0.6, HALF_PI + 0.6)
ROM_KNEE = (0.0, 1.25)
WORK_HIP = (HALF_PI - 0.5, HALF_PI + 0.5)
WORK_KNEE = (0.0, 1.2)

# "about 0.095 m / 0.046 m / 0.080 m": quoted to the millimetre; allow 2 mm.
MOMENT_ARM_TOL_M = 0.002

# Central difference with step h: truncation h^2/6 |L'''| ~ 2e-13 m (|L'''| < 1 m for links under
# 1 m), rounding ~ eps |L| / h ~ 1e-10 m. 1e-8 m keeps a 100x margin over both.
FD_STEP = 1e-6
FD_TOL_M = 1e-8

# The law-of-cosines model and the point model are the same geometry: agreement to rounding.
PAPER_TOL_M = 1e-9

end_stop_hip = st.floats(*END_STOP_HIP)
end_stop_knee = st.floats(*END_STOP_KNEE)


@pytest.fixture(scope="module")
def geometry(params):
    return MuscleGeometry.from_params(params)


def test_geometry_has_the_six_muscles_in_order(geometry, params):
    assert tuple(m.name for m in geometry.muscles) == MUSCLE_NAMES
    assert geometry.thigh_length_m == params.links.thigh_length_m
    np.testing.assert_array_equal(geometry.rest_lengths_m, [0.391, 0.391, 0.367, 0.382, 0.591, 0.562])


# -------------------------------------------------------------- hanging posture
def test_moment_arms_at_the_hanging_posture_match_the_reference(geometry):
    g = geometry.at(HALF_PI, 0.0)
    # hip mono pair: about 0.095 m; the flexor lowers th1 (flexion), the extensor raises it
    assert g.moment_arm_hip_m[HIP_FLEXOR] == pytest.approx(-0.095, abs=MOMENT_ARM_TOL_M)
    assert g.moment_arm_hip_m[HIP_EXTENSOR] == pytest.approx(+0.095, abs=MOMENT_ARM_TOL_M)
    # knee mono pair: about 0.046 m (flexor, raises th2) and 0.080 m (extensor, lowers th2)
    assert g.moment_arm_knee_m[KNEE_FLEXOR] == pytest.approx(+0.046, abs=MOMENT_ARM_TOL_M)
    assert g.moment_arm_knee_m[KNEE_EXTENSOR] == pytest.approx(-0.080, abs=MOMENT_ARM_TOL_M)


def test_moment_arm_signs_at_the_hanging_posture_follow_the_roles(geometry):
    g = geometry.at(HALF_PI, 0.0)
    # bi_flexor: hip flexor (th1 down) and knee extensor (th2 down)
    assert g.moment_arm_hip_m[BI_FLEXOR] < 0.0
    assert g.moment_arm_knee_m[BI_FLEXOR] < 0.0
    # bi_extensor: hip extensor (th1 up) and knee flexor (th2 up)
    assert g.moment_arm_hip_m[BI_EXTENSOR] > 0.0
    assert g.moment_arm_knee_m[BI_EXTENSOR] > 0.0


def test_hip_mono_pair_is_mirror_symmetric_at_the_hanging_posture(geometry):
    # The reference attachments mirror each other about the vertical thigh axis.
    g = geometry.at(HALF_PI, 0.0)
    assert g.length_m[HIP_FLEXOR] == pytest.approx(g.length_m[HIP_EXTENSOR], abs=1e-15)
    assert g.moment_arm_hip_m[HIP_FLEXOR] == pytest.approx(-g.moment_arm_hip_m[HIP_EXTENSOR], abs=1e-15)


def test_hanging_lengths_follow_from_the_attachment_points(geometry):
    # Thigh vertical: thigh point (a, b) is at (b, -a); knee at (0, -0.4); shank point (a, b)
    # at (b, -0.4 - a). Straight-line lengths written out by hand.
    expected = (
        math.hypot(0.06 - 0.10, -0.30 - 0.04),
        math.hypot(-0.06 + 0.10, -0.30 - 0.04),
        math.hypot(-0.045 + 0.05, -0.46 + 0.10),
        math.hypot(0.08 - 0.08, -0.43 + 0.12),
        math.hypot(0.07 - 0.09, -0.44 - 0.06),
        math.hypot(-0.04 + 0.08, -0.46 - 0.06),
    )
    assert geometry.at(HALF_PI, 0.0).length_m == pytest.approx(expected, abs=1e-12)


# ------------------------------------------------------------------ moment arms
@settings(max_examples=300, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_moment_arms_are_minus_the_length_derivative(geometry, hip, knee):
    g = geometry.at(hip, knee)
    lh_plus = geometry.at(hip + FD_STEP, knee).length_m
    lh_minus = geometry.at(hip - FD_STEP, knee).length_m
    lk_plus = geometry.at(hip, knee + FD_STEP).length_m
    lk_minus = geometry.at(hip, knee - FD_STEP).length_m
    for i in range(6):
        fd_hip = -(lh_plus[i] - lh_minus[i]) / (2 * FD_STEP)
        fd_knee = -(lk_plus[i] - lk_minus[i]) / (2 * FD_STEP)
        assert abs(g.moment_arm_hip_m[i] - fd_hip) <= FD_TOL_M, (MUSCLE_NAMES[i], "hip")
        assert abs(g.moment_arm_knee_m[i] - fd_knee) <= FD_TOL_M, (MUSCLE_NAMES[i], "knee")


@settings(max_examples=300, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_mono_articular_muscles_have_exactly_zero_arm_at_the_other_joint(geometry, hip, knee):
    g = geometry.at(hip, knee)
    for i in HIP_MONO:
        assert g.moment_arm_knee_m[i] == 0.0
        assert g.moment_arm_hip_m[i] != 0.0
    for i in KNEE_MONO:
        assert g.moment_arm_hip_m[i] == 0.0
        assert g.moment_arm_knee_m[i] != 0.0
    a = geometry.evaluate(np.array([hip]), np.array([knee]))
    assert np.all(a.moment_arm_knee_m[..., list(HIP_MONO)] == 0.0)
    assert np.all(a.moment_arm_hip_m[..., list(KNEE_MONO)] == 0.0)


@settings(max_examples=200, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_hip_mono_length_does_not_depend_on_the_knee(geometry, hip, knee):
    base = geometry.at(hip, 0.0).length_m
    bent = geometry.at(hip, knee).length_m
    for i in HIP_MONO:
        assert bent[i] == base[i]


@settings(max_examples=200, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_knee_mono_length_does_not_depend_on_the_hip(geometry, hip, knee):
    base = geometry.at(HALF_PI, knee).length_m
    turned = geometry.at(hip, knee).length_m
    for i in KNEE_MONO:
        assert turned[i] == pytest.approx(base[i], abs=1e-15)


def test_flexors_and_extensors_oppose_each_other_over_the_range(geometry):
    h = np.linspace(*ROM_HIP, 61)
    k = np.linspace(*ROM_KNEE, 61)
    a = geometry.evaluate(*np.meshgrid(h, k, indexing="ij"))
    assert np.all(a.moment_arm_hip_m[..., HIP_FLEXOR] < 0.0)
    assert np.all(a.moment_arm_hip_m[..., HIP_EXTENSOR] > 0.0)
    assert np.all(a.moment_arm_knee_m[..., KNEE_FLEXOR] > 0.0)
    assert np.all(a.moment_arm_knee_m[..., KNEE_EXTENSOR] < 0.0)


# ----------------------------------------------------------------- contractions
def test_contractions_over_the_working_range_stay_in_the_characterized_band(geometry):
    h = np.linspace(*WORK_HIP, 201)
    k = np.linspace(*WORK_KNEE, 201)
    c = geometry.evaluate(*np.meshgrid(h, k, indexing="ij")).contraction
    # docs/conventions.md: "between about 0.02 and 0.29"
    assert c.min() >= 0.015
    assert c.max() <= 0.30
    # and the band is actually used up to near both ends
    assert c.min() < 0.03
    assert c.max() > 0.27


@settings(max_examples=200, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_contraction_is_the_relative_shortening(geometry, hip, knee):
    g = geometry.at(hip, knee)
    for m, length, c in zip(geometry.muscles, g.length_m, g.contraction):
        assert c == pytest.approx((m.rest_length_m - length) / m.rest_length_m, abs=1e-15)


def test_contractions_are_non_negative_over_the_software_range(geometry):
    # The rest lengths are validated against the longest path in this range.
    h = np.linspace(*ROM_HIP, 121)
    k = np.linspace(*ROM_KNEE, 121)
    c = geometry.evaluate(*np.meshgrid(h, k, indexing="ij")).contraction
    assert c.min() >= 0.0


# --------------------------------------------------------- law of cosines check
def test_paper_law_of_cosines_agrees_with_point_model_on_a_dense_grid(geometry):
    worst = 0.0
    for hip in np.linspace(*ROM_HIP, 121):
        for knee in np.linspace(*ROM_KNEE, 121):
            paper = paper_lengths(geometry, float(hip), float(knee))
            point = geometry.at(float(hip), float(knee)).length_m
            worst = max(worst, max(abs(a - b) for a, b in zip(paper, point)))
    assert worst <= PAPER_TOL_M


@settings(max_examples=300, deadline=None)
@given(hip=end_stop_hip, knee=end_stop_knee)
def test_paper_law_of_cosines_agrees_with_point_model_anywhere_in_the_end_stops(geometry, hip, knee):
    paper = paper_lengths(geometry, hip, knee)
    point = geometry.at(hip, knee).length_m
    for i in range(6):
        assert abs(paper[i] - point[i]) <= PAPER_TOL_M, MUSCLE_NAMES[i]


# --------------------------------------------------------- arrays versus floats
@settings(max_examples=100, deadline=None)
@given(postures=st.lists(st.tuples(end_stop_hip, end_stop_knee), min_size=1, max_size=30))
def test_evaluate_arrays_equals_at_floats_elementwise(geometry, postures):
    hip = np.array([p[0] for p in postures])
    knee = np.array([p[1] for p in postures])
    a = geometry.evaluate(hip, knee)
    assert a.length_m.shape == (len(postures), 6)
    assert a.moment_arms_m.shape == (len(postures), 6, 2)
    for n, (h, k) in enumerate(postures):
        g = geometry.at(h, k)
        np.testing.assert_allclose(a.length_m[n], g.length_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.contraction[n], g.contraction, rtol=0, atol=1e-13)
        np.testing.assert_allclose(a.moment_arm_hip_m[n], g.moment_arm_hip_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.moment_arm_knee_m[n], g.moment_arm_knee_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.moment_arms_m[n, :, 0], g.moment_arm_hip_m, rtol=0, atol=1e-14)
        np.testing.assert_allclose(a.moment_arms_m[n, :, 1], g.moment_arm_knee_m, rtol=0, atol=1e-14)


def test_evaluate_broadcasts_over_grids(geometry):
    h = np.linspace(*ROM_HIP, 7)[:, None]
    k = np.linspace(*ROM_KNEE, 5)[None, :]
    a = geometry.evaluate(h, k)
    assert a.length_m.shape == (7, 5, 6)
    assert a.moment_arms_m.shape == (7, 5, 6, 2)
    g = geometry.at(float(h[3, 0]), float(k[0, 2]))
    np.testing.assert_allclose(a.length_m[3, 2], g.length_m, atol=1e-14)


def test_joint_torque_is_moment_arm_transpose_times_forces(geometry):
    # Virtual work: with constant forces F, tau_j = -d/dq_j sum_i F_i L_i = sum_i r_ij F_i.
    forces = np.array([120.0, 60.0, 80.0, 60.0, 200.0, 90.0])
    hip, knee = HALF_PI + 0.2, 0.6
    r = geometry.evaluate(np.array(hip), np.array(knee)).moment_arms_m
    tau = r.T @ forces

    def work(h, k):
        return float(np.dot(forces, geometry.at(h, k).length_m))

    fd = (
        -(work(hip + FD_STEP, knee) - work(hip - FD_STEP, knee)) / (2 * FD_STEP),
        -(work(hip, knee + FD_STEP) - work(hip, knee - FD_STEP)) / (2 * FD_STEP),
    )
    np.testing.assert_allclose(tau, fd, atol=forces.sum() * FD_TOL_M)


# ------------------------------------------------------------------ longest path
def test_longest_paths_are_at_least_every_grid_length(geometry):
    longest = geometry.longest_paths_in_range(ROM_HIP, ROM_KNEE)
    h = np.linspace(*ROM_HIP, 301)
    k = np.linspace(*ROM_KNEE, 301)
    grid_max = geometry.evaluate(*np.meshgrid(h, k, indexing="ij")).length_m.reshape(-1, 6).max(axis=0)
    assert len(longest) == 6
    for i, (length, hip, knee) in enumerate(longest):
        # 1e-12 m: rounding between the vectorized and the scalar evaluation, nothing more
        assert length >= grid_max[i] - 1e-12, MUSCLE_NAMES[i]
        assert ROM_HIP[0] <= hip <= ROM_HIP[1]
        assert ROM_KNEE[0] <= knee <= ROM_KNEE[1]
        assert geometry.at(hip, knee).length_m[i] == pytest.approx(length, abs=1e-15)


def test_default_rest_lengths_exceed_the_longest_paths(geometry):
    longest = geometry.longest_paths_in_range(ROM_HIP, ROM_KNEE)
    for spec, (length, _, _) in zip(geometry.muscles, longest):
        assert spec.rest_length_m >= length, spec.name
