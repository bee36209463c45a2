"""PAM static model: the paper's force polynomial and its closed-form pressure inverse.

F(x, y) = a1 + a2 x + a3 y + a4 x^2 + a5 x y + a6 y^2 + a7 x^2 y + a8 x y^2 + a9 y^3
with x the pressure [MPa], y the contraction (l_m - L)/l_m and F the force [N]. Grouped by
powers of the pressure, F = C0(y) + B(y) x + A(y) x^2 with

    A = a4 + a7 y,   B = a2 + a5 y + a8 y^2,   C0 = a1 + a3 y + a6 y^2 + a9 y^3.

A PAM cannot push, so the model force is max(F, 0).

The inverse (pressure for a wanted force at a contraction) takes the root on the *physical
branch*, where force rises with pressure (dF/dx = 2 A x + B >= 0). That is always the
"+ sqrt" root of the paper's formula, evaluated here in a form that stays accurate where
A passes through zero (y = -a4/a7 = 0.1123 for the paper's fit) and where B changes sign.
Every input has a defined answer inside the commanded pressure range, together with flags:

* ``BELOW_REACH``: the wanted force is less than the muscle gives at its lowest physical
  pressure (e.g. a negative force: a PAM cannot push). The lowest pressure is returned.
* ``ABOVE_REACH``: the wanted force needs more than the pressure limit (or is beyond the
  polynomial's maximum). The pressure of the largest reachable force is returned.
* ``INVALID_INPUT``: a NaN force, or a non-finite contraction (or one so large that the
  polynomial overflows). The minimum pressure (vent) is returned.
* ``EXTRAPOLATED``: the contraction lies outside the characterized range [0, y_max].

Where the force falls with pressure over the whole commanded range (no physical branch: possible
only where a fitted surface is extrapolated, never for the paper's fit), the branch collapses to
the minimum pressure (vent), as it already did for a concave or linear falling surface.

Scalar functions (they sit on the control path) run controller/model/pam_kernel.py: plain
Python, compiled at install when a C compiler is there; ``*_array`` functions are the same
mathematics vectorized with numpy. Tests hold the two to each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntFlag
from functools import cached_property

import numpy as np

from controller.model.pam_kernel import PamKernel
from controller.model.params import OrthosisParams


class PressureFlag(IntFlag):
    OK = 0
    BELOW_REACH = 1
    ABOVE_REACH = 2
    INVALID_INPUT = 4
    EXTRAPOLATED = 8


_BELOW = int(PressureFlag.BELOW_REACH)
_ABOVE = int(PressureFlag.ABOVE_REACH)
_INVALID = int(PressureFlag.INVALID_INPUT)
_EXTRAP = int(PressureFlag.EXTRAPOLATED)
SATURATED = _BELOW | _ABOVE | _INVALID
_CHUNK = 4096


@dataclass(frozen=True)
class PamModel:
    """The static force model of one PAM type, with the commanded pressure range."""

    coefficients: tuple[float, ...]
    pressure_min_mpa: float = 0.0
    pressure_max_mpa: float = 0.5
    contraction_max: float = 0.3

    @classmethod
    def from_params(cls, params: OrthosisParams) -> "PamModel":
        return cls(
            coefficients=tuple(float(c) for c in params.pam.coefficients),
            pressure_min_mpa=params.pneumatics.pressure_min_mpa,
            pressure_max_mpa=params.pneumatics.pressure_max_mpa,
            contraction_max=params.pam.characterized_contraction_max,
        )

    @cached_property
    def _scalar(self) -> PamKernel:
        return PamKernel(self.coefficients, self.pressure_min_mpa, self.pressure_max_mpa, self.contraction_max)

    @property
    def scalar(self) -> PamKernel:
        """The scalar kernel itself (controller/model/pam_kernel.py: ``force``, ``force_bounds``,
        ``pressure_for_force`` ... on plain floats): the same functions as this class's scalar
        methods, without their call in between (the controllers' per-period path)."""
        return self._scalar

    def __getstate__(self) -> dict:  # pickled without the kernel object (rebuilt on use)
        return {k: v for k, v in self.__dict__.items() if k != "_scalar"}

    # ----------------------------------------------------------------- force model
    def polynomial_n(self, pressure_mpa: float, contraction: float) -> float:
        """The raw fitted polynomial F(x, y) (may be negative; not clamped)."""
        return self._scalar.polynomial(pressure_mpa, contraction)

    def force_n(self, pressure_mpa: float, contraction: float) -> float:
        """Model force [N] of a muscle at a pressure and contraction; never negative."""
        return self._scalar.force(pressure_mpa, contraction)

    def force_array(self, pressure_mpa, contraction) -> np.ndarray:
        a1, a2, a3, a4, a5, a6, a7, a8, a9 = self.coefficients
        x = np.asarray(pressure_mpa, dtype=float)
        y = np.asarray(contraction, dtype=float)
        f = (a1 + y * (a3 + y * (a6 + y * a9))) + x * ((a2 + y * (a5 + y * a8)) + x * (a4 + a7 * y))
        return np.maximum(f, 0.0)

    def force_slope_n_per_mpa(self, pressure_mpa, contraction):
        """dF/dx: positive on the physical branch."""
        _, a2, _, a4, a5, _, a7, a8, _ = self.coefficients
        y = contraction
        return 2.0 * (a4 + a7 * y) * pressure_mpa + (a2 + y * (a5 + y * a8))

    # --------------------------------------------------------------- branch limits
    def physical_branch_mpa(self, contraction: float) -> tuple[float, float]:
        """Pressure interval within the commanded range on which force rises with pressure."""
        return self._scalar.physical_branch(contraction)

    def force_bounds_n(self, contraction: float) -> tuple[float, float]:
        """Least and greatest force [N] the muscle can give at a contraction (physical branch)."""
        return self._scalar.force_bounds(contraction)

    def force_bounds_array(self, contraction) -> tuple[np.ndarray, np.ndarray]:
        xs, xe = self._branch_array(np.asarray(contraction, dtype=float))
        return self.force_array(xs, contraction), self.force_array(xe, contraction)

    def _branch_array(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, a2, _, a4, a5, _, a7, a8, _ = self.coefficients
        lo, hi = self.pressure_min_mpa, self.pressure_max_mpa
        a = a4 + a7 * y
        b = a2 + y * (a5 + y * a8)
        with np.errstate(divide="ignore", invalid="ignore"):
            v_raw = -b / (2.0 * a)
            v = np.clip(v_raw, lo, hi)
        none = (a > 0.0) & (v_raw >= hi)  # falling over the whole range: no branch, vent
        xs = np.where((a > 0.0) & ~none, v, lo)
        xe = np.where(a < 0.0, v, np.where(((a == 0.0) & (b < 0.0)) | none, lo, hi))
        return xs, xe

    # ------------------------------------------------------------------- inverse
    def pressure_for_force(self, force_n: float, contraction: float) -> tuple[float, int]:
        """Pressure [MPa] giving ``force_n`` at ``contraction``, and PressureFlag bits.

        Always returns a finite pressure within [pressure_min_mpa, pressure_max_mpa].
        """
        return self._scalar.pressure_for_force(force_n, contraction)

    def pressure_for_force_array(self, force_n, contraction) -> tuple[np.ndarray, np.ndarray]:
        """Vectorized :meth:`pressure_for_force`: (pressure_mpa, flags) arrays.

        The fast path (the "+" root inside the pressure range, as in the scalar version) runs on
        every element; the full case analysis only on the elements it does not settle.
        """
        f, y = np.broadcast_arrays(np.asarray(force_n, dtype=float), np.asarray(contraction, dtype=float))
        shape = f.shape
        f, y = f.ravel(), y.ravel()
        p = np.empty(f.size)
        ok = np.empty(f.size, dtype=bool)
        # Blocks small enough for the temporaries to stay in cache (~2x faster on 6e5 elements).
        for start in range(0, f.size, _CHUNK):
            stop = start + _CHUNK
            p[start:stop], ok[start:stop] = self._fast_block(f[start:stop], y[start:stop])
        flags = np.where((y < 0.0) | (y > self.contraction_max), _EXTRAP, 0).astype(np.int64)
        rest = ~ok
        if np.any(rest):
            p[rest], flags[rest] = self._pressure_for_force_cases(f[rest], y[rest])
        return p.reshape(shape), flags.reshape(shape)

    def _fast_block(self, f: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The "+" root and whether it settles the element (as the scalar fast path)."""
        a1, a2, a3, a4, a5, a6, a7, a8, a9 = self.coefficients
        with np.errstate(all="ignore"):
            a = a4 + a7 * y
            b = a2 + y * (a5 + y * a8)
            c = a1 + y * (a3 + y * (a6 + y * a9)) - f
            d = b * b - 4.0 * a * c
            s = np.sqrt(d)  # NaN where d < 0: such elements fail the checks below
            x = np.where(b >= 0.0, -2.0 * c / (b + s), (s - b) / (2.0 * a))
            ok = (f > 0.0) & (d < np.inf) & (x >= self.pressure_min_mpa) & (x <= self.pressure_max_mpa)
        return x, ok

    def _pressure_for_force_cases(self, f: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every case of :meth:`pressure_for_force`, vectorized (1-D arrays)."""
        a1, a2, a3, a4, a5, a6, a7, a8, a9 = self.coefficients
        lo = self.pressure_min_mpa
        invalid = np.isnan(f) | ~np.isfinite(y)
        with np.errstate(over="ignore", invalid="ignore"):  # the polynomial overflows: invalid
            yc = np.where(invalid, 0.0, y)
            invalid |= ~(np.isfinite(a4 + a7 * yc) & np.isfinite(a2 + yc * (a5 + yc * a8))
                         & np.isfinite(a1 + yc * (a3 + yc * (a6 + yc * a9))))
        ys = np.where(invalid, 0.0, y)
        fs_ = np.where(invalid, 0.0, f)
        flags = np.where((ys < 0.0) | (ys > self.contraction_max), _EXTRAP, 0).astype(np.int64)
        a = a4 + a7 * ys
        b = a2 + ys * (a5 + ys * a8)
        c = a1 + ys * (a3 + ys * (a6 + ys * a9)) - fs_
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            d = b * b - 4.0 * a * c
            s = np.sqrt(np.maximum(d, 0.0))
            den = b + s
            x_pos = np.where(den > 0.0, -2.0 * c / np.where(den > 0.0, den, 1.0), -1.0)
            x_neg = np.where(a > 0.0, (s - b) / np.where(a > 0.0, 2.0 * a, 1.0), -1.0)
            x = np.where(b >= 0.0, x_pos, x_neg)
        xs, xe = self._branch_array(ys)
        f_lo = self.force_array(xs, ys)
        f_hi = self.force_array(xe, ys)
        below = fs_ <= f_lo
        above = ~below & (fs_ >= f_hi)
        inside = ~below & ~above
        fast_ok = inside & (d >= 0.0) & np.isfinite(x) & (x >= xs) & (x <= xe)
        # Rare rounding misses at an interval end: a vectorized bisection on those only.
        miss = inside & ~fast_ok
        if np.any(miss):
            lo_b, hi_b = xs[miss].copy(), xe[miss].copy()
            ym, fm = ys[miss], fs_[miss]
            for _ in range(60):
                mid = 0.5 * (lo_b + hi_b)
                low = self.force_array(mid, ym) < fm
                lo_b = np.where(low, mid, lo_b)
                hi_b = np.where(low, hi_b, mid)
            x = x.copy()
            x[miss] = 0.5 * (lo_b + hi_b)
        p = np.where(below, xs, np.where(above, xe, x))
        flags |= np.where(below & (fs_ < f_lo), _BELOW, 0)
        flags |= np.where(above & (fs_ > f_hi), _ABOVE, 0)
        p = np.where(invalid, lo, p)
        flags = np.where(invalid, _INVALID, flags)
        return p, flags


def describe_flags(flags: int) -> str:
    """Human-readable names of PressureFlag bits ('ok' for none)."""
    if not flags:
        return "ok"
    return "|".join(f.name.lower() for f in PressureFlag if f and flags & f)
