"""Generate the project's default walk, ``default_walk.csv`` (run: python make_default_walk.py).

The default walk is a normative healthy adult walking pattern, not anyone's recording: a few
key points (percent of the gait cycle, clinical flexion angle in degrees) read off the published
normative sagittal-plane curves, joined by a smooth periodic curve and sampled at 100 Hz.

Source approximated: the hip and knee flexion curves for natural-cadence walking of healthy adults
in D. A. Winter, "The Biomechanics and Motor Control of Human Gait: Normal, Elderly and
Pathological", 2nd ed., University of Waterloo Press, 1991 (the same shapes as J. Perry,
"Gait Analysis: Normal and Pathological Function", 1992): hip about +30 deg at initial contact,
extending to about -10 deg near 55 % (just before toe-off), flexing to about +32 deg in late
swing; knee about 5 deg at initial contact, a loading-response peak of about 18 deg at 15 %,
about 5 deg near 40 %, a swing peak of about 62 deg at 72 %, back to about 5 deg at 100 %.
The hip's late-swing peak is kept at 32 deg so that the orthosis angle stays inside the software
range of motion (hip pi/2 +- 0.6 rad, i.e. flexion within +-34 deg; see shared REFERENCE.md).

Smoothing: a periodic cubic spline through the key points, then a least-squares Fourier series
of ``HARMONICS`` harmonics fitted to that spline. The result is band-limited (its top harmonic is
6 / 1.1 s = 5.5 Hz, under the 6 Hz low-pass of motion-lab exports), periodic and infinitely
differentiable, so the replay fit reproduces it exactly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

PERIOD_S = 1.1  # a typical natural-cadence stride (about 109 steps per minute)
RATE_HZ = 100.0
CYCLES = 3  # the file holds 3 whole cycles, starting at initial contact
HARMONICS = 6
DECIMALS = 5  # 1e-5 deg, far below any fit tolerance

# (percent of gait cycle, hip flexion [deg]); 0 % = initial contact of the same foot.
HIP_KEY_POINTS: list[tuple[float, float]] = [
    (0.0, 30.0),
    (10.0, 27.0),
    (20.0, 19.0),
    (30.0, 10.0),
    (40.0, 1.0),
    (50.0, -8.0),
    (55.0, -10.0),
    (62.0, -4.0),
    (70.0, 12.0),
    (80.0, 26.0),
    (88.0, 32.0),
    (95.0, 31.0),
]

# (percent of gait cycle, knee flexion [deg]).
KNEE_KEY_POINTS: list[tuple[float, float]] = [
    (0.0, 5.0),
    (5.0, 11.0),
    (15.0, 18.0),
    (25.0, 13.0),
    (35.0, 7.0),
    (42.0, 5.0),
    (50.0, 8.0),
    (57.0, 22.0),
    (62.0, 38.0),
    (67.0, 54.0),
    (72.0, 62.0),
    (78.0, 55.0),
    (85.0, 36.0),
    (92.0, 15.0),
    (97.0, 5.0),
]

HEADER = "time_s,hip_flexion_deg,knee_flexion_deg"


def fourier_through(points: list[tuple[float, float]], harmonics: int) -> np.ndarray:
    """Coefficients [a0, a1, b1, ..., aH, bH] of a period-1 series following the key points.

    A periodic cubic spline joins the points; the series is the least-squares fit to the spline
    on a dense grid (a direct fit to a dozen points would interpolate them and ring).
    """
    phase = np.array([p / 100.0 for p, _ in points] + [1.0])
    value = np.array([v for _, v in points] + [points[0][1]])
    spline = CubicSpline(phase, value, bc_type="periodic")
    grid = np.linspace(0.0, 1.0, 2000, endpoint=False)
    return np.linalg.lstsq(_design(grid, harmonics), spline(grid), rcond=None)[0]


def _design(phase: np.ndarray, harmonics: int) -> np.ndarray:
    columns = [np.ones_like(phase)]
    for k in range(1, harmonics + 1):
        columns += [np.cos(2.0 * math.pi * k * phase), np.sin(2.0 * math.pi * k * phase)]
    return np.column_stack(columns)


def make_csv_text() -> str:
    """The CSV file's full text (deterministic: the tests regenerate and compare it)."""
    hip_coef = fourier_through(HIP_KEY_POINTS, HARMONICS)
    knee_coef = fourier_through(KNEE_KEY_POINTS, HARMONICS)
    n_samples = int(round(CYCLES * PERIOD_S * RATE_HZ)) + 1  # both ends: 3 whole cycles
    time_s = np.arange(n_samples) / RATE_HZ
    design = _design(time_s / PERIOD_S, HARMONICS)
    hip_deg = design @ hip_coef
    knee_deg = design @ knee_coef
    lines = [HEADER]
    for t, h, k in zip(time_s, hip_deg, knee_deg):
        lines.append(f"{t:.2f},{h:.{DECIMALS}f},{k:.{DECIMALS}f}")
    return "\n".join(lines) + "\n"


def main() -> None:
    out = Path(__file__).with_name("default_walk.csv")
    out.write_text(make_csv_text())
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
