"""Bench data for the tests: the paper's polynomial plus noise, the simulated bench, and the real
Festo force map of /work/shared/data/pam (read here only, for cross-checks; never copied).

Fitted surfaces go through the same path as ``airgait characterize static --write-params``: the
fit, the parameter file text it writes, the validated parameters, then the model's PamModel.
"""

from __future__ import annotations

import csv
from functools import lru_cache
from pathlib import Path

import numpy as np

from controller.analysis.bench import files
from controller.analysis.bench.model import simulate_static
from controller.analysis.bench.surface import PAPER_DEGREES, choose_fit, fit_all, fit_surface, paper_polynomial_n
from controller.analysis.bench.workflow import params_text_for_fit
from controller.model.pam import PamModel
from controller.model.params import params_from_toml

FESTO_DIR = Path("/work/shared/data/pam")
FESTO_MEASURED = FESTO_DIR / "pam_force_map_measured_DF.csv"
# The rows of the map that come from measurement (its README): 0.1 to 0.6 MPa, h from 0 to h0(P).
FESTO_MEASURED_PRESSURES_MPA = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
FESTO_ABSENT = f"the real Festo force map {FESTO_MEASURED} is not on this machine"


def paper_grid_data(sigma_n: float, seed: int, pressures=21, contractions=13):
    """The paper's static test on its own polynomial: a grid over 0..0.5 MPa and 0..0.3, only the
    points where the polynomial is a tension (a PAM cannot push), plus Gaussian load-cell noise."""
    x, y = np.meshgrid(np.linspace(0.0, 0.5, pressures), np.linspace(0.0, 0.3, contractions))
    x, y = x.ravel(), y.ravel()
    f = paper_polynomial_n(x, y)
    taut = f > 0.0
    rng = np.random.default_rng(seed)
    return x[taut], y[taut], f[taut] + rng.normal(0.0, sigma_n, int(taut.sum()))


def bench_data(x, y, f) -> files.BenchData:
    return files.BenchData("test", {"pressure_mpa": np.asarray(x), "contraction": np.asarray(y),
                                    "force_n": np.asarray(f)})


def festo_cells():
    """Measured-derived cells of the Festo map in the static layout (x MPa, y fraction, F N), or None."""
    if not FESTO_MEASURED.exists():
        return None
    with FESTO_MEASURED.open(newline="") as handle:
        rows = list(csv.reader(handle))
    h = np.array([float(v) for v in rows[0][1:]]) / 100.0
    xs, ys, fs = [], [], []
    for row in rows[1:]:
        p = float(row[0])
        if not any(abs(p - q) < 1e-9 for q in FESTO_MEASURED_PRESSURES_MPA):
            continue
        force = np.array([float(v) for v in row[1:]])
        # From h = 0 up to the free contraction h0(P), where the force reaches 0.
        keep = (h >= 0.0) & (force > 0.0)
        xs.append(np.full(int(keep.sum()), p))
        ys.append(h[keep])
        fs.append(force[keep])
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(fs)


def model_of_fit(fit, data: files.BenchData) -> PamModel:
    """The written parameter file of a fit, loaded and validated, as the model uses it."""
    text = params_text_for_fit(fit, data, "test")
    return PamModel.from_params(params_from_toml(text, "fitted"))


@lru_cache(maxsize=None)
def fitted_model(case: str) -> PamModel:
    """Fitted surfaces of several kinds, each as the model loads it from the written file."""
    if case == "paper_noise_2-3":  # the paper's own surface, refitted
        x, y, f = paper_grid_data(10.0, 11)
        return model_of_fit(fit_surface(x, y, f, 2, 3), bench_data(x, y, f))
    if case == "paper_noise_1-3":  # linear in pressure (A = 0 everywhere): the inverse's other form
        x, y, f = paper_grid_data(10.0, 12)
        return model_of_fit(fit_surface(x, y, f, 1, 3), bench_data(x, y, f))
    if case == "bench_chosen":  # the simulated Tondu-Lopez bench, the fit the rule chooses
        s = simulate_static(seed=3)
        data = bench_data(s["pressure_mpa"], s["contraction"], s["force_n"])
        fits = fit_all(s["pressure_mpa"], s["contraction"], s["force_n"], PAPER_DEGREES)
        return model_of_fit(choose_fit(fits).chosen, data)
    if case == "festo_chosen":  # the real muscle
        cells = festo_cells()
        if cells is None:
            raise FileNotFoundError(FESTO_ABSENT)
        x, y, f = cells
        x, y, f = x[x <= 0.5], y[x <= 0.5], f[x <= 0.5]
        fits = fit_all(x, y, f, PAPER_DEGREES)
        return model_of_fit(choose_fit(fits).chosen, bench_data(x, y, f))
    raise KeyError(case)
