"""Hysteresis cycles of the dynamic test (FORMATS.md dynamic layout): loops, widths, completion,
and the fitted half-width of the project's one hysteresis form.

The test (the paper's section 2): one end of the muscle fixed, the other free or carrying a load;
the pressure goes from zero to a set value and back to zero, linearly, in a cycle time (10 s or
20 s); the contraction is recorded. A file may hold many cycles, loads and cycle times, one after
another, separated by rests at zero pressure.

Segmentation. A cycle is a run of samples whose pressure is above a threshold (5 sigma of the
pressure noise, at least 5 kPa), within a run of constant ``load_kg``. Its start is where the
straight line through its rising ramp (20 % to 80 % of the peak) leaves the baseline pressure, and
its nominal cycle time is twice the ramp's rise time (the paper's cycles rise and fall alike).

Completion. A cycle completed when, at its nominal end (start + cycle time), both the pressure and
the contraction are back within 10 % of their excursion from the state before the cycle: the loop
closed in time. ``pressure_mpa`` should be the muscle's measured pressure; a bench that logs only
its set pressure still gets the verdict from the contraction.

Loop width: at 25, 50 and 75 % of the cycle's peak pressure, the contraction while the pressure
falls minus the contraction while it rises (the median of the samples within 3 % of the level on
each branch); through the static surface F(P, e) it is also a force width
F(P, e_rising) - F(P, e_falling).

The hysteresis model is :func:`controller.sim.effects.hysteresis_force_n`: the muscle's tension is
F(P, e) + H tanh(v / 10 mm/s), v the lengthening speed, so on the bench (tension = m g)

    m g - F(P, e) = H tanh(v / 10 mm/s) + c v  (+ whatever varies smoothly along the cycle).

H is the least-squares solution of that over the ramps of the loaded cycles (10 % to 85 % of the
peak, inside the static surface's fitted range), with a cubic in pressure per cycle absorbing what
the loop's two branches share (the static surface's own error, an end fitting's weight, the load),
so that H is measured by the difference between the branches alone, and a viscous term c v
(a bench speed of 5 to 25 mm/s is where tanh(v / 10 mm/s) is not yet saturated, so a viscous
force would otherwise be read as hysteresis). A free end hangs on the static surface's zero-force
contour, where the surface fitted to a static test is least accurate (its slack points read 0),
so free-end cycles enter the overall fit only when the file has no loaded ones; every load also
gets its own fit. v = -L0 de/dt needs the muscle's rest length L0 (the bench file does not carry
it).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
from scipy.signal import savgol_filter

from controller.sim.effects import HYSTERESIS_VELOCITY_M_S

G_MPS2 = 9.81
COMPLETION_TOLERANCE = 0.10
LEVELS = (0.25, 0.5, 0.75)
LEVEL_BAND = 0.03          # samples within 3 % of the peak pressure of a level
FIT_BAND = (0.10, 0.85)    # the ramps' share of the peak used for the hysteresis fit
MIN_THRESHOLD_MPA = 0.005
VISCOUS = True


class CycleError(ValueError):
    """A dynamic bench file without analysable cycles; one line."""


def noise_sigma(x: np.ndarray) -> float:
    """Robust white-noise level of a smooth signal: MAD of its second differences."""
    if x.size < 5:
        return 0.0
    d2 = np.diff(x, 2)
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6745 / math.sqrt(6.0))


@dataclass
class Cycle:
    load_kg: float
    cycle_s: float
    peak_mpa: float
    start_s: float
    end_s: float
    residual: float
    completed: bool
    cut_short: bool                  # the data (or the next cycle) begin before the nominal end
    widths_contraction: dict = field(default_factory=dict)   # level fraction -> width
    widths_force_n: dict = field(default_factory=dict)
    i_start: int = 0
    i_peak: int = 0
    i_end: int = 0

    @property
    def width_contraction(self) -> float:
        return self.widths_contraction.get(0.5, math.nan)

    @property
    def width_force_n(self) -> float:
        return self.widths_force_n.get(0.5, math.nan)

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("i_start", "i_peak", "i_end"):
            d.pop(k)
        d["widths_contraction"] = {str(k): v for k, v in self.widths_contraction.items()}
        d["widths_force_n"] = {str(k): v for k, v in self.widths_force_n.items()}
        return d


@dataclass
class DynamicAnalysis:
    cycles: list[Cycle]
    hysteresis_n: float | None
    hysteresis_se_n: float | None
    hysteresis_per_load_n: dict
    fit_samples: int
    rest_length_m: float
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "hysteresis": {"cause": "hysteresis", "where": "all", "force_n": self.hysteresis_n,
                           "standard_error_n": self.hysteresis_se_n,
                           "per_load_force_n": {f"{k:g}": v for k, v in self.hysteresis_per_load_n.items()},
                           "fit_samples": self.fit_samples, "rest_length_m": self.rest_length_m},
            "cycles": [c.to_dict() for c in self.cycles],
            "notes": self.notes,
        }


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where mask is true."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)))


def _mean_window(t: np.ndarray, x: np.ndarray, lo: float, hi: float, fallback: int) -> float:
    sel = (t >= lo) & (t <= hi)
    return float(np.mean(x[sel])) if np.any(sel) else float(x[fallback])


def find_cycles(time_s, pressure_mpa, contraction, load_kg) -> list[Cycle]:
    """Segment the file into cycles and judge each one's completion (module docstring)."""
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(pressure_mpa, dtype=float)
    e = np.asarray(contraction, dtype=float)
    m = np.round(np.asarray(load_kg, dtype=float), 3)
    dt = float(np.median(np.diff(t)))
    cycles: list[Cycle] = []
    block_edges = np.flatnonzero(np.diff(m) != 0.0) + 1
    bounds = list(zip(np.concatenate([[0], block_edges]), np.concatenate([block_edges, [t.size]])))
    for b0, b1 in bounds:
        tb, pb, eb = t[b0:b1], p[b0:b1], e[b0:b1]
        if tb.size < 10:
            continue
        sigma = noise_sigma(pb)
        threshold = max(MIN_THRESHOLD_MPA, 5.0 * sigma)
        runs = _runs(pb > threshold)
        # Merge runs split by a noise dip shorter than 0.3 s.
        merged: list[list[int]] = []
        for r0, r1 in runs:
            if merged and tb[r0] - tb[merged[-1][1] - 1] < 0.3:
                merged[-1][1] = r1
            else:
                merged.append([r0, r1])
        runs = [(r0, r1) for r0, r1 in merged if tb[r1 - 1] - tb[r0] >= 1.0 and pb[r0:r1].max() > 3.0 * threshold]
        for k, (r0, r1) in enumerate(runs):
            window = max(3, int(round(0.2 / dt)) | 1)
            ps = savgol_filter(pb[r0:r1], min(window, (r1 - r0) // 2 * 2 - 1), 1, mode="nearest") if r1 - r0 > 5 else pb[r0:r1]
            ip = r0 + int(np.argmax(ps))
            before = (tb >= tb[r0] - 1.0) & (np.arange(tb.size) < r0)
            base_p = float(np.median(pb[before])) if np.any(before) else 0.0
            peak = float(np.max(ps))
            rise = slice(r0, ip + 1)
            frac = (pb[rise] - base_p) / max(peak - base_p, 1e-12)
            sel = (frac >= 0.2) & (frac <= 0.8)
            if np.count_nonzero(sel) >= 3:
                slope, icpt = np.polyfit(tb[rise][sel], pb[rise][sel], 1)
            else:
                slope, icpt = 0.0, 0.0
            if slope > 0.0:
                t_start = (base_p - icpt) / slope
                cycle_s = 2.0 * (peak - base_p) / slope
            else:  # a step, not a ramp: take the threshold crossings
                t_start = float(tb[r0])
                cycle_s = 2.0 * float(tb[ip] - tb[r0])
            t_end = t_start + cycle_s
            next_start = tb[runs[k + 1][0]] if k + 1 < len(runs) else tb[-1]
            cut = t_end > next_start
            t_eval = min(t_end, next_start)
            i_start = int(np.searchsorted(tb, t_start))
            i_end = min(int(np.searchsorted(tb, t_eval)), tb.size - 1)
            p0 = _mean_window(tb, pb, t_start - 0.6, t_start - 0.1, max(i_start - 1, 0))
            e0 = _mean_window(tb, eb, t_start - 0.6, t_start - 0.1, max(i_start - 1, 0))
            p1 = _mean_window(tb, pb, t_eval - 0.1, t_eval + 0.1, i_end)
            e1 = _mean_window(tb, eb, t_eval - 0.1, t_eval + 0.1, i_end)
            seg = slice(max(i_start, 0), i_end + 1)
            e_top = float(np.max(savgol_filter(eb[seg], min(window, (i_end + 1 - i_start) // 2 * 2 - 1), 1,
                                         mode="nearest"))) \
                if i_end + 1 - i_start > 5 else float(np.max(eb[seg]))
            excursion_e = max(e_top - e0, 1e-9)
            residual = max((p1 - p0) / max(peak - p0, 1e-12), (e1 - e0) / excursion_e)
            cycles.append(Cycle(
                load_kg=float(m[b0]), cycle_s=float(cycle_s), peak_mpa=peak, start_s=float(t_start),
                end_s=float(t_end), residual=float(residual), completed=bool(residual < COMPLETION_TOLERANCE and not cut),
                cut_short=bool(cut), i_start=b0 + max(i_start, 0), i_peak=b0 + ip, i_end=b0 + i_end,
            ))
    return cycles


def loop_widths(cycle: Cycle, pressure_mpa, contraction,
                surface: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> None:
    """Fill in the cycle's loop widths at the LEVELS (in place)."""
    p = np.asarray(pressure_mpa, dtype=float)
    e = np.asarray(contraction, dtype=float)
    up = slice(cycle.i_start, cycle.i_peak + 1)
    down = slice(cycle.i_peak, cycle.i_end + 1)
    for q in LEVELS:
        level = q * cycle.peak_mpa
        band = LEVEL_BAND * cycle.peak_mpa
        su = np.abs(p[up] - level) <= band
        sd = np.abs(p[down] - level) <= band
        if np.count_nonzero(su) < 2 or np.count_nonzero(sd) < 2:
            continue
        eu, ed = float(np.median(e[up][su])), float(np.median(e[down][sd]))
        cycle.widths_contraction[q] = ed - eu
        if surface is not None:
            fu, fd = surface(np.array([level, level]), np.array([eu, ed]))
            cycle.widths_force_n[q] = float(fu - fd)


def fit_hysteresis(cycles: list[Cycle], time_s, pressure_mpa, contraction, load_kg,
                   surface: Callable[[np.ndarray, np.ndarray], np.ndarray],
                   rest_length_m: float, pressure_range_mpa: tuple[float, float],
                   contraction_range: tuple[float, float]) -> tuple[float | None, float | None, int]:
    """Least-squares half-width H of the effects.py form (module docstring), its standard error
    and the number of samples used. None when no cycle has usable ramps."""
    t = np.asarray(time_s, dtype=float)
    p = np.asarray(pressure_mpa, dtype=float)
    e = np.asarray(contraction, dtype=float)
    mass = np.asarray(load_kg, dtype=float)
    dt = float(np.median(np.diff(t)))
    window = max(5, int(round(0.4 / dt)) | 1)
    rows_y, rows_phi, rows_p, rows_v = [], [], [], []
    for k, c in enumerate(cycles):
        seg = slice(c.i_start, c.i_end + 1)
        n = c.i_end + 1 - c.i_start
        if n <= window + 2:
            continue
        ps = savgol_filter(p[seg], window, 2, mode="nearest")  # edges are not used below
        es = savgol_filter(e[seg], window, 2, mode="nearest")
        de = savgol_filter(e[seg], window, 2, deriv=1, delta=dt, mode="nearest")
        frac = ps / max(c.peak_mpa, 1e-12)
        idx = np.arange(n)
        use = ((frac >= FIT_BAND[0]) & (frac <= FIT_BAND[1]) & (idx >= window // 2) & (idx < n - window // 2)
               & (ps >= pressure_range_mpa[0]) & (ps <= pressure_range_mpa[1])
               & (es >= contraction_range[0]) & (es <= contraction_range[1]))
        if np.count_nonzero(use) < 20:
            continue
        v = -rest_length_m * de[use]
        imbalance = mass[seg][use] * G_MPS2 - surface(ps[use], es[use])
        rows_y.append(imbalance)
        rows_phi.append(np.tanh(v / HYSTERESIS_VELOCITY_M_S))
        rows_v.append(v)
        rows_p.append(ps[use] / max(c.peak_mpa, 1e-12))
    if not rows_y:
        return None, None, 0
    # Frisch-Waugh: remove each cycle's cubic in pressure from the target and the regressors, then
    # one small least squares for H (and c): the same answer as the full regression, far cheaper.
    ys, xs, nuisance = [], [], 0
    for y_k, phi_k, v_k, q_k in zip(rows_y, rows_phi, rows_v, rows_p):
        basis = np.stack([np.ones_like(q_k), q_k, q_k**2, q_k**3], axis=1)
        qb, _ = np.linalg.qr(basis)
        regressors = np.stack([phi_k, v_k], axis=1) if VISCOUS else phi_k[:, None]
        ys.append(y_k - qb @ (qb.T @ y_k))
        xs.append(regressors - qb @ (qb.T @ regressors))
        nuisance += basis.shape[1]
    y = np.concatenate(ys)
    a = np.concatenate(xs)
    beta, _, rank, _ = np.linalg.lstsq(a, y, rcond=None)
    if rank < a.shape[1]:
        return None, None, int(y.size)
    resid = y - a @ beta
    dof = max(y.size - a.shape[1] - nuisance, 1)
    cov = np.linalg.inv(a.T @ a) * float(resid @ resid) / dof
    return float(beta[0]), float(math.sqrt(max(cov[0, 0], 0.0))), int(y.size)


def analyse_dynamic(time_s, pressure_mpa, contraction, load_kg,
                    surface: Callable[[np.ndarray, np.ndarray], np.ndarray],
                    rest_length_m: float, pressure_range_mpa: tuple[float, float] = (0.0, 0.5),
                    contraction_range: tuple[float, float] = (0.0, 0.3)) -> DynamicAnalysis:
    """Cycles, widths, completion and the fitted half-width (overall and per load)."""
    if not (rest_length_m > 0.0 and math.isfinite(rest_length_m)):
        raise CycleError(f"the muscle's rest length must be positive, got {rest_length_m}")
    cycles = find_cycles(time_s, pressure_mpa, contraction, load_kg)
    if not cycles:
        raise CycleError("no pressure cycles found (no run of samples clearly above the baseline pressure)")
    for c in cycles:
        loop_widths(c, pressure_mpa, contraction, surface)
    args = (time_s, pressure_mpa, contraction, load_kg, surface, rest_length_m, pressure_range_mpa, contraction_range)
    loaded = [c for c in cycles if c.load_kg > 0.0]
    h, se, n = fit_hysteresis(loaded or cycles, *args)
    per_load = {}
    for load in sorted({c.load_kg for c in cycles}):
        hl, _, _ = fit_hysteresis([c for c in cycles if c.load_kg == load], *args)
        if hl is not None:
            per_load[load] = hl
    notes = []
    if loaded and len(loaded) < len(cycles):
        notes.append("the half-width is fitted on the loaded cycles: a free end hangs on the zero-force contour, "
                     "where the static surface is least accurate (slack points); the free end's own fit is listed")
    if h is None:
        notes.append("no cycle has enough ramp samples inside the static surface's range to fit the hysteresis")
    if any(c.cut_short for c in cycles):
        notes.append("some cycles are followed too soon by the next (or the file ends): judged at the cut")
    return DynamicAnalysis(cycles=cycles, hysteresis_n=h, hysteresis_se_n=se, hysteresis_per_load_n=per_load,
                           fit_samples=n, rest_length_m=rest_length_m, notes=notes)
