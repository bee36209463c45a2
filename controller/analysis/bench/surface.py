"""Polynomial force surfaces of a PAM: fit, degree sensitivity, the paper's choice.

A surface of degree pair (m, n) ("degree of pressure m, degree of contraction n", the paper's
Table 1 and MATLAB's ``polymn`` that the paper's fit follows) is

    F(x, y) = sum of c_ij x^i y^j   over  i <= m,  j <= n,  i + j <= max(m, n),

with x the pressure [MPa], y the contraction [-], F the force [N]. The terms are ordered by total
degree, then by falling power of x: for (2, 3) that is 1, x, y, x^2, xy, y^2, x^2 y, x y^2, y^3,
exactly the paper's a1..a9 (its equation and Table 2).

RMSE, as in the paper's table (MATLAB's goodness of fit): sqrt(SSE / (N - p)), N points and p
coefficients; it stops falling once the surface explains everything but the scatter.

Which fits invert in closed form: pressure degree m <= 2 (a quadratic in x at each y). Which the
model can use: the model's polynomial (controller/model/pam.py) is the paper's nine-term form, so
every pair with m <= 2 and n <= 3 embeds exactly (its terms are a subset of the nine; the others
are zero). Pairs with n >= 4 are fitted and tabulated but cannot be written into a parameter file
(see :func:`model_coefficients`).

The choice (:func:`choose_fit`), the paper's reasoning made a rule: a fit is *sufficient* when no
fitted pair that contains its terms (m' >= m and n' >= n) lowers the RMSE by more than
``min_gain`` (default 15 %: the paper stopped at (2, 3) because (2, 4) gained 10 %, and went past
(2, 2) and (1, 3), which (2, 3) improves by 32 % and 34 %). Among the sufficient fits that invert
in closed form (and that the model supports, for the one written), the one with the fewest
coefficients is chosen; ties go to the lower pressure degree, then the lower contraction degree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

import numpy as np

# The paper's Table 1 (degree of x, degree of y, RMSE [N]) and Table 2 (a1..a9).
PAPER_TABLE1: tuple[tuple[int, int, float], ...] = (
    (1, 1, 116.0), (2, 1, 53.0), (2, 2, 31.0), (2, 3, 21.0), (2, 4, 19.0), (1, 2, 43.0), (1, 3, 32.0), (1, 4, 29.0),
)
PAPER_DEGREES: tuple[tuple[int, int], ...] = tuple((m, n) for m, n, _ in PAPER_TABLE1)
PAPER_COEFFICIENTS: tuple[float, ...] = (-7.0, 2384.0, -1135.0, -467.0, -12480.0, 8682.0, 4160.0, 13290.0, -15960.0)
PAPER_PAIR = (2, 3)
MAX_DEGREE = 6
DEFAULT_MIN_GAIN = 0.15
INVERTIBLE_PRESSURE_DEGREE = 2  # a quadratic in pressure: closed-form inverse


class SurfaceError(ValueError):
    """A fit that cannot be made (too few points, too few distinct levels); one line."""


def terms(m: int, n: int) -> tuple[tuple[int, int], ...]:
    """Exponents (i, j) of x^i y^j of the degree pair (m, n), in the paper's (MATLAB's) order."""
    if not (1 <= m <= MAX_DEGREE and 1 <= n <= MAX_DEGREE):
        raise SurfaceError(f"degree pair {m}-{n}: degrees must be 1 to {MAX_DEGREE}")
    top = max(m, n)
    return tuple((i, t - i) for t in range(top + 1) for i in range(min(t, m), max(0, t - n) - 1, -1))


MODEL_TERMS: tuple[tuple[int, int], ...] = terms(*PAPER_PAIR)


def label(m: int, n: int) -> str:
    return f"{m}-{n}"


def term_name(i: int, j: int) -> str:
    parts = [p for p in (("x" if i == 1 else f"x^{i}") if i else "", ("y" if j == 1 else f"y^{j}") if j else "") if p]
    return " ".join(parts) or "1"


def parse_degrees(text: str) -> tuple[tuple[int, int], ...]:
    """``"1-2,2-3"`` -> ((1, 2), (2, 3)); one-line SurfaceError naming a bad item."""
    pairs: list[tuple[int, int]] = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        head, sep, tail = item.partition("-")
        try:
            m, n = int(head), int(tail)
        except ValueError:
            raise SurfaceError(f"degree pair '{item}' is not of the form PRESSURE-CONTRACTION, e.g. 2-3") from None
        if not sep:
            raise SurfaceError(f"degree pair '{item}' is not of the form PRESSURE-CONTRACTION, e.g. 2-3")
        terms(m, n)  # range check
        if (m, n) not in pairs:
            pairs.append((m, n))
    if not pairs:
        raise SurfaceError(f"no degree pairs in '{text}'")
    return tuple(pairs)


def design_matrix(pressure_mpa, contraction, exponents: Sequence[tuple[int, int]]) -> np.ndarray:
    x = np.asarray(pressure_mpa, dtype=float)
    y = np.asarray(contraction, dtype=float)
    return np.stack([x**i * y**j for i, j in exponents], axis=-1)


@dataclass(frozen=True)
class SurfaceFit:
    """One least-squares fit of a degree pair."""

    m: int
    n: int
    exponents: tuple[tuple[int, int], ...]
    coefficients: tuple[float, ...]
    standard_errors: tuple[float, ...]
    rmse_n: float            # sqrt(SSE / (N - p)), the paper's table
    residual_rms_n: float    # sqrt(SSE / N)
    n_points: int
    pressure_range_mpa: tuple[float, float]
    contraction_range: tuple[float, float]

    @property
    def label(self) -> str:
        return label(self.m, self.n)

    @property
    def n_coefficients(self) -> int:
        return len(self.exponents)

    @property
    def invertible(self) -> bool:
        """Quadratic (or linear) in pressure: the pressure inverse is closed form."""
        return self.m <= INVERTIBLE_PRESSURE_DEGREE

    @property
    def model_supported(self) -> bool:
        return model_coefficients(self) is not None

    def evaluate(self, pressure_mpa, contraction) -> np.ndarray:
        return design_matrix(pressure_mpa, contraction, self.exponents) @ np.asarray(self.coefficients)

    def coefficient(self, i: int, j: int) -> float:
        return dict(zip(self.exponents, self.coefficients)).get((i, j), 0.0)

    def to_dict(self) -> dict:
        return {
            "degree_pressure": self.m, "degree_contraction": self.n, "rmse_n": self.rmse_n,
            "residual_rms_n": self.residual_rms_n, "n_points": self.n_points,
            "invertible": self.invertible, "model_supported": self.model_supported,
            "terms": [term_name(i, j) for i, j in self.exponents],
            "coefficients": list(self.coefficients), "standard_errors": list(self.standard_errors),
        }


def check_fittable(pressure_mpa, contraction, m: int, n: int) -> None:
    """Refuse, in one line, a degree pair the points cannot determine."""
    x = np.asarray(pressure_mpa, dtype=float)
    y = np.asarray(contraction, dtype=float)
    p = len(terms(m, n))
    if x.size <= p:
        raise SurfaceError(
            f"too few points for degree {m}-{n}: its {p} coefficients need at least {p + 1} points, the file has {x.size}")
    # A polynomial of degree m in x is determined only by more than m distinct pressures.
    levels_x = np.unique(np.round(x, 6)).size
    levels_y = np.unique(np.round(y, 6)).size
    if levels_x <= m:
        raise SurfaceError(f"degree {m}-{n} needs more than {m} distinct pressures; the file has {levels_x}")
    if levels_y <= n:
        raise SurfaceError(f"degree {m}-{n} needs more than {n} distinct contractions; the file has {levels_y}")


def fit_surface(pressure_mpa, contraction, force_n, m: int, n: int) -> SurfaceFit:
    """Least squares of the (m, n) surface (numpy's SVD solver on scaled columns)."""
    check_fittable(pressure_mpa, contraction, m, n)
    x = np.asarray(pressure_mpa, dtype=float)
    y = np.asarray(contraction, dtype=float)
    f = np.asarray(force_n, dtype=float)
    exponents = terms(m, n)
    # Scale x and y to about unit range so that the columns are comparable (conditioning).
    sx = max(float(np.max(np.abs(x))), 1e-12)
    sy = max(float(np.max(np.abs(y))), 1e-12)
    a = design_matrix(x / sx, y / sy, exponents)
    scaled, _, rank, _ = np.linalg.lstsq(a, f, rcond=None)
    if rank < len(exponents):
        raise SurfaceError(f"degree {m}-{n} cannot be fitted: the points do not determine its {len(exponents)} "
                           f"coefficients (rank {rank})")
    scale = np.array([sx**i * sy**j for i, j in exponents])
    coefficients = scaled / scale
    residual = f - a @ scaled
    sse = float(residual @ residual)
    dof = x.size - len(exponents)
    sigma2 = sse / dof
    # Standard errors: sigma^2 (A^T A)^-1 on the scaled columns, mapped back.
    cov = np.linalg.pinv(a.T @ a) * sigma2
    standard_errors = np.sqrt(np.maximum(np.diag(cov), 0.0)) / scale
    return SurfaceFit(
        m=m, n=n, exponents=exponents, coefficients=tuple(float(c) for c in coefficients),
        standard_errors=tuple(float(s) for s in standard_errors), rmse_n=math.sqrt(sigma2),
        residual_rms_n=math.sqrt(sse / x.size), n_points=int(x.size),
        pressure_range_mpa=(float(x.min()), float(x.max())), contraction_range=(float(y.min()), float(y.max())),
    )


def fit_all(pressure_mpa, contraction, force_n, pairs: Iterable[tuple[int, int]],
            progress: Callable[[int, int, int, int], None] | None = None) -> list[SurfaceFit]:
    """Fit every pair, in the order given; ``progress(k, total, m, n)`` before each fit."""
    pairs = list(pairs)
    for m, n in pairs:  # refuse up front, before any long work
        check_fittable(pressure_mpa, contraction, m, n)
    fits = []
    for k, (m, n) in enumerate(pairs, start=1):
        if progress is not None:
            progress(k, len(pairs), m, n)
        fits.append(fit_surface(pressure_mpa, contraction, force_n, m, n))
    return fits


def model_coefficients(fit: SurfaceFit) -> tuple[float, ...] | None:
    """The fit as the model's nine coefficients a1..a9 (zeros for absent terms), or None when it
    has a term the model's polynomial lacks (pressure degree > 2 or contraction degree > 3)."""
    index = {e: k for k, e in enumerate(MODEL_TERMS)}
    out = [0.0] * len(MODEL_TERMS)
    for e, c in zip(fit.exponents, fit.coefficients):
        if e not in index:
            return None
        out[index[e]] = float(c)
    return tuple(out)


@dataclass(frozen=True)
class Choice:
    """The fit chosen the paper's way, and why."""

    chosen: SurfaceFit | None           # sufficient, invertible and supported by the model
    unrestricted: SurfaceFit | None     # the rule among invertible fits, supported by the model or not
    min_gain: float
    sufficient: tuple[str, ...]         # labels of the sufficient fits
    notes: tuple[str, ...] = field(default_factory=tuple)


def _gain(base: SurfaceFit, other: SurfaceFit) -> float:
    return 1.0 - other.rmse_n / base.rmse_n if base.rmse_n > 0 else 0.0


def is_sufficient(fit: SurfaceFit, fits: Sequence[SurfaceFit], min_gain: float) -> bool:
    """No fitted pair containing this one's terms lowers the RMSE by more than ``min_gain``."""
    return all(_gain(fit, o) <= min_gain for o in fits if o.m >= fit.m and o.n >= fit.n and o is not fit)


def choose_fit(fits: Sequence[SurfaceFit], min_gain: float = DEFAULT_MIN_GAIN) -> Choice:
    """The paper's choice among ``fits`` (see the module docstring for the rule)."""
    if not 0.0 <= min_gain < 1.0:
        raise SurfaceError(f"min_gain must be in [0, 1), got {min_gain}")
    sufficient = [f for f in fits if is_sufficient(f, fits, min_gain)]

    def simplest(candidates):
        return min(candidates, key=lambda f: (f.n_coefficients, f.m, f.n), default=None)

    unrestricted = simplest([f for f in sufficient if f.invertible])
    chosen = simplest([f for f in sufficient if f.invertible and f.model_supported])
    notes: list[str] = []
    if chosen is None:
        # Nothing sufficient in the model's form: take the best the model supports, and say so.
        supported = [f for f in fits if f.invertible and f.model_supported]
        if supported:
            best = min(supported, key=lambda f: (f.rmse_n, f.n_coefficients))
            chosen = best
            notes.append(f"no fit the model supports is sufficient by the {100 * min_gain:.0f} % rule; "
                         f"the best it supports is {best.label} (RMSE {best.rmse_n:.1f} N)")
        else:
            notes.append("no fitted pair is invertible in closed form and supported by the model "
                         "(pressure degree <= 2, contraction degree <= 3): nothing to write")
    if unrestricted is not None and chosen is not None and unrestricted is not chosen:
        notes.append(f"the rule would choose {unrestricted.label} (RMSE {unrestricted.rmse_n:.1f} N vs "
                     f"{chosen.rmse_n:.1f} N), which the model's nine-term polynomial cannot hold; {chosen.label} "
                     "is written")
    if not any(f.invertible for f in fits):
        notes.append("every fitted pair has pressure degree > 2: none inverts in closed form")
    return Choice(chosen=chosen, unrestricted=unrestricted, min_gain=min_gain,
                  sufficient=tuple(f.label for f in sufficient), notes=tuple(notes))


def paper_polynomial_n(pressure_mpa, contraction, coefficients: Sequence[float] = PAPER_COEFFICIENTS) -> np.ndarray:
    """The paper's nine-term polynomial (its equation), for data generation and comparison."""
    return design_matrix(pressure_mpa, contraction, MODEL_TERMS) @ np.asarray(coefficients, dtype=float)
