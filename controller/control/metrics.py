"""Tracking metrics of a run: RMSE, delay, ankle-path error, saturation, time to reach a step.

All metrics skip an initial settling interval (``settle_s``, default 1 s): the plant starts at
the reference's first posture and speed with the regulators settled, but the first second still
holds the start-up transient of the filters and of the co-contraction.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from controller.model.kinematics import ankle_path_m
from controller.model.params import Links

DEFAULT_SETTLE_S = 1.0


@dataclass
class TrackingMetrics:
    rmse_hip_rad: float
    rmse_knee_rad: float
    max_error_hip_rad: float
    max_error_knee_rad: float
    delay_hip_s: float
    delay_knee_s: float
    ankle_rmse_m: float  # ankle vs the reference ankle at the same time
    ankle_max_m: float
    ankle_path_deviation_m: float  # RMS distance to the nearest point of the reference path (shape)
    saturation_s: float
    saturation_fraction: float
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def delay_s(reference: np.ndarray, measured: np.ndarray, period_s: float, max_lag_s: float | None = None) -> float:
    """Delay of ``measured`` behind ``reference`` [s] by cross-correlation (positive: lags).

    The lag maximizing the normalized correlation of the mean-removed signals over the overlap,
    searched within +-max_lag_s (default: a quarter of the run), refined by a parabola.
    """
    r = np.asarray(reference, dtype=float) - np.mean(reference)
    m = np.asarray(measured, dtype=float) - np.mean(measured)
    n = len(r)
    if n < 4 or np.std(r) == 0.0 or np.std(m) == 0.0:
        return math.nan
    max_lag = int(min(n // 4, round((max_lag_s if max_lag_s is not None else n * period_s / 4) / period_s)))
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.empty(len(lags))
    for i, lag in enumerate(lags):
        if lag >= 0:
            a, b = r[: n - lag], m[lag:]
        else:
            a, b = r[-lag:], m[: n + lag]
        denom = math.sqrt(float(np.dot(a, a)) * float(np.dot(b, b)))
        corr[i] = float(np.dot(a, b)) / denom if denom > 0 else -np.inf
    j = int(np.argmax(corr))
    shift = 0.0
    if 0 < j < len(lags) - 1:
        y0, y1, y2 = corr[j - 1], corr[j], corr[j + 1]
        den = y0 - 2.0 * y1 + y2
        if den < 0:
            shift = 0.5 * (y0 - y2) / den
    return float((lags[j] + shift) * period_s)


def path_deviation_m(reference_path: np.ndarray, path: np.ndarray) -> float:
    """RMS distance from each point of ``path`` to the reference path (a polyline).

    How well the *shape* of a path is followed, whatever the timing (the paper's ankle figure):
    a path traced exactly but late has zero deviation and a large time-aligned error. For each
    point: the nearest reference vertex (one matrix product per block), then the nearest point
    on the two segments that meet there. A periodic reference needs only one period of vertices.
    """
    ref = np.asarray(reference_path, dtype=float)
    pts = np.asarray(path, dtype=float)
    ref_sq = np.einsum("ij,ij->i", ref, ref)
    block = max(1, 1_000_000 // len(ref))
    best = np.empty(len(pts))
    for start in range(0, len(pts), block):
        chunk = pts[start:start + block]
        # |p - r|^2 = |p|^2 + |r|^2 - 2 p.r: BLAS, not a 3-D temporary.
        j = np.argmin(ref_sq[None, :] - 2.0 * (chunk @ ref.T), axis=1)
        d2 = np.sum((chunk - ref[j]) ** 2, axis=1)
        for k in (j - 1, j):  # the segments (j-1, j) and (j, j+1)
            ok = (k >= 0) & (k + 1 < len(ref))
            a, b = ref[np.clip(k, 0, len(ref) - 2)], ref[np.clip(k + 1, 1, len(ref) - 1)]
            seg = b - a
            length2 = np.maximum(np.sum(seg * seg, axis=1), 1e-300)
            u = np.clip(np.sum((chunk - a) * seg, axis=1) / length2, 0.0, 1.0)
            d2 = np.where(ok, np.minimum(d2, np.sum((chunk - a - u[:, None] * seg) ** 2, axis=1)), d2)
        best[start:start + block] = d2
    return float(np.sqrt(np.mean(best)))


def tracking_metrics(
    time_s: np.ndarray,
    hip_ref_rad: np.ndarray,
    knee_ref_rad: np.ndarray,
    hip_rad: np.ndarray,
    knee_rad: np.ndarray,
    links: Links,
    saturation_mask: np.ndarray | None = None,
    settle_s: float = DEFAULT_SETTLE_S,
    max_lag_s: float | None = None,
    period_samples: int | None = None,
) -> TrackingMetrics:
    """Metrics after ``settle_s``. ``period_samples``: the reference repeats with this many
    samples (the ankle path's shape is then taken from one period of it)."""
    t = np.asarray(time_s, dtype=float)
    keep = t >= t[0] + settle_s
    if np.count_nonzero(keep) < 4:
        keep = np.ones_like(t, dtype=bool)
    period_s = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    e_hip = np.asarray(hip_rad)[keep] - np.asarray(hip_ref_rad)[keep]
    e_knee = np.asarray(knee_rad)[keep] - np.asarray(knee_ref_rad)[keep]
    ref_path = ankle_path_m(links, np.asarray(hip_ref_rad)[keep], np.asarray(knee_ref_rad)[keep])
    path = ankle_path_m(links, np.asarray(hip_rad)[keep], np.asarray(knee_rad)[keep])
    dist = np.linalg.norm(path - ref_path, axis=1)
    one_period = ref_path if period_samples is None else ref_path[: period_samples + 1]
    deviation = path_deviation_m(one_period, path)
    if saturation_mask is not None:
        sat = np.asarray(saturation_mask)[keep] != 0
        sat_fraction = float(np.mean(sat))
        sat_s = float(np.count_nonzero(sat) * period_s)
    else:
        sat_fraction, sat_s = 0.0, 0.0
    return TrackingMetrics(
        rmse_hip_rad=float(np.sqrt(np.mean(e_hip**2))),
        rmse_knee_rad=float(np.sqrt(np.mean(e_knee**2))),
        max_error_hip_rad=float(np.max(np.abs(e_hip))),
        max_error_knee_rad=float(np.max(np.abs(e_knee))),
        delay_hip_s=delay_s(np.asarray(hip_ref_rad)[keep], np.asarray(hip_rad)[keep], period_s, max_lag_s),
        delay_knee_s=delay_s(np.asarray(knee_ref_rad)[keep], np.asarray(knee_rad)[keep], period_s, max_lag_s),
        ankle_rmse_m=float(np.sqrt(np.mean(dist**2))),
        ankle_max_m=float(np.max(dist)),
        ankle_path_deviation_m=deviation,
        saturation_s=sat_s,
        saturation_fraction=sat_fraction,
        samples=int(np.count_nonzero(keep)),
    )


def time_to_reach_s(
    time_s: np.ndarray,
    reference: np.ndarray,
    measured: np.ndarray,
    transition_starts_s: np.ndarray,
    transition_s: float,
    hold_s: float,
    fraction: float = 0.9,
) -> list[float]:
    """Per step transition: time from the reference reaching ``fraction`` of the step to the
    measured angle reaching it (the paper's "time to reach the input", for a shaped step).

    The level before and after each transition is read off the reference; a transition the
    measured angle does not reach within the hold time counts as NaN.
    """
    t = np.asarray(time_s, dtype=float)
    ref = np.asarray(reference, dtype=float)
    meas = np.asarray(measured, dtype=float)
    out: list[float] = []
    for t0 in transition_starts_s:
        before = ref[np.searchsorted(t, t0) - 1] if np.searchsorted(t, t0) > 0 else ref[0]
        after_i = np.searchsorted(t, t0 + transition_s)
        if after_i >= len(t):
            continue
        after = ref[after_i]
        step = after - before
        if abs(step) < 1e-9:
            continue
        level = before + fraction * step
        window = (t >= t0) & (t <= t0 + transition_s + hold_s)
        idx = np.nonzero(window)[0]
        if len(idx) == 0:
            continue
        sign = 1.0 if step > 0 else -1.0
        ref_cross = idx[np.nonzero(sign * (ref[idx] - level) >= 0)[0]]
        meas_cross = idx[np.nonzero(sign * (meas[idx] - level) >= 0)[0]]
        if len(ref_cross) == 0:
            continue
        if len(meas_cross) == 0:
            out.append(math.nan)
            continue
        out.append(float(t[meas_cross[0]] - t[ref_cross[0]]))
    return out
