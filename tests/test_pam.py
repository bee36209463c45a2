"""PAM static model and its closed-form inverse (controller/model/pam.py).

Force polynomial of the paper (equation and Table 2): F = C0(y) + B(y) x + A(y) x^2 with
A = a4 + a7 y, B = a2 + a5 y + a8 y^2, C0 = a1 + a3 y + a6 y^2 + a9 y^3. A PAM cannot push, so
the model force is max(F, 0). The inverse must take the root on the physical branch (dF/dx > 0)
and give a defined, finite, flagged answer for every input.

The property tests run on every surface of the form the model holds: the paper's (the model
core's default) and the surfaces the bench characterization writes (tests/bench_cases.py: the
paper's surface refitted from noisy bench data, a fit linear in pressure, the simulated bench's
chosen fit, and the real Festo muscle's when its data are on the machine). Tests that state a
fact of the paper's fit alone take ``paper_pam``.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from bench_cases import FESTO_ABSENT, festo_cells, fitted_model
from controller.model.pam import PamModel, PressureFlag, describe_flags
from controller.model.params import default_params

# paper Table 2: a1..a9
A1, A2, A3, A4, A5, A6, A7, A8, A9 = (-7.0, 2384.0, -1135.0, -467.0, -12480.0, 8682.0, 4160.0, 13290.0, -15960.0)
P_MAX = 0.5  # MPa, commanded and characterized pressure limit (docs/conventions.md)
Y_MAX = 0.3  # characterized contraction range [0, 0.3]
Y_A_ZERO = 467.0 / 4160.0  # A(y) = a4 + a7 y = 0 here: the textbook formula divides by zero

OK = int(PressureFlag.OK)
BELOW = int(PressureFlag.BELOW_REACH)
ABOVE = int(PressureFlag.ABOVE_REACH)
INVALID = int(PressureFlag.INVALID_INPUT)
EXTRAP = int(PressureFlag.EXTRAPOLATED)
SATURATION_BITS = BELOW | ABOVE | INVALID

# Accuracy of the inverse where the force is reachable: the spec's 1e-6 MPa. A float evaluation
# of F carries ~1e-13 N of rounding; at a slope s the pressure moves by 1e-13 / s, and even at the
# vertex (s -> 0) the error is sqrt(1e-13 N / A) ~ 1e-8 MPa with A ~ 800 N/MPa^2.
INVERSE_TOL_MPA = 1e-6

pressures = st.floats(0.0, P_MAX)
contractions = st.floats(0.0, Y_MAX)
any_float = st.floats(allow_nan=True, allow_infinity=True)
edge_contractions = st.sampled_from(
    [0.0, -0.0, Y_A_ZERO, 0.1123, Y_MAX, -1e-12, 0.3 + 1e-12, -0.5, 0.5, 0.99, 1.0, 2.0, -5.0, 1e3, -1e3,
     1e6, -1e6, 1e101, -1e101, 1e102, -1e102, 1e150, -1e150, 1e300, -1e300, 5e-324, math.inf, -math.inf,
     math.nan]
)
edge_forces = st.sampled_from(
    [0.0, -0.0, 5e-324, -5e-324, 1e-9, 1.0, 60.0, 100.0, 500.0, 1000.0, 1e4, 1e6, 1e300, 1e306, 1.7e308,
     -1.0, -60.0, -1e300, -1.7e308, math.inf, -math.inf, math.nan]
)


SURFACES = [
    pytest.param("paper", id="paper"),
    pytest.param("paper_noise_2-3", id="fit-paper-2-3"),
    pytest.param("paper_noise_1-3", id="fit-paper-1-3"),
    pytest.param("bench_chosen", id="fit-bench"),
    pytest.param("festo_chosen", id="fit-festo",
                 marks=pytest.mark.skipif(festo_cells() is None, reason=FESTO_ABSENT)),
]


@pytest.fixture(scope="module")
def paper_pam():
    return PamModel.from_params(default_params())


@pytest.fixture(scope="module", params=SURFACES)
def pam(request):
    """The model core's surface, then each kind of surface the bench characterization writes."""
    if request.param == "paper":
        return PamModel.from_params(default_params())
    return fitted_model(request.param)


def poly(pam, x, y):
    """The model's polynomial written out term by term (independent of the module)."""
    a1, a2, a3, a4, a5, a6, a7, a8, a9 = pam.coefficients
    return a1 + a2 * x + a3 * y + a4 * x**2 + a5 * x * y + a6 * y**2 + a7 * x**2 * y + a8 * x * y**2 + a9 * y**3


def slope(pam, x, y):
    """dF/dx of the polynomial."""
    _, a2, _, a4, a5, _, a7, a8, _ = pam.coefficients
    return a2 + 2 * a4 * x + a5 * y + 2 * a7 * x * y + a8 * y**2


def branch_mpa(pam, y):
    """Physical branch inside [0, P_MAX], derived here independently: dF/dx = B + 2 A x is linear
    in x, so {x : dF/dx >= 0} is x >= -B/2A (A > 0), x <= -B/2A (A < 0), everything or nothing
    (A = 0, by the sign of B); intersected with [0, P_MAX] (an empty one collapses to 0)."""
    _, a2, _, a4, a5, _, a7, a8, _ = pam.coefficients
    a = a4 + a7 * y
    b = a2 + a5 * y + a8 * y**2
    if a > 0.0:
        v = -b / (2 * a)
        return (max(v, 0.0), P_MAX) if v < P_MAX else (0.0, 0.0)
    if a < 0.0:
        return 0.0, min(max(-b / (2 * a), 0.0), P_MAX)
    return (0.0, P_MAX) if b >= 0.0 else (0.0, 0.0)


def extrap(pam, y):
    """The EXTRAPOLATED bit the model owes a contraction outside its characterized range."""
    return EXTRAP if (y < 0.0 or y > pam.contraction_max) else 0


def overflows(pam, y):
    """A contraction the model cannot evaluate: non-finite, or so large that A, B or C0 overflow.

    Such an input has no meaningful answer (a real contraction is below 1); the defined answer is
    INVALID_INPUT at the vent pressure, the same as for a non-finite contraction.
    """
    a1, a2, a3, a4, a5, a6, a7, a8, a9 = pam.coefficients
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        terms = (a4 + a7 * y, a2 + y * (a5 + y * a8), a1 + y * (a3 + y * (a6 + y * a9)))
    return not all(math.isfinite(t) for t in terms)


# ---------------------------------------------------------------------- force model
def test_model_uses_the_paper_coefficients(paper_pam):
    pam = paper_pam
    assert pam.coefficients == (A1, A2, A3, A4, A5, A6, A7, A8, A9)  # paper Table 2
    assert (pam.pressure_min_mpa, pam.pressure_max_mpa, pam.contraction_max) == (0.0, P_MAX, Y_MAX)


@settings(max_examples=300, deadline=None)
@given(x=pressures, y=contractions)
def test_polynomial_is_the_paper_equation(pam, x, y):
    assert pam.polynomial_n(x, y) == pytest.approx(poly(pam, x, y), rel=1e-12, abs=1e-9)
    assert pam.force_slope_n_per_mpa(x, y) == pytest.approx(slope(pam, x, y), rel=1e-12, abs=1e-9)


def test_force_at_known_points_matches_the_paper_polynomial(paper_pam):
    pam = paper_pam
    # y = 0: F = a1 + a2 x + a4 x^2
    assert pam.force_n(0.5, 0.0) == pytest.approx(-7 + 2384 * 0.5 - 467 * 0.25, abs=1e-9)
    # x = 0, y = 0: a1 = -7 < 0, clamped: a PAM never pushes
    assert pam.polynomial_n(0.0, 0.0) == -7.0
    assert pam.force_n(0.0, 0.0) == 0.0


@settings(max_examples=500, deadline=None)
@given(
    x=st.one_of(pressures, st.floats(-10.0, 10.0)),
    y=st.one_of(contractions, st.floats(-5.0, 5.0)),
)
def test_force_scalar_and_array_agree_and_are_never_negative(pam, x, y):
    f = pam.force_n(x, y)
    fa = pam.force_array(x, y)
    assert f >= 0.0
    assert float(fa) >= 0.0
    assert float(fa) == pytest.approx(f, rel=1e-12, abs=1e-9)
    assert f == pytest.approx(max(poly(pam, x, y), 0.0), rel=1e-9, abs=1e-6)


def test_force_array_broadcasts_and_never_pushes(pam):
    x = np.linspace(-1.0, 1.0, 41)[:, None]
    y = np.linspace(-0.5, 0.8, 53)[None, :]
    f = pam.force_array(x, y)
    assert f.shape == (41, 53)
    assert np.all(f >= 0.0)
    expected = np.array([[pam.force_n(float(a), float(b)) for b in y[0]] for a in x[:, 0]])
    np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-9)


def test_independent_branch_assumption_holds_for_the_paper_fit():
    # For y in [0, 0.3] with A < 0 the vertex lies beyond 0.5 MPa, so the greatest force is at 0.5.
    for y in np.linspace(0.0, Y_MAX, 3001):
        a = A4 + A7 * y
        b = A2 + A5 * y + A8 * y**2
        if a < 0.0:
            assert b > 0.0 and -b / (2 * a) > P_MAX


# ------------------------------------------------------------- inverse: reachable
@settings(max_examples=500, deadline=None)
@given(x=pressures, y=contractions)
def test_pressure_for_force_inverts_the_force_on_the_physical_branch(pam, x, y):
    if not (poly(pam, x, y) > 0.0 and pam.force_slope_n_per_mpa(x, y) > 0.0):
        return  # not a reachable point of the physical branch: covered by the tests below
    p, flags = pam.pressure_for_force(pam.force_n(x, y), y)
    assert abs(p - x) <= INVERSE_TOL_MPA
    assert flags == extrap(pam, y)  # no saturation; extrapolated only beyond the characterized range


@settings(max_examples=300, deadline=None)
@given(x=pressures, y=st.floats(-0.2, 0.6))
def test_pressure_for_force_inverts_with_extrapolated_flag_outside_characterized_range(pam, x, y):
    if not (pam.polynomial_n(x, y) > 0.0 and pam.force_slope_n_per_mpa(x, y) > 0.0):
        return
    p, flags = pam.pressure_for_force(pam.force_n(x, y), y)
    assert abs(p - x) <= INVERSE_TOL_MPA
    assert flags & SATURATION_BITS == 0
    assert flags & EXTRAP == extrap(pam, y)


def test_pressure_for_force_is_exact_at_the_a_equals_zero_contraction(paper_pam):
    # At y = 467/4160 (A = 0) and at the rounded y = 0.1123 the equation is (nearly) linear.
    pam = paper_pam
    for y in (Y_A_ZERO, 0.1123):
        for x in np.linspace(0.05, P_MAX, 46):
            f = pam.force_n(float(x), y)
            assert f > 0.0
            p, flags = pam.pressure_for_force(f, y)
            assert flags == OK
            assert abs(p - x) <= 1e-12


def test_pressure_for_force_is_exact_where_the_surface_is_linear_in_pressure(pam):
    # Where A(y) = a4 + a7 y vanishes (everywhere, for a fit linear in pressure) the textbook
    # formula divides by zero; the model's form must stay exact there.
    _, _, _, a4, _, _, a7, _, _ = pam.coefficients
    if a4 == 0.0 and a7 == 0.0:
        ys = [0.25 * pam.contraction_max, 0.5 * pam.contraction_max, pam.contraction_max]
    elif a7 != 0.0 and 0.0 <= -a4 / a7 <= pam.contraction_max:
        ys = [-a4 / a7, round(-a4 / a7, 4)]
    else:
        pytest.skip("A(y) has no root inside the characterized range of this surface")
    checked = 0
    for y in ys:
        for x in np.linspace(0.05, P_MAX, 46):
            f = pam.force_n(float(x), y)
            if not (f > 0.0 and slope(pam, float(x), y) > 0.0):
                continue
            p, flags = pam.pressure_for_force(f, y)
            assert flags == extrap(pam, y)
            assert abs(p - x) <= 1e-12
            checked += 1
    assert checked >= 20


def test_pressure_for_force_matches_an_independent_root_finder(pam):
    """Cross-check: brentq on the written-out polynomial over the physical branch, 1e-9 MPa."""
    worst = 0.0
    checked = 0
    levels = 0
    for y in np.linspace(0.0, pam.contraction_max, 61):
        y = float(y)
        xs, xe = branch_mpa(pam, y)
        f_lo, f_hi = max(poly(pam, xs, y), 0.0), poly(pam, xe, y)
        if not (xe > xs and f_hi > f_lo):
            continue  # no positive force to reach at this contraction (the muscle is slack)
        levels += 1
        for t in np.linspace(0.01, 0.99, 41):
            f = f_lo + float(t) * (f_hi - f_lo)
            x_ref = brentq(lambda x: poly(pam, x, y) - f, xs, xe, xtol=1e-15, rtol=4 * np.finfo(float).eps,
                           maxiter=200)
            p, flags = pam.pressure_for_force(f, y)
            assert flags == OK
            worst = max(worst, abs(p - x_ref))
            checked += 1
    assert levels >= 50  # the surface gives force over (nearly) its whole characterized range
    assert checked == levels * 41
    assert worst <= 1e-9


# ------------------------------------------------------------ inverse: everything
def expected_flags(pam, force, y):
    """The flag the spec demands, from the reachable interval on the physical branch."""
    if math.isnan(force) or overflows(pam, y):
        return INVALID
    lo, hi = pam.force_bounds_n(y)
    flags = extrap(pam, y)
    if force < lo:
        flags |= BELOW
    elif force > hi:
        flags |= ABOVE
    return flags


@settings(max_examples=500, deadline=None)
@given(force=st.one_of(any_float, edge_forces), y=st.one_of(any_float, edge_contractions))
def test_pressure_for_force_is_always_finite_and_in_the_commanded_range(pam, force, y):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p, flags = pam.pressure_for_force(force, y)
    assert isinstance(p, float)
    assert math.isfinite(p)
    assert 0.0 <= p <= P_MAX
    assert flags & ~int(PressureFlag.BELOW_REACH | ABOVE | INVALID | EXTRAP) == 0
    assert not (flags & BELOW and flags & ABOVE)
    if math.isnan(force) or overflows(pam, y):
        assert (p, flags) == (0.0, INVALID)
    else:
        assert not flags & INVALID


@settings(max_examples=500, deadline=None)
@given(
    force=st.one_of(st.floats(allow_nan=False, allow_infinity=True), edge_forces.filter(lambda f: f == f)),
    y=st.one_of(contractions, st.floats(-2.0, 2.0), st.sampled_from([Y_A_ZERO, 0.1123, 0.0, Y_MAX, -0.5, 1.0])),
)
def test_pressure_for_force_flags_reach_and_saturates_to_the_bound(pam, force, y):
    p, flags = pam.pressure_for_force(force, y)
    assert flags == expected_flags(pam, force, y)
    lo, hi = pam.force_bounds_n(y)
    if flags & ABOVE:
        assert pam.force_n(p, y) == pytest.approx(hi, rel=1e-12, abs=1e-9)  # the greatest force
    elif flags & BELOW:
        assert pam.force_n(p, y) == pytest.approx(lo, rel=1e-12, abs=1e-9)  # the least force
    else:
        # reachable: the returned pressure gives the force (slope-scaled: |dF| <= s |dp|)
        assert pam.force_n(p, y) == pytest.approx(max(force, 0.0), rel=1e-9, abs=1e-6)
        # the physical branch; where the surface has none (falling with pressure everywhere, far
        # outside a fit's range) the defined answer is the vent pressure
        assert pam.force_slope_n_per_mpa(p, y) >= -1e-6 or (branch_mpa(pam, y) == (0.0, 0.0) and p == 0.0)


@settings(max_examples=300, deadline=None)
@given(force=st.floats(max_value=-1e-300, allow_infinity=True), y=st.one_of(contractions, edge_contractions))
def test_negative_force_is_below_reach_at_the_lowest_pressure(pam, force, y):
    # A PAM cannot push: every negative force is below what it gives at its lowest pressure.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p, flags = pam.pressure_for_force(force, y)
    if overflows(pam, y):
        assert flags == INVALID and p == 0.0  # non-finite or overflowing contraction
        return
    assert flags & BELOW
    assert p == pytest.approx(pam.physical_branch_mpa(y)[0], abs=1e-15)


@settings(max_examples=300, deadline=None)
@given(y=contractions, excess=st.floats(1e-6, 1e300))
def test_force_above_the_maximum_is_above_reach_at_the_maximum_force(pam, y, excess):
    xe = branch_mpa(pam, y)[1]  # the greatest force is at the branch's upper end (P_MAX for the paper)
    f_max = pam.force_n(xe, y)
    assert pam.force_bounds_n(y)[1] == pytest.approx(f_max, rel=1e-12, abs=1e-9)
    force = f_max * (1.0 + 1e-9) + excess
    p, flags = pam.pressure_for_force(force, y)
    assert flags == ABOVE | extrap(pam, y)
    assert p == pytest.approx(xe, abs=1e-12)
    assert pam.force_n(p, y) == pytest.approx(pam.force_bounds_n(y)[1], rel=1e-12, abs=1e-9)


def test_greatest_force_of_the_paper_fit_is_at_the_pressure_limit(paper_pam):
    for y in np.linspace(0.0, Y_MAX, 301):
        assert branch_mpa(paper_pam, float(y))[1] == P_MAX


@pytest.mark.parametrize("y", [0.2, 0.25, 0.27, 0.29, Y_A_ZERO, 0.0])
@pytest.mark.parametrize("force", [1e300, 1e305, 1e306, 1e307, 1.7e308, math.inf])
def test_huge_force_is_above_reach_not_a_zero_pressure_root(pam, force, y):
    # Regression: an overflowing discriminant once produced x = -2c/inf = 0 with flag OK.
    p, flags = pam.pressure_for_force(force, y)
    assert flags == ABOVE | extrap(pam, y)
    assert p == pytest.approx(branch_mpa(pam, y)[1], abs=1e-12)


@pytest.mark.parametrize("force", [0.0, 1.0, 60.0, -1.0, math.inf, -math.inf, 1e300])
@pytest.mark.parametrize("y", [math.nan, math.inf, -math.inf])
def test_non_finite_contraction_is_invalid_with_vent_pressure(pam, force, y):
    assert pam.pressure_for_force(force, y) == (0.0, INVALID)


@pytest.mark.parametrize("y", [0.0, 0.1, Y_A_ZERO, 0.3, -1.0, 2.0])
def test_nan_force_is_invalid_with_vent_pressure(pam, y):
    assert pam.pressure_for_force(math.nan, y) == (0.0, INVALID)


def test_describe_flags_names_the_bits():
    assert describe_flags(0) == "ok"
    assert describe_flags(ABOVE | EXTRAP) == "above_reach|extrapolated"


# ------------------------------------------------------------- scalar vs array
def assert_array_matches_scalar(pam, forces, ys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        pa, fa = pam.pressure_for_force_array(forces, ys)
        forces_b, ys_b = np.broadcast_arrays(np.asarray(forces, float), np.asarray(ys, float))
        assert pa.shape == forces_b.shape and fa.shape == forces_b.shape
        for f, y, p_arr, fl_arr in zip(forces_b.ravel(), ys_b.ravel(), pa.ravel(), fa.ravel()):
            p, fl = pam.pressure_for_force(float(f), float(y))
            assert int(fl_arr) == fl, (f, y)
            assert np.isfinite(p_arr)
            assert abs(float(p_arr) - p) <= 1e-12, (f, y)


@settings(max_examples=200, deadline=None)
@given(
    forces=st.lists(st.one_of(any_float, edge_forces, st.floats(-100.0, 1500.0)), min_size=1, max_size=40),
    ys=st.lists(st.one_of(any_float, edge_contractions, contractions), min_size=1, max_size=40),
)
def test_pressure_for_force_array_agrees_with_scalar_elementwise(pam, forces, ys):
    n = min(len(forces), len(ys))
    assert_array_matches_scalar(pam, np.array(forces[:n]), np.array(ys[:n]))


def test_pressure_for_force_array_agrees_with_scalar_on_a_grid_with_edges(pam):
    ys = np.concatenate([np.linspace(-0.1, 0.4, 101), [Y_A_ZERO, 0.1123, math.nan, math.inf, -math.inf, 1e200]])
    forces = np.concatenate([np.linspace(-50.0, 1200.0, 60), [0.0, math.nan, math.inf, -math.inf, 1e306, -1e306]])
    assert_array_matches_scalar(pam, forces[:, None], ys[None, :])


def test_pressure_for_force_array_agrees_with_scalar_on_random_reachable_forces(pam):
    rng = np.random.default_rng(20240611)
    x = rng.uniform(0.0, P_MAX, 5000)
    y = rng.uniform(0.0, pam.contraction_max, 5000)
    f = pam.force_array(x, y)
    assert_array_matches_scalar(pam, f, y)
