"""The static characterization (controller/analysis/bench/surface.py): the paper's Table 1 and its
choice, from bench data. Oracles: the paper's own polynomial (Table 2) as the truth behind
synthetic bench data, the paper's Table 1 numbers for the choice rule, and the real Festo muscle's
force map for a cross-check on measured data."""

from __future__ import annotations

import numpy as np
import pytest

from bench_cases import FESTO_ABSENT, bench_data, festo_cells, model_of_fit, paper_grid_data
from controller.analysis.bench.model import DEFAULT_MUSCLE, simulate_static
from controller.analysis.bench.surface import (
    MODEL_TERMS, PAPER_COEFFICIENTS, PAPER_DEGREES, PAPER_TABLE1, SurfaceError, SurfaceFit, choose_fit, fit_all,
    fit_surface, model_coefficients, parse_degrees, terms,
)

PAPER_TERMS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (2, 1), (1, 2), (0, 3))  # a1..a9, the equation


def rmse(fits, m, n):
    return next(f.rmse_n for f in fits if (f.m, f.n) == (m, n))


def test_terms_of_the_paper_pair_are_its_equation_in_order():
    assert terms(2, 3) == PAPER_TERMS == MODEL_TERMS
    # MATLAB's polymn: i <= m, j <= n, i + j <= max(m, n)
    for m in range(1, 5):
        for n in range(1, 5):
            expected = {(i, j) for i in range(m + 1) for j in range(n + 1) if i + j <= max(m, n)}
            assert set(terms(m, n)) == expected and len(terms(m, n)) == len(expected)


def fake_fit(m, n, rmse_n):
    e = terms(m, n)
    return SurfaceFit(m, n, e, (0.0,) * len(e), (0.0,) * len(e), rmse_n, rmse_n, 100, (0.0, 0.5), (0.0, 0.3))


def test_the_rule_chooses_the_papers_fit_from_the_papers_table():
    fits = [fake_fit(m, n, r) for m, n, r in PAPER_TABLE1]
    choice = choose_fit(fits)
    assert choice.chosen.label == "2-3"  # the paper's choice, from its own numbers
    assert choice.unrestricted.label == "2-3"
    # a stricter rule (5 %) would go on to 2-4 (10 % better), which the model's form cannot hold
    strict = choose_fit(fits, min_gain=0.05)
    assert strict.unrestricted.label == "2-4"
    assert strict.chosen.label == "2-3" and any("cannot hold" in n for n in strict.notes)


def test_a_pressure_degree_above_two_is_never_chosen():
    fits = [fake_fit(1, 3, 40.0), fake_fit(2, 3, 30.0), fake_fit(3, 3, 5.0)]
    choice = choose_fit(fits)
    assert choice.chosen.m <= 2  # 3-3 is far better but has no closed-form inverse
    assert not fake_fit(3, 3, 1.0).invertible and fake_fit(2, 4, 1.0).invertible


@pytest.mark.parametrize("sigma_n", [5.0, 10.0])
def test_refitting_the_papers_polynomial_recovers_its_coefficients_within_the_noise(sigma_n):
    x, y, f = paper_grid_data(sigma_n, seed=7)
    fit = fit_surface(x, y, f, 2, 3)
    coefficients = np.array(model_coefficients(fit))
    se = np.array(fit.standard_errors)
    # Least-squares standard errors: each coefficient within 4 of them of the truth (a 1-in-16000
    # event per coefficient for Gaussian noise), and the standard errors are those of the noise.
    assert np.all(np.abs(coefficients - np.array(PAPER_COEFFICIENTS)) <= 4.0 * se)
    assert fit.rmse_n == pytest.approx(sigma_n, rel=0.15)
    # The surface itself within the noise over the characterized range.
    gx, gy = np.meshgrid(np.linspace(0, 0.5, 11), np.linspace(0, 0.3, 7))
    truth = sum(a * gx**i * gy**j for a, (i, j) in zip(PAPER_COEFFICIENTS, PAPER_TERMS))
    assert np.max(np.abs(fit.evaluate(gx, gy) - truth)) < 2.0 * sigma_n


@pytest.mark.parametrize("sigma_n", [5.0, 10.0])
def test_degree_ranking_has_the_shape_of_the_papers_table(sigma_n):
    x, y, f = paper_grid_data(sigma_n, seed=8)
    fits = fit_all(x, y, f, PAPER_DEGREES)
    # a large drop from degree 1 to 2 in pressure (the paper: 116 -> 53 N, -54 %) ...
    assert rmse(fits, 2, 1) <= 0.6 * rmse(fits, 1, 1)
    assert rmse(fits, 2, 3) < rmse(fits, 1, 3) and rmse(fits, 2, 4) < rmse(fits, 1, 4)
    # ... a real gain from 2 to 3 in contraction (the paper: 31 -> 21 N, -32 %) ...
    assert rmse(fits, 2, 3) <= 0.75 * rmse(fits, 2, 2)
    # ... and small gains past degree 3 (the paper: 21 -> 19 N, -10 %)
    assert rmse(fits, 2, 4) >= 0.9 * rmse(fits, 2, 3)
    assert choose_fit(fits).chosen.label == "2-3"


def test_the_simulated_bench_is_fitted_to_within_its_friction_and_noise():
    s = simulate_static(seed=4)
    fits = fit_all(s["pressure_mpa"], s["contraction"], s["force_n"], PAPER_DEGREES)
    choice = choose_fit(fits)
    assert choice.chosen.invertible and choice.chosen.model_supported
    # The load cell sees the braid friction (+-H by the direction of the pressure sweep) and 2 N noise:
    # no surface can do better than that scatter; a good one is within twice it.
    floor = np.hypot(DEFAULT_MUSCLE.hysteresis_n, DEFAULT_MUSCLE.load_cell_noise_n)
    assert floor * 0.95 <= choice.chosen.rmse_n <= 2.0 * floor
    assert rmse(fits, 2, 1) <= 0.5 * rmse(fits, 1, 1)


def test_the_written_fit_is_the_model_polynomial():
    x, y, f = paper_grid_data(10.0, seed=9)
    for m, n in [(1, 1), (1, 3), (2, 2), (2, 3)]:
        fit = fit_surface(x, y, f, m, n)
        pam = model_of_fit(fit, bench_data(x, y, f))
        gx, gy = np.meshgrid(np.linspace(0, 0.5, 9), np.linspace(0, 0.3, 9))
        np.testing.assert_allclose([pam.polynomial_n(float(a), float(b)) for a, b in zip(gx.ravel(), gy.ravel())],
                                   fit.evaluate(gx.ravel(), gy.ravel()), rtol=1e-9, atol=1e-6)
    assert model_coefficients(fit_surface(x, y, f, 2, 4)) is None  # y^4 has no place in a1..a9
    assert model_coefficients(fit_surface(x, y, f, 1, 4)) is None


def test_degree_pairs_parse_and_bad_ones_are_refused():
    assert parse_degrees("1-2, 2-3,1-2") == ((1, 2), (2, 3))
    for bad in ("2", "a-b", "0-3", "2-9", ",", "2-3-4"):
        with pytest.raises(SurfaceError):
            parse_degrees(bad)


def test_too_few_points_for_the_degree_is_refused_in_one_line():
    x, y = np.meshgrid([0.1, 0.3, 0.5], np.linspace(0.0, 0.3, 7))
    x, y = x.ravel(), y.ravel()
    f = np.dot(np.stack([x**i * y**j for i, j in PAPER_TERMS], 1), PAPER_COEFFICIENTS)
    with pytest.raises(SurfaceError, match="more than 3 distinct pressures; the file has 3"):
        fit_surface(x, y, f, 3, 1)
    with pytest.raises(SurfaceError, match="its 9 coefficients need at least 10 points, the file has 8"):
        fit_surface(x[:8], y[:8], f[:8], 2, 3)
    fit_surface(x, y, f, 2, 3)  # 21 points, 3 pressures, 7 contractions: enough


# ------------------------------------------------------------- the real Festo muscle
@pytest.fixture(scope="module")
def festo():
    cells = festo_cells()
    if cells is None:
        pytest.skip(FESTO_ABSENT)
    return cells


def test_real_festo_map_fits_sensibly_and_the_chosen_degree_inverts(festo):
    x, y, f = festo
    assert x.size > 100 and set(np.unique(x)) == {0.1, 0.2, 0.3, 0.4, 0.5, 0.6}
    fits = fit_all(x, y, f, PAPER_DEGREES)
    choice = choose_fit(fits)
    fit = choice.chosen
    assert fit.invertible and fit.model_supported
    # Sensible: the paper's chosen fit left 21 N on ~1070 N (2 %); these cells are smoothed,
    # hysteresis-averaged measurements, so a good surface is within 5 % of the largest force.
    assert fit.rmse_n <= 0.05 * f.max()
    # The paper's observations on a real muscle: past contraction degree 3 little is gained, and
    # at degree 3 the second pressure degree still helps. (Unlike the paper's muscle, this one's
    # force is nearly linear in pressure at contraction degree 1: 2-1 and 1-1 tie.)
    assert rmse(fits, 2, 4) >= 0.9 * rmse(fits, 2, 3)
    assert rmse(fits, 2, 3) < 0.9 * rmse(fits, 1, 3)
    # The chosen surface's closed-form inverse gives back the measured pressures (<= 0.5 MPa) from
    # the fitted forces, and the measured forces to within the fit's error.
    keep = x <= 0.5
    pam = model_of_fit(fit, bench_data(x[keep], y[keep], f[keep]))
    p, flags = pam.pressure_for_force_array(fit.evaluate(x[keep], y[keep]), y[keep])
    rising = np.asarray(pam.force_slope_n_per_mpa(x[keep], y[keep])) > 0
    on = rising & (fit.evaluate(x[keep], y[keep]) > 0)
    assert on.mean() > 0.9
    assert np.max(np.abs(p[on] - x[keep][on])) < 1e-9
    p_meas, _ = pam.pressure_for_force_array(f[keep], y[keep])
    slope = np.asarray(pam.force_slope_n_per_mpa(x[keep], y[keep]))
    # pressure error ~ force error / slope: most cells within 3 RMSE worth of pressure
    err = np.abs(p_meas - x[keep])[on] * slope[on]
    assert np.median(err) <= fit.rmse_n * 1.5
