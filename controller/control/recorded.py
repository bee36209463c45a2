"""Recorded-walk trajectory: a motion-lab recording replayed as a smooth periodic reference.

Pipeline (each step is a function, so a user can inspect what the replay is built from):

1. ``read_recording(path)`` reads the "Recorded trajectory" CSV of shared FORMATS.md (``time_s``
   and ``hip_flexion_deg``/``knee_flexion_deg`` or their ``_rad`` forms, clinical convention, any
   rate, any column order) and converts to the orthosis convention of docs/conventions.md:
   hip_rad = pi/2 - hip flexion (th1), knee_rad = knee flexion (th2).
2. ``detect_period(recording)`` estimates the gait cycle period from the normalized
   autocorrelation of both joints (no sample rate assumed: the lag range is a time range).
3. ``fit_cycle(recording)`` picks one cycle [t0, t0 + T] starting at heel strike and fits it
   with a truncated Fourier series of period T by linear least squares. The series is periodic
   and infinitely differentiable by construction, so the replay has no step, kink or acceleration
   jump at the join between cycles (the computed torque differentiates it twice).
4. ``RecordedTrajectory`` replays the series with any cycle period: q(t) = series(t / period_s),
   with exact first and second derivatives.

Cycle start event (t = 0 of the replay): heel strike, taken as the knee's extension minimum at
the end of swing. Both joints are slow there (knee turning round, hip on its flexed plateau), so
stride-to-stride differences show least at the join; at the hip's flexion maximum, the other
candidate, the knee is extending at ~6 rad/s and a real walk's raw join mismatch is ~3x larger.
The knee has a second, often as low, minimum at mid-stance (~40 %), so the heel-strike one is
looked for only within 0.3 cycle after the hip's flexion maximum (late swing, ~85-90 %).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from controller.data import DEFAULT_WALK_FILE, packaged_text
from controller.control.trajectories import (DerivativeBounds, RefArrays, RefSample, Trajectory, TrajectoryError,
                                             _check_range)
from controller.model.facts import MAX_CYCLE_PERIOD_S, MAX_SIGNAL_FREQUENCY_HZ

# Column names of FORMATS.md "Recorded trajectory" (matched case-insensitively, spaces stripped).
TIME_COLUMN = "time_s"
JOINT_COLUMNS: dict[str, tuple[str, str]] = {
    "hip": ("hip_flexion_deg", "hip_flexion_rad"),
    "knee": ("knee_flexion_deg", "knee_flexion_rad"),
}

MIN_SAMPLES = 3

# Plausible gait cycle periods: from fast running strides (~0.5 s) to the slowest assisted
# walking (~3 s). The paper replays walks at up to 2 s per cycle.
MIN_PERIOD_S = 0.5
MAX_PERIOD_S = 3.0

# A lag is searched only if the recording spans 1.2 times it: the correlation then compares at
# least 0.2 cycle of overlap. Less than that and any two smooth pieces look alike.
MIN_CYCLES_SPANNED = 1.2

# Normalized autocorrelation (both joints pooled, see _normalized_autocorrelation) needed to
# call the data periodic. A shifted copy of a real treadmill walk reaches 0.99; noise, drift and
# non-gait motion stay well below.
MIN_CORRELATION = 0.8

# Among correlation peaks, the shortest lag within this of the best wins: the peaks at 2T, 3T
# are as high as the one at T for a clean periodic signal, and the period is T.
PEAK_TOLERANCE = 0.05

# Motion-lab joint angles are low-pass filtered at 6 Hz (Winter's standard cutoff for gait
# kinematics; the shared real walk says so). The default number of harmonics keeps all content
# up to it: harmonics = ceil(6 Hz * T), i.e. 7 for a 1.1 s stride.
DEFAULT_CUTOFF_HZ = 6.0


_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------------------------
# 1. Reading
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Recording:
    """Joint angles of a recorded walk, orthosis convention (th1, th2), strictly increasing time.

    ``angle_unit`` is the unit of the file's flexion columns ("deg" or "rad"); the arrays here
    are always radians.
    """

    source: str
    time_s: np.ndarray
    hip_rad: np.ndarray
    knee_rad: np.ndarray
    angle_unit: str = "rad"

    def __post_init__(self) -> None:
        # read_recording reports bad rows precisely; this is the safety net for direct use.
        for name in ("time_s", "hip_rad", "knee_rad"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=float).ravel())
        n = self.time_s.size
        if self.hip_rad.size != n or self.knee_rad.size != n:
            raise TrajectoryError(f"recording {self.source}: time_s, hip_rad and knee_rad differ in length")
        if n < MIN_SAMPLES:
            raise TrajectoryError(
                f"recording {self.source} has only {n} samples; at least {MIN_SAMPLES} are needed"
            )
        for name in ("time_s", "hip_rad", "knee_rad"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise TrajectoryError(f"recording {self.source}: {name} holds NaN or infinite values")
        if not np.all(np.diff(self.time_s) > 0.0):
            row = int(np.argmax(np.diff(self.time_s) <= 0.0)) + 2
            raise TrajectoryError(f"recording {self.source}: time_s is not strictly increasing at row {row}")

    @property
    def n_samples(self) -> int:
        return int(self.time_s.size)

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1] - self.time_s[0])


def _short(token: str) -> str:
    """A cell's text, safe for a one-line message."""
    text = token if len(token) <= 30 else token[:27] + "..."
    return repr(text)


# A walk moves the hip through ~40 deg of flexion and the knee through ~60 deg (shared
# REFERENCE.md, Winter's normative gait). A _deg column whose every value lies within
# +-RADIAN_LOOKALIKE_DEG and that moves less than MIN_WALK_MOTION_DEG holds radians; a _rad
# column beyond +-MAX_FLEXION_RAD holds degrees. No joint of the orthosis flexes past 180 deg.
MIN_WALK_MOTION_DEG = 5.0
RADIAN_LOOKALIKE_DEG = 3.2
MAX_FLEXION_RAD = math.pi


def _check_units(name: str, column: str, data: np.ndarray, unit: str) -> None:
    """Refuse a column whose numbers are plainly in the other unit (message in the file's units)."""
    low, high = float(np.min(data)), float(np.max(data))
    if unit == "deg":
        if max(abs(low), abs(high)) <= RADIAN_LOOKALIKE_DEG and high - low < MIN_WALK_MOTION_DEG:
            raise TrajectoryError(
                f"recording {name}: {column} moves only {high - low:.2g} deg ({low:.3g} to {high:.3g}), far less "
                f"than a walk (tens of degrees); these look like radians: name the column "
                f"{column.removesuffix('_deg')}_rad, or convert to degrees"
            )
        if max(abs(low), abs(high)) > 180.0:
            raise TrajectoryError(f"recording {name}: {column} reaches {low if abs(low) > abs(high) else high:.4g} deg; "
                                  f"no joint flexes past 180 deg")
    elif max(abs(low), abs(high)) > MAX_FLEXION_RAD:
        raise TrajectoryError(
            f"recording {name}: {column} reaches {low if abs(low) > abs(high) else high:.4g} rad "
            f"({math.degrees(low if abs(low) > abs(high) else high):.0f} deg); these look like degrees: name the "
            f"column {column.removesuffix('_rad')}_deg"
        )


def parse_recording(reader, name: str) -> Recording:
    """Parse CSV rows (an iterator of lists of cells, header first) of a recording named ``name``."""
    header = next(reader, None)
    if header is None:
        raise TrajectoryError(f"recording {name} is empty (no header line)")
    columns = [cell.strip().lower() for cell in header]
    found = ", ".join(cell.strip() for cell in header) or "(none)"

    def index_of(column: str) -> int | None:
        hits = [i for i, c in enumerate(columns) if c == column]
        if len(hits) > 1:
            raise TrajectoryError(f"recording {name} has the column {column} {len(hits)} times")
        return hits[0] if hits else None

    known = [TIME_COLUMN] + [c for pair in JOINT_COLUMNS.values() for c in pair]
    if not any(c in known for c in columns):
        raise TrajectoryError(
            f"recording {name} has none of the columns {TIME_COLUMN}, hip_flexion_deg/_rad, "
            f"knee_flexion_deg/_rad (only unknown columns); found columns: {found}"
        )
    time_index = index_of(TIME_COLUMN)
    if time_index is None:
        raise TrajectoryError(f"recording {name} has no {TIME_COLUMN} column; found columns: {found}")

    joint_index: dict[str, int] = {}
    units: dict[str, str] = {}
    for joint, (deg_col, rad_col) in JOINT_COLUMNS.items():
        i_deg, i_rad = index_of(deg_col), index_of(rad_col)
        if i_deg is not None and i_rad is not None:
            raise TrajectoryError(f"recording {name} has both {deg_col} and {rad_col}; keep one")
        if i_deg is None and i_rad is None:
            raise TrajectoryError(
                f"recording {name} has no {joint}_flexion_deg/_rad column; found columns: {found}"
            )
        joint_index[joint] = i_deg if i_deg is not None else i_rad
        units[joint] = "deg" if i_deg is not None else "rad"

    wanted = [(TIME_COLUMN, time_index)] + [
        (header[joint_index[joint]].strip(), joint_index[joint]) for joint in ("hip", "knee")
    ]
    values: list[list[float]] = [[], [], []]
    row = 0
    for cells in reader:
        if not cells or all(not c.strip() for c in cells):
            continue  # blank lines (a trailing newline, a spreadsheet's empty rows) carry nothing
        row += 1
        parsed: list[float] = []
        for column, index in wanted:
            # Time is parsed first, so later columns can name the row's time.
            if parsed:
                when = f", time_s = {parsed[0]:g}"
            else:
                when = f", after time_s = {values[0][-1]:g}" if values[0] else ""
            where = f"at line {reader.line_num} (row {row}{when})"
            token = cells[index].strip() if index < len(cells) else ""
            if not token:
                raise TrajectoryError(f"recording {name}: empty value in column {column} {where}")
            try:
                value = float(token)
            except ValueError:
                raise TrajectoryError(
                    f"recording {name}: non-numeric value {_short(token)} in column {column} {where}"
                ) from None
            if not math.isfinite(value):
                raise TrajectoryError(f"recording {name}: {column} is {value} (not a finite number) {where}")
            parsed.append(value)
        if values[0] and parsed[0] <= values[0][-1]:
            raise TrajectoryError(
                f"recording {name}: time_s is not strictly increasing at line {reader.line_num} "
                f"(row {row}: time_s = {parsed[0]:g} after {values[0][-1]:g})"
            )
        for slot, value in enumerate(parsed):
            values[slot].append(value)

    if row < MIN_SAMPLES:
        raise TrajectoryError(f"recording {name} has only {row} samples; at least {MIN_SAMPLES} are needed")

    time_s = np.array(values[0])
    hip_flexion = np.array(values[1])
    knee_flexion = np.array(values[2])
    for (column, _), data, joint in zip(wanted[1:], (hip_flexion, knee_flexion), ("hip", "knee")):
        _check_units(name, column, data, units[joint])
    if units["hip"] == "deg":
        hip_flexion = np.radians(hip_flexion)
    if units["knee"] == "deg":
        knee_flexion = np.radians(knee_flexion)
    unit = units["hip"] if units["hip"] == units["knee"] else "mixed"
    # Clinical hip flexion = pi/2 - th1, knee flexion = th2 (shared REFERENCE.md).
    return Recording(name, time_s, 0.5 * math.pi - hip_flexion, knee_flexion, unit)


# --------------------------------------------------------------------------------------------
# 2. Period detection
# --------------------------------------------------------------------------------------------


class PeriodEstimate(NamedTuple):
    period_s: float
    correlation: float  # normalized autocorrelation at the peak, in [-1, 1]


def _uniform(recording: Recording) -> tuple[float, np.ndarray, np.ndarray]:
    """Both joints on a uniform grid at the median sample interval (exact for uniform data).

    The autocorrelation needs equal steps; exported time stamps are rounded or jittered.
    """
    t = recording.time_s
    dt_s = float(np.median(np.diff(t)))
    n = int(math.floor((t[-1] - t[0]) / dt_s * (1.0 + 1e-12))) + 1
    grid = t[0] + dt_s * np.arange(n)
    return dt_s, np.interp(grid, t, recording.hip_rad), np.interp(grid, t, recording.knee_rad)


def _normalized_autocorrelation(signals: list[np.ndarray]) -> np.ndarray:
    """r[L] = sum x[i] x[i+L] / sqrt(sum x[:n-L]^2 * sum x[L:]^2) per lag L, joints pooled.

    Each joint has its mean removed and is scaled to unit variance so hip and knee weigh the
    same. Normalizing by the energies of the two overlapping parts (not by n) keeps the peak at a
    true period at 1 however small the overlap is. The mean is the whole recording's, not the
    overlap's: a drift then decorrelates with lag instead of matching itself at every lag.
    Sums come from one FFT and prefix sums: O(n log n), so long recordings at 1 kHz stay cheap.
    """
    n = signals[0].size
    lagged = np.zeros(n)
    energy_head = np.zeros(n)
    energy_tail = np.zeros(n)
    lags = np.arange(n)
    nfft = 1 << (2 * n - 1).bit_length()
    for x in signals:
        spread = float(np.std(x))
        if spread == 0.0:
            continue  # a joint that does not move says nothing about the period
        x = (x - float(np.mean(x))) / spread
        spectrum = np.fft.rfft(x, nfft)
        lagged += np.fft.irfft(spectrum * np.conj(spectrum), nfft)[:n]
        squares = np.concatenate(([0.0], np.cumsum(x * x)))
        energy_head += squares[n - lags]  # x[:n-L]
        energy_tail += squares[n] - squares[lags]  # x[L:]
    denom = np.sqrt(energy_head * energy_tail)
    r = np.zeros(n)
    ok = denom > 1e-12 * max(float(np.max(denom)), 1e-300)
    r[ok] = lagged[ok] / denom[ok]
    return r


def detect_period(
    recording: Recording,
    min_period_s: float = MIN_PERIOD_S,
    max_period_s: float = MAX_PERIOD_S,
    min_correlation: float = MIN_CORRELATION,
) -> PeriodEstimate:
    """Gait cycle period from the normalized autocorrelation of hip and knee.

    Lags from ``min_period_s`` to ``max_period_s`` (and at most duration / 1.2) are searched; the
    shortest correlation peak within PEAK_TOLERANCE of the best one is the period, refined
    between samples by a parabola through the peak and its two neighbours.
    """
    name = recording.source
    duration_s = recording.duration_s
    if duration_s < MIN_CYCLES_SPANNED * min_period_s:
        raise TrajectoryError(
            f"recording {name} is too short to hold a gait cycle: it spans {duration_s:.3g} s, "
            f"and {MIN_CYCLES_SPANNED} cycles of the shortest period searched ({min_period_s:g} s) "
            f"need {MIN_CYCLES_SPANNED * min_period_s:.3g} s"
        )
    dt_s, hip, knee = _uniform(recording)
    longest_s = min(max_period_s, duration_s / MIN_CYCLES_SPANNED)
    lag_lo = max(2, math.ceil(min_period_s / dt_s))
    lag_hi = min(math.floor(longest_s / dt_s), hip.size - 3)
    if lag_hi < lag_lo:
        raise TrajectoryError(
            f"recording {name} is too short to hold a gait cycle: {hip.size} samples at "
            f"{dt_s:.3g} s leave no lag between {min_period_s:g} s and {longest_s:.3g} s"
        )
    r = _normalized_autocorrelation([hip, knee])
    lags = np.arange(lag_lo, lag_hi + 1)
    is_peak = (r[lags] > r[lags - 1]) & (r[lags] >= r[lags + 1])
    peaks = lags[is_peak]
    strong = peaks[r[peaks] >= min_correlation]
    if strong.size == 0:
        if peaks.size:
            why = f"best correlation peak {float(np.max(r[peaks])):.2f} < {min_correlation:g}"
        else:
            why = "the autocorrelation has no peak there"
        message = (
            f"recording {name}: no periodic gait cycle found with a period of {min_period_s:g} to "
            f"{longest_s:.3g} s ({why})"
        )
        if longest_s < max_period_s:
            message += (
                f"; the recording ({duration_s:.3g} s) may be too short to hold a gait cycle "
                f"(needs {MIN_CYCLES_SPANNED} cycles)"
            )
        raise TrajectoryError(message)
    best = float(np.max(r[strong]))
    lag = int(strong[np.argmax(r[strong] >= best - PEAK_TOLERANCE)])
    before, at, after = float(r[lag - 1]), float(r[lag]), float(r[lag + 1])
    curvature = before - 2.0 * at + after
    shift = 0.5 * (before - after) / curvature if curvature < 0.0 else 0.0
    shift = min(max(shift, -0.5), 0.5)
    peak_value = at - 0.25 * (before - after) * shift
    return PeriodEstimate((lag + shift) * dt_s, min(peak_value, 1.0))


# --------------------------------------------------------------------------------------------
# 3. Cycle fit
# --------------------------------------------------------------------------------------------


def _design(phase: np.ndarray, harmonics: int) -> np.ndarray:
    """Columns 1, cos(2 pi k u), sin(2 pi k u) for k = 1..harmonics (u in cycles)."""
    k = np.arange(1, harmonics + 1)
    x = _TWO_PI * phase[:, None] * k
    return np.hstack([np.ones((phase.size, 1)), np.cos(x), np.sin(x)])


@dataclass(frozen=True, eq=False)
class CycleFit:
    """One gait cycle as a Fourier series of the phase u in cycles (u = 0 at the cycle start).

    q(u) = mean + sum_k cos_k cos(2 pi k u) + sin_k sin(2 pi k u), orthosis convention [rad].
    Diagnostics: RMSE of the fit over the cycle's samples, and the raw join mismatch (data at
    t0 + T minus data at t0) that a plain replay of the samples would have jumped by.
    """

    source: str
    angle_unit: str
    period_s: float  # detected
    correlation: float
    start_time_s: float  # t0, in the recording's clock
    harmonics: int
    n_cycle_samples: int
    hip_mean_rad: float
    hip_cos_rad: np.ndarray
    hip_sin_rad: np.ndarray
    knee_mean_rad: float
    knee_cos_rad: np.ndarray
    knee_sin_rad: np.ndarray
    hip_fit_rmse_rad: float
    knee_fit_rmse_rad: float
    hip_join_mismatch_rad: float
    knee_join_mismatch_rad: float

    def evaluate(self, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posture (hip_rad, knee_rad) at phases in cycles (any real number: periodic)."""
        u = np.atleast_1d(np.asarray(phase, dtype=float))
        design = _design(u, self.harmonics)
        hip = design @ np.concatenate(([self.hip_mean_rad], self.hip_cos_rad, self.hip_sin_rad))
        knee = design @ np.concatenate(([self.knee_mean_rad], self.knee_cos_rad, self.knee_sin_rad))
        return hip, knee

    def evaluate_at_time(self, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The fitted cycle repeated over the recording's own clock (to compare with its strides)."""
        return self.evaluate((np.asarray(time_s, dtype=float) - self.start_time_s) / self.period_s)


# The knee's extension minimum at heel strike follows the hip's flexion maximum (late swing,
# ~85-90 % of the cycle) within this fraction of a cycle; the knee's mid-stance minimum (~40 %)
# lies well outside it.
HEEL_STRIKE_SEARCH_CYCLES = 0.3


def cycle_start_index(
    time_s: np.ndarray, hip_rad: np.ndarray, knee_rad: np.ndarray, period_s: float
) -> int | None:
    """Sample index of the cycle start: the knee's extension minimum at heel strike.

    Why this event: at heel strike both joints are slow (knee at its turn-around, hip on its
    flexed plateau), so a stride-to-stride difference shows least at the join. It is found as
    the minimum of knee flexion within HEEL_STRIKE_SEARCH_CYCLES after the maximum of hip flexion
    (minimum th1) of the first cycle, then moved by whole periods so that [t0, t0 + T] lies in the
    data. A recording shorter than two cycles may have no such window; then the admissible start
    nearest the event in phase is used. None if not even one cycle fits.
    """
    t = time_s
    tol_s = 1e-9 * max(1.0, abs(float(t[-1])))
    last_start_s = float(t[-1]) - period_s + tol_s
    if t[0] > last_start_s:
        return None
    first_cycle = np.flatnonzero(t <= t[0] + period_s + tol_s)
    hip_peak = int(first_cycle[np.argmin(hip_rad[first_cycle])])
    search = np.flatnonzero((t >= t[hip_peak]) & (t <= t[hip_peak] + HEEL_STRIKE_SEARCH_CYCLES * period_s))
    event_s = float(t[int(search[np.argmin(knee_rad[search])])])
    # The same event one period earlier, if the data reaches back that far.
    for candidate_s in (event_s, event_s - period_s):
        if t[0] - tol_s <= candidate_s <= last_start_s:
            index = int(np.argmin(np.abs(t - candidate_s)))
            return index if t[index] <= last_start_s else index - 1
    # Less than two cycles of data: the admissible window [t[0], last_start_s] misses the event;
    # take its end nearest the event in phase (the event's previous occurrence lies before t[0]).
    after_window_s = event_s - last_start_s
    before_window_s = t[0] - (event_s - period_s)
    if after_window_s <= before_window_s:
        return int(np.flatnonzero(t <= last_start_s)[-1])
    return 0


def default_harmonics(period_s: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ) -> int:
    """Harmonics that reach the data's bandwidth: ceil(cutoff_hz * period_s), at least 1."""
    return max(1, math.ceil(cutoff_hz * period_s - 1e-9))


def fit_cycle(
    recording: Recording,
    harmonics: int | None = None,
    min_period_s: float = MIN_PERIOD_S,
    max_period_s: float = MAX_PERIOD_S,
    min_correlation: float = MIN_CORRELATION,
) -> CycleFit:
    """Detect the period, pick the cycle starting at heel strike, fit a Fourier series.

    ``harmonics=None`` takes ``default_harmonics(T)`` (6 Hz bandwidth), capped so that the cycle
    holds at least two samples per coefficient.
    """
    name = recording.source
    estimate = detect_period(recording, min_period_s, max_period_s, min_correlation)
    period_s = estimate.period_s
    t, hip, knee = recording.time_s, recording.hip_rad, recording.knee_rad
    tol_s = 1e-9 * max(1.0, abs(float(t[-1])))

    start = cycle_start_index(t, hip, knee, period_s)
    if start is None:
        raise TrajectoryError(f"recording {name} is too short to hold a gait cycle of {period_s:.3g} s")
    t0_s = float(t[start])
    window = (t >= t0_s - tol_s) & (t <= t0_s + period_s + tol_s)
    n_window = int(np.count_nonzero(window))

    if harmonics is None:
        harmonics = min(default_harmonics(period_s), (n_window - 1) // 4)
        if harmonics < 1:
            raise TrajectoryError(
                f"recording {name}: a cycle holds only {n_window} samples, too few to fit (sample faster)"
            )
    else:
        if isinstance(harmonics, bool) or not isinstance(harmonics, (int, np.integer)) or harmonics < 1:
            raise TrajectoryError(f"harmonics must be a positive integer, got {harmonics!r}")
        harmonics = int(harmonics)
        if n_window <= 2 * harmonics + 1:
            raise TrajectoryError(
                f"recording {name}: a cycle holds only {n_window} samples, too few for {harmonics} "
                f"harmonics (needs more than {2 * harmonics + 1}); use fewer harmonics"
            )

    phase = (t[window] - t0_s) / period_s
    design = _design(phase, harmonics)
    coef_hip = np.linalg.lstsq(design, hip[window], rcond=None)[0]
    coef_knee = np.linalg.lstsq(design, knee[window], rcond=None)[0]
    rmse_hip = float(np.sqrt(np.mean((design @ coef_hip - hip[window]) ** 2)))
    rmse_knee = float(np.sqrt(np.mean((design @ coef_knee - knee[window]) ** 2)))
    end_s = t0_s + period_s
    h = harmonics
    return CycleFit(
        source=name,
        angle_unit=recording.angle_unit,
        period_s=period_s,
        correlation=estimate.correlation,
        start_time_s=t0_s,
        harmonics=h,
        n_cycle_samples=n_window,
        hip_mean_rad=float(coef_hip[0]),
        hip_cos_rad=coef_hip[1 : h + 1].copy(),
        hip_sin_rad=coef_hip[h + 1 :].copy(),
        knee_mean_rad=float(coef_knee[0]),
        knee_cos_rad=coef_knee[1 : h + 1].copy(),
        knee_sin_rad=coef_knee[h + 1 :].copy(),
        hip_fit_rmse_rad=rmse_hip,
        knee_fit_rmse_rad=rmse_knee,
        hip_join_mismatch_rad=float(np.interp(end_s, t, hip) - hip[start]),
        knee_join_mismatch_rad=float(np.interp(end_s, t, knee) - knee[start]),
    )


# --------------------------------------------------------------------------------------------
# 4. Replay
# --------------------------------------------------------------------------------------------


class RecordedTrajectory(Trajectory):
    """A recorded gait cycle replayed forever with cycle period ``period_s``.

    q(t) = series(t / period_s): t = 0 is the cycle start (heel strike, see cycle_start_index) and
    ``period_s`` defaults to the detected period; a longer one slows the walk down (the paper's
    worst case is 2 s). Derivatives are exact: d/dt = (1/period_s) d/du, d2/dt2 = (1/period_s^2)
    d2/du2.
    """

    kind = "recorded"

    def __init__(self, cycle: CycleFit, period_s: float | None = None) -> None:
        self.cycle = cycle
        self._period_s = cycle.period_s if period_s is None else _check_range(
            "period_s", period_s, 1.0 / MAX_SIGNAL_FREQUENCY_HZ, MAX_CYCLE_PERIOD_S, "s")
        self._w = _TWO_PI / self._period_s  # fundamental angular frequency [rad/s]
        h = cycle.harmonics
        # Plain-float tables for sample(): (k, k^2, hip cos, hip sin, knee cos, knee sin).
        self._terms = [
            (
                float(k),
                float(k * k),
                float(cycle.hip_cos_rad[k - 1]),
                float(cycle.hip_sin_rad[k - 1]),
                float(cycle.knee_cos_rad[k - 1]),
                float(cycle.knee_sin_rad[k - 1]),
            )
            for k in range(1, h + 1)
        ]
        k = np.arange(1, h + 1, dtype=float)
        self._k = k
        self._hip = (cycle.hip_cos_rad, cycle.hip_sin_rad)
        self._knee = (cycle.knee_cos_rad, cycle.knee_sin_rad)

    @classmethod
    def from_recording(
        cls,
        recording: Recording,
        period_s: float | None = None,
        harmonics: int | None = None,
        min_period_s: float = MIN_PERIOD_S,
        max_period_s: float = MAX_PERIOD_S,
        min_correlation: float = MIN_CORRELATION,
    ) -> RecordedTrajectory:
        return cls(fit_cycle(recording, harmonics, min_period_s, max_period_s, min_correlation), period_s)

    @classmethod
    def default(cls, period_s: float | None = None) -> RecordedTrajectory:
        """The project's own normative walk (controller/data/default_walk.csv, ~1.1 s cycle)."""
        rows = csv.reader(io.StringIO(packaged_text(DEFAULT_WALK_FILE)))
        return cls.from_recording(parse_recording(rows, DEFAULT_WALK_FILE), period_s)

    @property
    def period_s(self) -> float:
        return self._period_s

    @property
    def detected_period_s(self) -> float:
        return self.cycle.period_s

    def sample(self, t_s: float) -> RefSample:
        cycles = t_s / self._period_s
        # Reduce to one cycle first so cos/sin stay accurate after hours of replay.
        x = _TWO_PI * (cycles - math.floor(cycles))
        c1, s1 = math.cos(x), math.sin(x)
        ck, sk = c1, s1
        q1, q2 = self.cycle.hip_mean_rad, self.cycle.knee_mean_rad
        v1 = v2 = a1 = a2 = 0.0
        for k, k2, hc, hs, kc, ks in self._terms:
            # a cos + b sin; its derivative over k w is b cos - a sin; the second is -(that first).
            hip_term = hc * ck + hs * sk
            knee_term = kc * ck + ks * sk
            q1 += hip_term
            q2 += knee_term
            v1 += k * (hs * ck - hc * sk)
            v2 += k * (ks * ck - kc * sk)
            a1 += k2 * hip_term
            a2 += k2 * knee_term
            # cos/sin of (k+1) x by angle addition: one cos/sin pair for all harmonics.
            ck, sk = ck * c1 - sk * s1, sk * c1 + ck * s1
        w = self._w
        return RefSample(q1, q2, w * v1, w * v2, -w * w * a1, -w * w * a2)

    def sample_array(self, t_s: np.ndarray) -> RefArrays:
        t = np.asarray(t_s, dtype=float)
        cycles = t / self._period_s
        x = _TWO_PI * (cycles - np.floor(cycles))[..., None] * self._k
        cos_kx, sin_kx = np.cos(x), np.sin(x)
        k, w = self._k, self._w
        out = [t]
        positions, velocities, accelerations = [], [], []
        for mean, (a, b) in ((self.cycle.hip_mean_rad, self._hip), (self.cycle.knee_mean_rad, self._knee)):
            positions.append(mean + cos_kx @ a + sin_kx @ b)
            velocities.append(w * (cos_kx @ (k * b) - sin_kx @ (k * a)))
            accelerations.append(-w * w * (cos_kx @ (k * k * a) + sin_kx @ (k * k * b)))
        out += positions + velocities + accelerations
        return RefArrays(*out)

    def in_file_terms(self, joint: str, time_s: float, rom_rad: tuple[float, float] | None = None) -> str:
        """A point of the replay said in the recording's own terms: clinical flexion in the file's
        unit (degrees unless its columns were radians) and the recording's clock, with the
        range of motion in the same terms (for messages about a recorded walk)."""
        c = self.cycle
        ref = self.sample(time_s)
        q = ref.hip_rad if joint == "hip" else ref.knee_rad
        to_flexion = (lambda v: 0.5 * math.pi - v) if joint == "hip" else (lambda v: v)
        degrees = c.angle_unit != "rad"
        shown = (lambda v: f"{math.degrees(v):.1f} deg") if degrees else (lambda v: f"{v:.3f} rad")
        phase = (time_s / self._period_s) % 1.0
        file_time = c.start_time_s + phase * c.period_s
        text = f"{joint} flexion {shown(to_flexion(q))} at {file_time:.2f} s of {c.source}"
        if rom_rad is not None:
            lo, hi = sorted((to_flexion(rom_rad[0]), to_flexion(rom_rad[1])))
            text += f"; the orthosis allows {shown(lo)} to {shown(hi)} of {joint} flexion"
        return text

    def derivative_bounds(self) -> DerivativeBounds:
        # |a cos + b sin| <= hypot(a, b) per harmonic; the n-th derivative multiplies it by (k w)^n.
        k, w = self._k, self._w
        out = []
        for n in (1, 2, 3):
            out.append(tuple(float(np.sum(np.hypot(a, b) * (k * w) ** n)) for a, b in (self._hip, self._knee)))
        return DerivativeBounds(*out)

    def describe(self) -> dict:
        c = self.cycle
        return {
            "kind": self.kind,
            "source": c.source,
            "source_angle_unit": c.angle_unit,
            "detected_period_s": c.period_s,
            "period_s": self._period_s,
            "autocorrelation": c.correlation,
            "cycle_start_time_s": c.start_time_s,
            "cycle_start_event": "heel_strike_knee_extension",
            "harmonics": c.harmonics,
            "cycle_samples": c.n_cycle_samples,
            "fit_rmse_rad": {"hip": c.hip_fit_rmse_rad, "knee": c.knee_fit_rmse_rad},
            "join_mismatch_rad": {"hip": c.hip_join_mismatch_rad, "knee": c.knee_join_mismatch_rad},
            # The series itself, so meta.json alone reproduces the reference.
            "hip_mean_rad": c.hip_mean_rad,
            "hip_cos_rad": [float(v) for v in c.hip_cos_rad],
            "hip_sin_rad": [float(v) for v in c.hip_sin_rad],
            "knee_mean_rad": c.knee_mean_rad,
            "knee_cos_rad": [float(v) for v in c.knee_cos_rad],
            "knee_sin_rad": [float(v) for v in c.knee_sin_rad],
        }
