"""Rigid-body dynamics of the two-link leg (controller/model/dynamics.py).

The closed form is checked against an independent Lagrangian derivation (sympy) written
directly from the frame of docs/conventions.md: hip at the origin, x forward, y up,
u(phi) = (cos phi, -sin phi), thigh COM at d1 u(th1), shank COM at d21 u(th1) + d2 u(th1 + th2),
gravity along -y, rotational kinetic energy 0.5 I omega^2 with omega1 = th1d, omega2 = th1d + th2d.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from controller.model.dynamics import LegDynamics

HALF_PI = math.pi / 2.0

# paper Table 3
I11, I22, M1, M2, D1, D2, D21 = 0.052, 0.032, 1.34, 0.97, 0.20, 0.15, 0.40
G = 9.81

angles_hip = st.floats(HALF_PI - 0.7, HALF_PI + 0.7)  # hard end stops
angles_knee = st.floats(-0.05, 1.3)
any_angle = st.floats(-2 * math.pi, 2 * math.pi)
rates = st.floats(-15.0, 15.0)
accels = st.floats(-200.0, 200.0)


@pytest.fixture(scope="module")
def leg(params):
    return LegDynamics.from_params(params)


# ------------------------------------------------------------ sympy Lagrangian
@pytest.fixture(scope="module")
def lagrange():
    """tau(q, qd, qdd; parameters) and (T, V) from Lagrange's equations, derived once."""
    q1, q2, w1, w2, a1, a2 = sp.symbols("q1 q2 w1 w2 a1 a2", real=True)
    m1, m2, i1, i2, d1, d2, d21, g, mt, ms = sp.symbols("m1 m2 i1 i2 d1 d2 d21 g mt ms", real=True)

    def u(phi):
        return sp.Matrix([sp.cos(phi), -sp.sin(phi)])

    q, qd, qdd = [q1, q2], [w1, w2], [a1, a2]
    p1 = d1 * u(q1)  # thigh COM
    p2 = d21 * u(q1) + d2 * u(q1 + q2)  # shank COM

    def velocity(p):
        return sp.Matrix([sum(sp.diff(p[k], q[j]) * qd[j] for j in range(2)) for k in range(2)])

    v1, v2 = velocity(p1), velocity(p2)
    # thigh: mass m1 (+ point mass mt at its COM), shank: mass m2 (+ point mass ms at its COM)
    kinetic = (
        sp.Rational(1, 2) * (m1 + mt) * v1.dot(v1)
        + sp.Rational(1, 2) * (m2 + ms) * v2.dot(v2)
        + sp.Rational(1, 2) * i1 * w1**2
        + sp.Rational(1, 2) * i2 * (w1 + w2) ** 2
    )
    potential = (m1 + mt) * g * p1[1] + (m2 + ms) * g * p2[1]  # gravity along -y
    lag = kinetic - potential
    tau = []
    for j in range(2):
        dl_dqd = sp.diff(lag, qd[j])
        ddt = sum(sp.diff(dl_dqd, q[k]) * qd[k] + sp.diff(dl_dqd, qd[k]) * qdd[k] for k in range(2))
        tau.append(sp.simplify(ddt - sp.diff(lag, q[j])))
    args = (q1, q2, w1, w2, a1, a2, m1, m2, i1, i2, d1, d2, d21, g, mt, ms)
    tau_f = sp.lambdify(args, tau, "math")
    energy_f = sp.lambdify(args[:4] + args[6:], [kinetic, potential], "math")
    return tau_f, energy_f


def leg_args(leg, thigh_extra=0.0, shank_extra=0.0):
    return (
        leg.thigh_mass_kg, leg.shank_mass_kg, leg.thigh_inertia_kgm2, leg.shank_inertia_kgm2,
        leg.thigh_com_m, leg.shank_com_m, leg.thigh_length_m, leg.gravity_mps2, thigh_extra, shank_extra,
    )


def random_states(n, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([
        rng.uniform(0.0, math.pi, n),  # hip
        rng.uniform(-math.pi, math.pi, n),  # knee
        rng.uniform(-10.0, 10.0, n),
        rng.uniform(-10.0, 10.0, n),
        rng.uniform(-100.0, 100.0, n),
        rng.uniform(-100.0, 100.0, n),
    ])


def test_dynamics_uses_paper_table_3(leg):
    assert (leg.thigh_inertia_kgm2, leg.shank_inertia_kgm2) == (I11, I22)
    assert (leg.thigh_mass_kg, leg.shank_mass_kg) == (M1, M2)
    assert (leg.thigh_com_m, leg.shank_com_m, leg.thigh_length_m) == (D1, D2, D21)
    assert leg.gravity_mps2 == G


# (a) ---------------------------------------------------- independent cross-check
def test_inverse_dynamics_matches_an_independent_lagrangian_derivation(leg, lagrange):
    tau_f, _ = lagrange
    args = leg_args(leg)
    for state in random_states(300, seed=1):
        state = tuple(float(s) for s in state)
        ref = tau_f(*state, *args)
        got = leg.inverse(*state)
        for r, v in zip(ref, got):
            assert abs(v - r) <= 1e-9 * max(1.0, abs(r))


@settings(max_examples=300, deadline=None)
@given(h=any_angle, k=any_angle, hd=rates, kd=rates, hdd=accels, kdd=accels)
def test_inverse_dynamics_matches_lagrange_for_any_state(leg, lagrange, h, k, hd, kd, hdd, kdd):
    tau_f, _ = lagrange
    ref = tau_f(h, k, hd, kd, hdd, kdd, *leg_args(leg))
    got = leg.inverse(h, k, hd, kd, hdd, kdd)
    for r, v in zip(ref, got):
        assert abs(v - r) <= 1e-9 * max(1.0, abs(r))


@settings(max_examples=200, deadline=None)
@given(h=any_angle, k=any_angle, hd=rates, kd=rates)
def test_energy_matches_the_lagrangian_energies(leg, lagrange, h, k, hd, kd):
    _, energy_f = lagrange
    t_ref, v_ref = energy_f(h, k, hd, kd, *leg_args(leg))
    t, v = leg.energy(h, k, hd, kd)
    assert t == pytest.approx(t_ref, rel=1e-12, abs=1e-12)
    assert v == pytest.approx(v_ref, rel=1e-12, abs=1e-12)


# (b) ------------------------------------------------------------- the paper's C1, C2
def paper_c1_c2(h, k, hd, kd, hdd, kdd, g):
    """C1 and C2 transcribed literally from the paper (Newton-Euler section), Table 3 numbers."""
    i11, i22, m1, m2, d1, d2, d21 = I11, I22, M1, M2, D1, D2, D21
    c1 = (
        i11 * hdd + i22 * hdd + i22 * kdd + hdd * d1**2 * m1 + hdd * d2**2 * m2 + kdd * d2**2 * m2 + hdd * d21**2 * m2
        + d2 * g * m2 * math.cos(h + k) + d1 * g * m1 * math.cos(h) + d21 * g * m2 * math.cos(h)
        - kd**2 * d2 * d21 * m2 * math.sin(k) + 2 * hdd * d2 * d21 * m2 * math.cos(k) + kdd * d2 * d21 * m2 * math.cos(k)
        - 2 * hd * kd * d2 * d21 * m2 * math.sin(k)
    )
    c2 = i22 * (hdd + kdd) + d2 * m2 * (
        d21 * math.sin(k) * hd**2 + g * math.cos(h + k) + d2 * (hdd + kdd) + hdd * d21 * math.cos(k)
    )
    return c1, c2


@settings(max_examples=300, deadline=None)
@given(h=any_angle, k=any_angle, hd=rates, kd=rates, hdd=accels, kdd=accels)
def test_paper_c1_c2_with_gravity_reversed_reproduce_inverse(leg, h, k, hd, kd, hdd, kdd):
    ref = paper_c1_c2(h, k, hd, kd, hdd, kdd, g=-G)
    got = leg.inverse(h, k, hd, kd, hdd, kdd)
    for r, v in zip(ref, got):
        assert abs(v - r) <= 1e-12 * max(1.0, abs(r))


def test_paper_c1_c2_as_printed_have_the_wrong_gravity_sign(leg):
    # Thigh swung back by 0.1 rad and held at rest: a positive (extending) holding torque is
    # needed against gravity, which pulls it back down. The paper's printed +g says the opposite.
    h, k = HALF_PI + 0.1, 0.0
    got = leg.inverse(h, k, 0.0, 0.0, 0.0, 0.0)
    printed = paper_c1_c2(h, k, 0.0, 0.0, 0.0, 0.0, g=+G)
    assert got[0] > 0.0
    assert printed[0] < 0.0
    assert printed[0] == pytest.approx(-got[0], rel=1e-12)
    assert printed[1] == pytest.approx(-got[1], rel=1e-12)
    assert abs(printed[0] - got[0]) > 1.0  # N m: not a rounding matter
    # the hip holding torque is dV/dth1 = (m1 d1 + m2 (d21 + d2)) g sin(0.1) here
    assert got[0] == pytest.approx((M1 * D1 + M2 * (D21 + D2)) * G * math.sin(0.1), rel=1e-12)


# (c) ------------------------------------------------------------ stable hanging
def test_gravity_vanishes_at_the_hanging_posture(leg):
    g1, g2 = leg.gravity(HALF_PI, 0.0)
    # float pi/2 has cos = 6e-17, so "zero" here means rounding of ~10 N m times that
    assert abs(g1) <= 1e-12 and abs(g2) <= 1e-12
    a1, a2 = leg.forward(HALF_PI, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert abs(a1) <= 1e-12 and abs(a2) <= 1e-12


@settings(max_examples=200, deadline=None)
@given(eps=st.floats(1e-6, 0.6), sign=st.sampled_from([-1.0, 1.0]))
def test_hip_displacement_gives_a_restoring_torque_and_acceleration(leg, eps, sign):
    e = sign * eps
    g1, _ = leg.gravity(HALF_PI + e, 0.0)
    assert math.copysign(1.0, g1) == math.copysign(1.0, e)  # holding torque = dV/dq: restoring force -g
    a1, _ = leg.forward(HALF_PI + e, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert a1 != 0.0 and math.copysign(1.0, a1) == -math.copysign(1.0, e)


@settings(max_examples=200, deadline=None)
@given(eps=st.floats(1e-6, 0.6), sign=st.sampled_from([-1.0, 1.0]))
def test_knee_displacement_gives_a_restoring_torque_and_acceleration(leg, eps, sign):
    e = sign * eps
    _, g2 = leg.gravity(HALF_PI, e)
    assert math.copysign(1.0, g2) == math.copysign(1.0, e)
    _, a2 = leg.forward(HALF_PI, e, 0.0, 0.0, 0.0, 0.0)
    assert a2 != 0.0 and math.copysign(1.0, a2) == -math.copysign(1.0, e)


@settings(max_examples=300, deadline=None)
@given(h=angles_hip, k=angles_knee)
def test_hanging_posture_is_the_minimum_of_the_potential(leg, h, k):
    _, v0 = leg.energy(HALF_PI, 0.0, 0.0, 0.0)
    _, v = leg.energy(h, k, 0.0, 0.0)
    assert v >= v0 - 1e-12
    assert v0 == pytest.approx(-(M1 * D1 + M2 * D21 + M2 * D2) * G, rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(h=any_angle, k=any_angle)
def test_gravity_is_the_gradient_of_the_potential(leg, h, k):
    step = 1e-6
    g1, g2 = leg.gravity(h, k)
    fd1 = (leg.energy(h + step, k, 0, 0)[1] - leg.energy(h - step, k, 0, 0)[1]) / (2 * step)
    fd2 = (leg.energy(h, k + step, 0, 0)[1] - leg.energy(h, k - step, 0, 0)[1]) / (2 * step)
    # |V| < 10 J: rounding eps*10/1e-6 ~ 2e-9, truncation step^2 |V'''| / 6 ~ 1e-11
    assert g1 == pytest.approx(fd1, abs=1e-7)
    assert g2 == pytest.approx(fd2, abs=1e-7)


# (d) ---------------------------------------------------------- energy conservation
def test_free_swing_conserves_energy_over_twenty_seconds(leg):
    def rhs(_t, s):
        a1, a2 = leg.forward(s[0], s[1], s[2], s[3], 0.0, 0.0)
        return [s[2], s[3], a1, a2]

    start = [HALF_PI + 0.6, 1.0, 0.0, 0.0]  # a large displacement, released from rest
    t = np.linspace(0.0, 20.0, 4001)
    sol = solve_ivp(rhs, (0.0, 20.0), start, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t)
    assert sol.success
    kinetic, potential = leg.energy(sol.y[0], sol.y[1], sol.y[2], sol.y[3])
    total = kinetic + potential
    swing = kinetic.max() - kinetic.min()  # energy exchanged between kinetic and potential
    assert swing > 1.0  # J: the leg really swings
    drift = np.max(np.abs(total - total[0]))
    assert drift / swing < 1e-6


# (e) ------------------------------------------------------------------ round trip
@settings(max_examples=300, deadline=None)
@given(h=any_angle, k=any_angle, hd=rates, kd=rates, hdd=accels, kdd=accels)
def test_inverse_then_forward_round_trips(leg, h, k, hd, kd, hdd, kdd):
    tau = leg.inverse(h, k, hd, kd, hdd, kdd)
    a1, a2 = leg.forward(h, k, hd, kd, *tau)
    assert abs(a1 - hdd) <= 1e-9 * max(1.0, abs(hdd))
    assert abs(a2 - kdd) <= 1e-9 * max(1.0, abs(kdd))


# (f) ------------------------------------------------------------------ mass matrix
@settings(max_examples=500, deadline=None)
@given(h=any_angle, k=st.floats(-1e3, 1e3))
def test_mass_matrix_is_symmetric_positive_definite(leg, h, k):
    m11, m12, m22 = leg.mass_matrix(h, k)
    matrix = np.array([[m11, m12], [m12, m22]])
    eig = np.linalg.eigvalsh(matrix)
    assert eig.min() > 0.0
    assert m11 > 0.0
    assert m11 * m22 - m12 * m12 > 0.0
    # M22 is the shank about the knee, by the parallel-axis theorem
    assert m22 == pytest.approx(I22 + M2 * D2**2, rel=1e-15)


@settings(max_examples=300, deadline=None)
@given(k=st.floats(-1e3, 1e3))
def test_mass_matrix_determinant_is_bounded_below_by_the_links(leg, k):
    # det M = kc (ka - kc) - kb^2 cos^2 th2 is least at cos^2 th2 = 1, where it equals
    # I22 (I11 + m1 d1^2 + m2 d21^2) + m2 d2^2 (I11 + m1 d1^2) > 0.
    m11, m12, m22 = leg.mass_matrix(HALF_PI, k)
    det_min = I22 * (I11 + M1 * D1**2 + M2 * D21**2) + M2 * D2**2 * (I11 + M1 * D1**2)
    assert m11 * m22 - m12 * m12 >= det_min * (1.0 - 1e-12)


# (g) ------------------------------------------------------------ arrays vs floats
def test_arrays_and_floats_agree_for_every_term(leg):
    s = random_states(200, seed=7)
    h, k, hd, kd, hdd, kdd = (s[:, i] for i in range(6))
    tau = leg.inverse(h, k, hd, kd, hdd, kdd)
    acc = leg.forward(h, k, hd, kd, tau[0] * 0.5, tau[1] * 0.5)
    mass = leg.mass_matrix(h, k)
    cor = leg.coriolis(h, k, hd, kd)
    grav = leg.gravity(h, k)
    energy = leg.energy(h, k, hd, kd)
    for n in range(len(s)):
        f = tuple(float(v) for v in s[n])
        np.testing.assert_allclose([tau[0][n], tau[1][n]], leg.inverse(*f), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(
            [acc[0][n], acc[1][n]], leg.forward(*f[:4], float(tau[0][n]) * 0.5, float(tau[1][n]) * 0.5),
            rtol=1e-12, atol=1e-11,
        )
        np.testing.assert_allclose([m[n] for m in mass], leg.mass_matrix(f[0], f[1]), rtol=1e-14)
        np.testing.assert_allclose([c[n] for c in cor], leg.coriolis(*f[:4]), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose([g[n] for g in grav], leg.gravity(f[0], f[1]), rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose([e[n] for e in energy], leg.energy(*f[:4]), rtol=1e-13, atol=1e-12)
    assert np.shape(mass[2]) == (200,)  # M22 is constant but broadcast to the input shape


def test_terms_compose_the_inverse_dynamics(leg):
    s = random_states(100, seed=11)
    h, k, hd, kd, hdd, kdd = (s[:, i] for i in range(6))
    m11, m12, m22 = leg.mass_matrix(h, k)
    c1, c2 = leg.coriolis(h, k, hd, kd)
    g1, g2 = leg.gravity(h, k)
    t1, t2 = leg.inverse(h, k, hd, kd, hdd, kdd)
    np.testing.assert_allclose(t1, m11 * hdd + m12 * kdd + c1 + g1, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(t2, m12 * hdd + m22 * kdd + c2 + g2, rtol=1e-12, atol=1e-10)


# (h) -------------------------------------------------------------- point masses
@pytest.mark.parametrize("thigh_extra, shank_extra", [(0.0, 1.5), (2.0, 0.0), (0.7, 0.4)])
def test_point_masses_match_the_lagrangian_with_masses_at_the_coms(leg, lagrange, thigh_extra, shank_extra):
    tau_f, _ = lagrange
    loaded = leg.with_point_masses(thigh_extra, shank_extra)
    args = leg_args(leg, thigh_extra, shank_extra)  # original leg + point masses (no inertia)
    for state in random_states(100, seed=3):
        state = tuple(float(v) for v in state)
        ref = tau_f(*state, *args)
        got = loaded.inverse(*state)
        for r, v in zip(ref, got):
            assert abs(v - r) <= 1e-9 * max(1.0, abs(r))


@settings(max_examples=200, deadline=None)
@given(h=any_angle, k=any_angle, extra=st.floats(0.0, 20.0))
def test_shank_point_mass_adds_its_weight_torque(leg, h, k, extra):
    base = leg.gravity(h, k)
    loaded = leg.with_point_masses(0.0, extra).gravity(h, k)
    # weight m g at d21 u(th1) + d2 u(th1 + th2): dV/dq = -m g (d21 cos th1 + d2 cos(th1 + th2), d2 cos(th1 + th2))
    d1_expected = -extra * G * (D21 * math.cos(h) + D2 * math.cos(h + k))
    d2_expected = -extra * G * D2 * math.cos(h + k)
    assert loaded[0] - base[0] == pytest.approx(d1_expected, abs=1e-10)
    assert loaded[1] - base[1] == pytest.approx(d2_expected, abs=1e-10)


def test_point_masses_leave_the_original_leg_unchanged(leg):
    loaded = leg.with_point_masses(1.0, 2.0)
    assert (loaded.thigh_mass_kg, loaded.shank_mass_kg) == (M1 + 1.0, M2 + 2.0)
    assert (leg.thigh_mass_kg, leg.shank_mass_kg) == (M1, M2)
    assert (loaded.thigh_inertia_kgm2, loaded.shank_inertia_kgm2) == (I11, I22)
