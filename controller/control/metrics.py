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


# A joint whose reference or measurement spans less than this has not moved (a nanoradian: far
# below any sensor's resolution, far above floating-point rounding of a constant angle).
STILL_RAD = 1e-9


def delay_s(reference: np.ndarray, measured: np.ndarray, period_s: float, max_lag_s: float | None = None) -> float:
    """Delay of ``measured`` behind ``reference`` [s] by cross-correlation (positive: lags).

    The lag maximizing the normalized correlation of the mean-removed signals over the overlap,
    searched within +-max_lag_s (default: a quarter of the run), refined by a parabola.
    The correlation at every lag comes from one FFT (numpy.fft: no BLAS, whose threads can stall
    a long dot product for seconds on a loaded machine) and the overlap energies from running sums.
    """
    r = np.asarray(reference, dtype=float) - np.mean(reference)
    m = np.asarray(measured, dtype=float) - np.mean(measured)
    n = len(r)
    if n < 4 or np.ptp(reference) <= STILL_RAD or np.ptp(measured) <= STILL_RAD:
        return math.nan  # a signal that does not move has no delay (rounding noise is no motion)
    max_lag = int(min(n // 4, round((max_lag_s if max_lag_s is not None else n * period_s / 4) / period_s)))
    nfft = 1 << int(math.ceil(math.log2(n + max_lag + 1)))
    cross = np.fft.irfft(np.conj(np.fft.rfft(r, nfft)) * np.fft.rfft(m, nfft), nfft)  # sum_i r_i m_(i+l)
    lags = np.arange(-max_lag, max_lag + 1)
    num = cross[lags % nfft]
    cr = np.concatenate(([0.0], np.cumsum(r * r)))  # cr[j] = sum of r^2 over [0, j)
    cm = np.concatenate(([0.0], np.cumsum(m * m)))
    pos = lags >= 0
    a = np.abs(lags)
    # lag >= 0: r over [0, n - lag), m over [lag, n); lag < 0: r over [-lag, n), m over [0, n + lag).
    er = np.where(pos, cr[n - a], cr[n] - cr[a])
    em = np.where(pos, cm[n] - cm[a], cm[n - a])
    return _best_lag_s(num, er, em, lags, period_s)


def _best_lag_s(num: np.ndarray, er: np.ndarray, em: np.ndarray, lags: np.ndarray, period_s: float) -> float:
    """The lag of the largest normalized correlation num / sqrt(er em), refined by a parabola."""
    denom = np.sqrt(np.maximum(er, 0.0) * np.maximum(em, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = np.where(denom > 0, num / np.where(denom > 0, denom, 1.0), -np.inf)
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
    return float(np.sqrt(np.mean(_nearest_d2(np.asarray(reference_path, dtype=float), np.asarray(path, dtype=float)))))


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


# ----------------------------------------------------------------------------- streaming
class _StreamingDelay:
    """The cross-correlation delay of :func:`delay_s`, accumulated block by block.

    Exact (to rounding), in memory bounded by the lag range: per lag l the raw cross sum
    sum x_i y_(i+l) (one FFT per block against the last ``max_lag`` samples), the totals, and the
    first and last ``max_lag`` samples, from which the mean-removed overlap sums of delay_s
    follow at the end. Signals are shifted by their first value (the correlation does not
    depend on it) to keep the cancellation of the mean removal small.
    """

    def __init__(self, max_lag: int) -> None:
        self.L = max(0, int(max_lag))
        self.n = 0
        self.x0 = self.y0 = 0.0
        self.cross = np.zeros(2 * self.L + 1)  # index l + L
        self.sx = self.sy = self.sxx = self.syy = 0.0
        self.first_x = np.zeros(0)
        self.first_y = np.zeros(0)
        self.hist_x = np.zeros(self.L)
        self.hist_y = np.zeros(self.L)
        self.lo = [math.inf, math.inf]
        self.hi = [-math.inf, -math.inf]

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        if len(x) == 0:
            return
        if self.n == 0:
            self.x0, self.y0 = float(x[0]), float(y[0])
        self.lo = [min(self.lo[0], float(x.min())), min(self.lo[1], float(y.min()))]
        self.hi = [max(self.hi[0], float(x.max())), max(self.hi[1], float(y.max()))]
        x = x - self.x0
        y = y - self.y0
        L, B = self.L, len(x)
        if len(self.first_x) < L + 1:
            need = L + 1 - len(self.first_x)
            self.first_x = np.concatenate((self.first_x, x[:need]))
            self.first_y = np.concatenate((self.first_y, y[:need]))
        X = np.concatenate((self.hist_x, x))
        Y = np.concatenate((self.hist_y, y))
        nfft = 1 << int(math.ceil(math.log2(L + 2 * B + 1)))
        fx, fy = np.fft.rfft(X, nfft), np.fft.rfft(Y, nfft)
        # c1[s] = sum_k X[k + s] y[k]: lag l = L - s >= 0 (the later sample y in this block).
        c1 = np.fft.irfft(fx * np.conj(np.fft.rfft(y, nfft)), nfft)[: L + 1]
        # c2[s] = sum_k Y[k + s] x[k]: lag l = -(L - s) < 0 (the later sample x in this block).
        c2 = np.fft.irfft(fy * np.conj(np.fft.rfft(x, nfft)), nfft)[:L]
        self.cross[L:] += c1[::-1]  # l = 0 .. L  <->  s = L .. 0
        self.cross[:L] += c2  # l = -L .. -1  <->  s = 0 .. L-1
        self.sx += float(np.sum(x))
        self.sy += float(np.sum(y))
        self.sxx += float(np.sum(x * x))
        self.syy += float(np.sum(y * y))
        if L:
            self.hist_x = X[-L:]
            self.hist_y = Y[-L:]
        self.n += B

    def delay_s(self, period_s: float, max_lag_s: float) -> float:
        n = self.n
        if n < 4 or self.hi[0] - self.lo[0] <= STILL_RAD or self.hi[1] - self.lo[1] <= STILL_RAD:
            return math.nan  # as delay_s: no motion, no delay
        ml = int(min(n // 4, round(max_lag_s / period_s), self.L))
        lags = np.arange(-ml, ml + 1)
        a = np.abs(lags)
        pos = lags >= 0
        # Prefix sums of the first samples and suffix sums of the last ones (both hold >= ml).
        fx = np.concatenate(([0.0], np.cumsum(self.first_x)))
        fy = np.concatenate(([0.0], np.cumsum(self.first_y)))
        fxx = np.concatenate(([0.0], np.cumsum(self.first_x ** 2)))
        fyy = np.concatenate(([0.0], np.cumsum(self.first_y ** 2)))
        tail_x = self.hist_x[len(self.hist_x) - min(self.L, n):]
        tail_y = self.hist_y[len(self.hist_y) - min(self.L, n):]
        lx = np.concatenate(([0.0], np.cumsum(tail_x[::-1])))  # lx[j] = sum of the last j
        ly = np.concatenate(([0.0], np.cumsum(tail_y[::-1])))
        lxx = np.concatenate(([0.0], np.cumsum(tail_x[::-1] ** 2)))
        lyy = np.concatenate(([0.0], np.cumsum(tail_y[::-1] ** 2)))
        # lag >= 0: x over [0, n - l) (all but the last l), y over [l, n) (all but the first l).
        sx = np.where(pos, self.sx - lx[a], self.sx - fx[a])
        sxx = np.where(pos, self.sxx - lxx[a], self.sxx - fxx[a])
        sy = np.where(pos, self.sy - fy[a], self.sy - ly[a])
        syy = np.where(pos, self.syy - fyy[a], self.syy - lyy[a])
        nl = n - a
        mx, my = self.sx / n, self.sy / n
        num = self.cross[lags + self.L] - my * sx - mx * sy + nl * mx * my
        er = sxx - 2.0 * mx * sx + nl * mx * mx
        em = syy - 2.0 * my * sy + nl * my * my
        return _best_lag_s(num, er, em, lags, period_s)


def _nearest_d2(ref: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Squared distance of each point to the polyline ``ref`` (see path_deviation_m).

    Each point's result depends on that point and ``ref`` only (blocks of a fixed size in
    points), so a path processed piecewise gives the same numbers as processed whole.
    """
    ref_sq = np.einsum("ij,ij->i", ref, ref)
    block = 2048
    best = np.empty(len(pts))
    for start in range(0, len(pts), block):
        chunk = pts[start:start + block]
        # |p - r|^2 = |p|^2 + |r|^2 - 2 p.r: a product over 2 coordinates, not a 3-D temporary.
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
    return best


class StreamingMetrics:
    """:func:`tracking_metrics` computed as a session runs, in memory that does not grow with it.

    Rows (time_s, hip_ref_rad, knee_ref_rad, hip_rad, knee_rad, saturation_mask) are appended
    one by one and processed in blocks of ``block`` rows: sums and maxima for the RMSE, the ankle
    error and the saturation; the ankle path's deviation against one period of the reference
    path (``period_samples + 1`` points, kept once); the delay exactly as :func:`delay_s`
    (:class:`_StreamingDelay`). The numbers equal tracking_metrics' on the same rows to rounding
    (tests/test_metrics.py), with ``period_s`` the control period and ``max_lag_s`` required
    (the lag range bounds the memory). Without ``period_samples`` the reference path is kept
    whole (memory then grows with the run).
    """

    def __init__(self, links: Links, period_s: float, max_lag_s: float, settle_s: float = DEFAULT_SETTLE_S,
                 period_samples: int | None = None, block: int = 4096) -> None:
        self.links = links
        self.period_s = float(period_s)
        self.max_lag_s = float(max_lag_s)
        self.settle_s = float(settle_s)
        self.period_samples = period_samples
        self.block = int(block)
        self._rows: list[tuple] = []
        self._t_first: float | None = None
        self._pre: list[tuple] = []  # rows before the settling time (used only for a very short run)
        self._first_kept: list[tuple] = []
        self.n = 0
        self._se = [0.0, 0.0]
        self._emax = [0.0, 0.0]
        self._ankle_se = 0.0
        self._ankle_max = 0.0
        self._sat = 0
        self._ref_path = np.zeros((0, 2))
        self._ref_complete = False
        self._pending: list[np.ndarray] = []  # ankle points waiting for the reference period
        self._dev_sum = 0.0
        lag = int(round(self.max_lag_s / self.period_s))
        self._delay = (_StreamingDelay(lag), _StreamingDelay(lag))

    def append(self, time_s: float, hip_ref_rad: float, knee_ref_rad: float, hip_rad: float, knee_rad: float,
               saturation_mask: int = 0) -> None:
        row = (time_s, hip_ref_rad, knee_ref_rad, hip_rad, knee_rad, saturation_mask)
        if self._t_first is None:
            self._t_first = time_s
        if time_s < self._t_first + self.settle_s:
            self._pre.append(row)
            return
        if len(self._first_kept) < 4:
            self._first_kept.append(row)
        self._rows.append(row)
        if len(self._rows) >= self.block:
            self._process()

    def _process(self) -> None:
        if not self._rows:
            return
        a = np.asarray(self._rows, dtype=float)
        self._rows = []
        _, h_ref, k_ref, h, k, sat = a.T
        for j, (ref, meas) in enumerate(((h_ref, h), (k_ref, k))):
            e = meas - ref
            self._se[j] += float(np.sum(e * e))
            self._emax[j] = max(self._emax[j], float(np.max(np.abs(e))))
            self._delay[j].add(ref, meas)
        ref_path = ankle_path_m(self.links, h_ref, k_ref)
        path = ankle_path_m(self.links, h, k)
        dist2 = np.sum((path - ref_path) ** 2, axis=1)
        self._ankle_se += float(np.sum(dist2))
        self._ankle_max = max(self._ankle_max, float(np.sqrt(np.max(dist2))))
        self._sat += int(np.count_nonzero(sat != 0))
        self.n += len(a)
        if not self._ref_complete:
            want = None if self.period_samples is None else self.period_samples + 1
            take = ref_path if want is None else ref_path[: max(0, want - len(self._ref_path))]
            self._ref_path = np.concatenate((self._ref_path, take))
            self._pending.append(path)
            if want is not None and len(self._ref_path) >= want:
                self._ref_complete = True
                for pts in self._pending:
                    self._dev_sum += float(np.sum(_nearest_d2(self._ref_path, pts)))
                self._pending = []
        else:
            self._dev_sum += float(np.sum(_nearest_d2(self._ref_path, path)))

    def result(self) -> TrackingMetrics | None:
        """The metrics of everything appended (None when fewer than 4 rows came)."""
        self._process()
        if self.n < 4:
            rows = self._pre + self._first_kept
            if len(rows) < 4:
                return None
            a = np.asarray(rows, dtype=float)
            return tracking_metrics(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], self.links, a[:, 5],
                                    settle_s=self.settle_s, max_lag_s=self.max_lag_s,
                                    period_samples=self.period_samples)
        dev_sum = self._dev_sum
        for pts in self._pending:  # the run ended within the first period: the path so far
            dev_sum += float(np.sum(_nearest_d2(self._ref_path, pts)))
        n, p = self.n, self.period_s
        return TrackingMetrics(
            rmse_hip_rad=math.sqrt(self._se[0] / n),
            rmse_knee_rad=math.sqrt(self._se[1] / n),
            max_error_hip_rad=self._emax[0],
            max_error_knee_rad=self._emax[1],
            delay_hip_s=self._delay[0].delay_s(p, self.max_lag_s),
            delay_knee_s=self._delay[1].delay_s(p, self.max_lag_s),
            ankle_rmse_m=math.sqrt(self._ankle_se / n),
            ankle_max_m=self._ankle_max,
            ankle_path_deviation_m=math.sqrt(dev_sum / n),
            saturation_s=float(self._sat * p),
            saturation_fraction=self._sat / n,
            samples=n,
        )


class StreamingTimeToReach:
    """:func:`time_to_reach_s` for each transition of a square, as the session runs.

    Keeps the last ``window_s`` of rows (a ring of whole rows, at least half a period plus a
    margin), and evaluates each transition once its window (transition + hold) has passed, on
    the same function and the same rows the whole-run evaluation would use.
    """

    def __init__(self, transition_starts_s, transition_s: float, hold_s: float, period_s: float,
                 settle_s: float = DEFAULT_SETTLE_S) -> None:
        from collections import deque

        self.starts = [float(s) for s in transition_starts_s if s >= settle_s]
        self.transition_s, self.hold_s = float(transition_s), float(hold_s)
        self.window_s = self.transition_s + self.hold_s + 4.0 * period_s
        self._rows: deque = deque()
        self._next = 0
        self.out = {"hip": [], "knee": []}

    def append(self, time_s: float, hip_ref_rad: float, knee_ref_rad: float, hip_rad: float, knee_rad: float) -> None:
        rows = self._rows
        rows.append((time_s, hip_ref_rad, knee_ref_rad, hip_rad, knee_rad))
        while rows and rows[0][0] < time_s - self.window_s - 1e-9:
            rows.popleft()
        while self._next < len(self.starts) and time_s > self.starts[self._next] + self.transition_s + self.hold_s:
            self._evaluate(self.starts[self._next], time_s)
            self._next += 1

    def _evaluate(self, t0: float, last_time_s: float) -> None:
        a = np.asarray(self._rows, dtype=float)
        if len(a) == 0 or t0 > last_time_s:
            return
        for j, name in ((1, "hip"), (2, "knee")):
            self.out[name] += time_to_reach_s(a[:, 0], a[:, j], a[:, j + 2], np.array([t0]),
                                              self.transition_s, self.hold_s)

    def finish(self) -> dict[str, list[float]]:
        """Evaluate the transitions whose window the run's end cut short; the per-joint lists."""
        if self._rows:
            last = self._rows[-1][0]
            while self._next < len(self.starts) and self.starts[self._next] <= last:
                self._evaluate(self.starts[self._next], last)
                self._next += 1
        return self.out
