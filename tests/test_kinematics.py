"""Forward kinematics and clinical angle conversions (controller/model/kinematics.py).

Frame (docs/conventions.md): hip at the origin, x forward, y up, u(phi) = (cos phi, -sin phi);
knee at d21 u(th1), ankle at d21 u(th1) + dT2 u(th1 + th2). Clinical hip flexion = pi/2 - th1,
clinical knee flexion = th2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.model.kinematics import (
    HANGING_HIP_RAD,
    ankle_path_m,
    ankle_position_m,
    hip_flexion_rad,
    knee_flexion_rad,
    knee_position_m,
    orthosis_from_clinical,
)

HALF_PI = math.pi / 2.0
D21, DT2 = 0.40, 0.37  # paper Table 3: thigh and shank lengths

angles = st.floats(-2 * math.pi, 2 * math.pi)
hips = st.floats(HALF_PI - 0.7, HALF_PI + 0.7)
knees = st.floats(-0.05, 1.3)


@pytest.fixture(scope="module")
def links(params):
    return params.links


def u(phi):
    return (math.cos(phi), -math.sin(phi))


def test_hanging_posture_constant_is_half_pi():
    assert HANGING_HIP_RAD == HALF_PI


def test_ankle_hangs_straight_below_the_hip(links):
    x, y = ankle_position_m(links, HALF_PI, 0.0)
    assert x == pytest.approx(0.0, abs=1e-15)  # cos(float pi/2) = 6e-17
    assert y == pytest.approx(-(D21 + DT2), abs=1e-15)
    kx, ky = knee_position_m(links, HALF_PI, 0.0)
    assert (kx, ky) == pytest.approx((0.0, -D21), abs=1e-15)


@settings(max_examples=300, deadline=None)
@given(h=angles, k=angles)
def test_ankle_is_knee_plus_shank_along_its_absolute_angle(links, h, k):
    kx, ky = knee_position_m(links, h, k)
    assert (kx, ky) == pytest.approx((D21 * u(h)[0], D21 * u(h)[1]), abs=1e-15)
    ax, ay = ankle_position_m(links, h, k)
    ux, uy = u(h + k)
    assert ax == pytest.approx(kx + DT2 * ux, abs=1e-14)
    assert ay == pytest.approx(ky + DT2 * uy, abs=1e-14)
    assert math.hypot(ax - kx, ay - ky) == pytest.approx(DT2, abs=1e-14)
    assert math.hypot(kx, ky) == pytest.approx(D21, abs=1e-14)


@settings(max_examples=100, deadline=None)
@given(postures=st.lists(st.tuples(angles, angles), min_size=1, max_size=50))
def test_ankle_path_equals_the_pointwise_ankle_positions(links, postures):
    hip = np.array([p[0] for p in postures])
    knee = np.array([p[1] for p in postures])
    path = ankle_path_m(links, hip, knee)
    assert path.shape == (len(postures), 2)
    for n, (h, k) in enumerate(postures):
        assert tuple(path[n]) == pytest.approx(ankle_position_m(links, h, k), abs=1e-14)
    knee_xy = np.stack(knee_position_m(links, hip, knee), axis=-1)
    np.testing.assert_allclose(np.linalg.norm(path - knee_xy, axis=-1), DT2, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(k=st.floats(1e-6, 1.3))
def test_knee_flexion_moves_the_ankle_backward_from_hanging(links, k):
    x0, y0 = ankle_position_m(links, HALF_PI, 0.0)
    x, y = ankle_position_m(links, HALF_PI, k)
    assert x < x0  # x is forward: a flexed knee carries the foot behind
    assert y > y0  # and lifts it
    assert x == pytest.approx(-DT2 * math.sin(k), abs=1e-15)


@settings(max_examples=200, deadline=None)
@given(flex=st.floats(1e-6, 0.7))
def test_hip_flexion_moves_the_knee_and_ankle_forward(links, flex):
    h, _ = orthosis_from_clinical(flex, 0.0)
    assert h < HALF_PI  # flexion is th1 decreasing
    assert knee_position_m(links, h, 0.0)[0] > 0.0
    assert ankle_position_m(links, h, 0.0)[0] > 0.0


@settings(max_examples=300, deadline=None)
@given(h=hips, k=knees)
def test_clinical_conversions_invert_each_other(h, k):
    hf, kf = hip_flexion_rad(h), knee_flexion_rad(k)
    assert orthosis_from_clinical(hf, kf) == pytest.approx((h, k), abs=1e-15)
    h2, k2 = orthosis_from_clinical(hf, kf)
    assert (hip_flexion_rad(h2), knee_flexion_rad(k2)) == pytest.approx((hf, kf), abs=1e-15)


def test_clinical_angles_of_known_postures():
    assert hip_flexion_rad(HALF_PI) == 0.0
    assert hip_flexion_rad(HALF_PI - 0.4) == pytest.approx(0.4, abs=1e-15)  # thigh forward: flexion
    assert hip_flexion_rad(HALF_PI + 0.3) == pytest.approx(-0.3, abs=1e-15)  # behind: extension
    assert knee_flexion_rad(0.7) == 0.7
    np.testing.assert_allclose(hip_flexion_rad(np.array([HALF_PI, 1.0])), [0.0, HALF_PI - 1.0], atol=1e-15)


def test_kinematics_accepts_arrays(links):
    h = np.linspace(HALF_PI - 0.6, HALF_PI + 0.6, 9)
    k = np.linspace(0.0, 1.25, 9)
    ax, ay = ankle_position_m(links, h, k)
    for n in range(9):
        assert (ax[n], ay[n]) == pytest.approx(ankle_position_m(links, float(h[n]), float(k[n])), abs=1e-15)
