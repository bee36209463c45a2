"""The PAM model for one muscle at a time: the scalar path of controller/model/pam.py.

The force polynomial, its physical branch and the closed-form pressure inverse, for plain floats
(the control path: six inversions per controller step). pam.py's docstring states the
mathematics; its ``*_array`` functions are the same on numpy arrays, and tests hold the two to
each other. Like geometry_kernel.py, this is plain Python in a C-friendly subset that Cython
compiles at install when a C compiler is there (``pam_kernel.pxd``); without one it runs as is.
"""

import math

COMPILED = not __file__.endswith(".py")

BELOW_REACH, ABOVE_REACH, INVALID_INPUT, EXTRAPOLATED = 1, 2, 4, 8  # PressureFlag's bits
_INF = float("inf")


class PamKernel:
    """The polynomial's nine coefficients, the commanded pressure range and the characterized
    contraction range of one PAM type."""

    def __init__(self, coefficients, pressure_min_mpa, pressure_max_mpa, contraction_max):
        (self.a1, self.a2, self.a3, self.a4, self.a5, self.a6, self.a7, self.a8,
         self.a9) = [float(c) for c in coefficients]
        self.lo = float(pressure_min_mpa)
        self.hi = float(pressure_max_mpa)
        self.contraction_max = float(contraction_max)

    def polynomial(self, x, y):
        """The raw fitted polynomial F(x, y) (may be negative)."""
        return ((self.a1 + y * (self.a3 + y * (self.a6 + y * self.a9)))
                + x * ((self.a2 + y * (self.a5 + y * self.a8)) + x * (self.a4 + self.a7 * y)))

    def force(self, x, y):
        """max(F(x, y), 0)."""
        f = self.polynomial(x, y)
        return f if f > 0.0 else 0.0

    def branch(self, a, b):
        """Pressure interval in the commanded range where A x^2 + B x rises (dF/dx >= 0)."""
        lo = self.lo
        hi = self.hi
        if a > 0.0:  # convex: rising above the vertex
            v = -b / (2.0 * a)
            if v >= hi:  # falling over the whole range (a fit's extrapolation): no branch, vent
                return lo, lo
            return (lo if v < lo else v), hi
        if a < 0.0:  # concave: rising below the vertex
            v = -b / (2.0 * a)
            return lo, (lo if v < lo else (hi if v > hi else v))
        if b >= 0.0:
            return lo, hi
        return lo, lo

    def physical_branch(self, y):
        return self.branch(self.a4 + self.a7 * y, self.a2 + y * (self.a5 + y * self.a8))

    def force_bounds(self, y):
        """Least and greatest force [N] at a contraction (physical branch)."""
        a = self.a4 + self.a7 * y
        b = self.a2 + y * (self.a5 + y * self.a8)
        c = self.a1 + y * (self.a3 + y * (self.a6 + y * self.a9))
        xs, xe = self.branch(a, b)
        fs = c + xs * (b + xs * a)
        fe = c + xe * (b + xe * a)
        return (fs if fs > 0.0 else 0.0), (fe if fe > 0.0 else 0.0)

    def pressure_for_force(self, force_n, y):
        """(pressure [MPa], flag bits) giving ``force_n`` at contraction ``y``: pam.py's
        PamModel.pressure_for_force."""
        lo = self.lo
        hi = self.hi
        if not (-1e300 < y < 1e300) or force_n != force_n:  # NaN or infinite
            return lo, INVALID_INPUT
        flags = EXTRAPOLATED if (y < 0.0 or y > self.contraction_max) else 0
        a = self.a4 + self.a7 * y
        b = self.a2 + y * (self.a5 + y * self.a8)
        c0 = self.a1 + y * (self.a3 + y * (self.a6 + y * self.a9))
        if not (abs(a) < _INF and abs(b) < _INF and abs(c0) < _INF):
            return lo, INVALID_INPUT  # a contraction so large that the polynomial overflows
        c = c0 - force_n
        # Fast path: the "+" root (dF/dx = +sqrt(D) >= 0) lies in the commanded range.
        if force_n > 0.0:
            d = b * b - 4.0 * a * c
            if 0.0 <= d < _INF:  # an overflowed discriminant (huge force) is no root
                s = math.sqrt(d)
                if b >= 0.0:
                    den = b + s
                    x = -2.0 * c / den if den > 0.0 else -1.0
                else:
                    x = (s - b) / (2.0 * a) if a > 0.0 else -1.0
                if lo <= x <= hi:
                    return x, flags
        # Out of the fast path: compare with the reachable force interval on the branch.
        xs, xe = self.branch(a, b)
        fs = self.force(xs, y)
        if force_n <= fs:
            return xs, flags | (BELOW_REACH if force_n < fs else 0)
        fe = self.force(xe, y)
        if force_n >= fe:
            return xe, flags | (ABOVE_REACH if force_n > fe else 0)
        # Reachable but the fast formula missed (rounding at an interval end): bisect the
        # monotone branch, a handful of steps to machine precision.
        for _ in range(80):
            mid = 0.5 * (xs + xe)
            if self.polynomial(mid, y) < force_n:
                xs = mid
            else:
                xe = mid
            if xe - xs <= 1e-15:
                break
        return 0.5 * (xs + xe), flags
