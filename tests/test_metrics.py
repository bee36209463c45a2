"""Tracking metrics on signals whose answers are known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.control.metrics import delay_s, time_to_reach_s, tracking_metrics
from controller.control.trajectories import SquareTrajectory

DT = 0.005


@pytest.mark.parametrize("shift_s", [0.0, 0.013, 0.05, 0.1, -0.02])
def test_delay_of_a_shifted_sine_is_the_shift(shift_s):
    t = np.arange(0, 10, DT)
    ref = np.sin(2 * np.pi * 1.0 * t)
    meas = np.sin(2 * np.pi * 1.0 * (t - shift_s))
    # Parabolic refinement: sub-sample accuracy, well under a tenth of the 5 ms sample.
    assert delay_s(ref, meas, DT, max_lag_s=0.5) == pytest.approx(shift_s, abs=0.5e-3)


def test_rmse_and_ankle_error_of_a_constant_offset(params):
    t = np.arange(0, 5, DT)
    hip_ref = 1.57 + 0.4 * np.sin(t)
    knee_ref = 0.4 + 0.4 * np.sin(t)
    m = tracking_metrics(t, hip_ref, knee_ref, hip_ref + 0.01, knee_ref - 0.02, params.links, settle_s=1.0)
    assert m.rmse_hip_rad == pytest.approx(0.01) and m.rmse_knee_rad == pytest.approx(0.02)
    assert m.delay_hip_s == pytest.approx(0.0, abs=1e-9)
    # A rotation of the whole leg by 0.01 rad moves the ankle by about 0.01 * |ankle| (0.5 .. 0.77 m).
    assert 0.001 < m.ankle_rmse_m < 0.03
    same = tracking_metrics(t, hip_ref, knee_ref, hip_ref, knee_ref, params.links)
    assert same.rmse_hip_rad == 0.0 and same.ankle_rmse_m == 0.0 and same.saturation_s == 0.0


def test_saturation_time_counts_flagged_periods(params):
    t = np.arange(0, 3, DT)
    mask = np.zeros_like(t)
    mask[(t >= 1.5) & (t < 2.0)] = 4
    m = tracking_metrics(t, t * 0, t * 0, t * 0, t * 0, params.links, saturation_mask=mask, settle_s=1.0)
    assert m.saturation_s == pytest.approx(0.5, abs=DT)


def test_time_to_reach_a_step_is_the_measured_lag():
    t = np.arange(0, 4, 0.001)
    ref = np.where((t % 2) < 1, 1.0, 0.0)  # steps at 0, 1, 2, 3 s with instant transitions
    lag = 0.08
    meas = np.interp(t - lag, t, ref, left=0.0)
    starts = np.array([1.0, 2.0, 3.0])
    reach = time_to_reach_s(t, ref, meas, starts, transition_s=0.001, hold_s=0.9)
    assert len(reach) == 3 and all(r == pytest.approx(lag, abs=0.002) for r in reach)
    never = time_to_reach_s(t, ref, np.zeros_like(t) + 0.5, np.array([2.0]), 0.001, 0.9)
    assert math.isnan(never[0])


def test_path_deviation_ignores_timing_but_not_shape(params):
    from controller.model.kinematics import ankle_path_m
    from controller.control.metrics import path_deviation_m

    t = np.arange(0, 4, DT)
    hip = 1.57 + 0.3 * np.sin(np.pi * t)
    knee = 0.5 + 0.4 * np.sin(np.pi * t + 0.5)
    ref = ankle_path_m(params.links, hip, knee)
    late = ankle_path_m(params.links, np.roll(hip, 20), np.roll(knee, 20))  # the same path, 0.1 s late
    assert path_deviation_m(ref, late) < 1e-4
    assert np.sqrt(np.mean(np.sum((late - ref) ** 2, axis=1))) > 0.02  # time-aligned error is large
    shifted = ref + np.array([0.0, 0.01])  # the whole path 10 mm higher
    assert 0.003 < path_deviation_m(ref, shifted) <= 0.01 + 1e-12


# ------------------------------------------------------------------ streaming = whole-run
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from controller.control.metrics import StreamingMetrics, StreamingTimeToReach  # noqa: E402


def _fields_agree(a, b):
    for key, x in a.as_dict().items():
        y = b.as_dict()[key]
        if isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), key
        else:
            assert y == pytest.approx(x, rel=1e-9, abs=1e-12), key


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 3000), block=st.sampled_from([7, 64, 1000, 4096]), lag_s=st.floats(0.0, 0.3),
       f=st.floats(0.2, 3.0), max_lag_s=st.sampled_from([0.05, 0.5, 2.5]), settle_s=st.sampled_from([0.0, 1.0]),
       noise=st.floats(0.0, 0.05), seed=st.integers(0, 1000), flat=st.booleans())
def test_streaming_metrics_equal_the_whole_run_metrics(params, n, block, lag_s, f, max_lag_s, settle_s, noise, seed,
                                                       flat):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    # Sessions search lags within half a period (the delay of a periodic signal is only defined
    # modulo its period: a wider window ties lag 0 with lag -period on perfect tracking).
    max_lag_s = min(max_lag_s, 0.45 / f)
    amp = 0.0 if flat else 0.4
    hip_ref, knee_ref = 1.57 + amp * np.sin(2 * np.pi * f * t), 0.4 + amp * np.cos(2 * np.pi * f * t)
    hip = 1.57 + amp * np.sin(2 * np.pi * f * (t - lag_s)) + rng.normal(0, noise, n)
    knee = 0.4 + amp * np.cos(2 * np.pi * f * (t - lag_s)) + rng.normal(0, noise, n)
    sat = (rng.random(n) < 0.1) * 4
    period = int(round(1.0 / f / DT))
    whole = tracking_metrics(t, hip_ref, knee_ref, hip, knee, params.links, sat, settle_s=settle_s,
                             max_lag_s=max_lag_s, period_samples=period) if n >= 4 else None
    stream = StreamingMetrics(params.links, DT, max_lag_s, settle_s=settle_s, period_samples=period, block=block)
    for row in zip(t, hip_ref, knee_ref, hip, knee, sat):
        stream.append(*row)
    got = stream.result()
    if whole is None:
        assert got is None
        return
    _fields_agree(whole, got)


def test_streaming_metrics_memory_does_not_grow_with_the_run(params):
    import tracemalloc

    peaks = []
    for seconds in (40, 160):
        t = np.arange(int(seconds / DT)) * DT
        ref = 1.57 + 0.4 * np.sin(np.pi * t)
        rows = list(zip(t.tolist(), ref.tolist(), ref.tolist(), (ref + 0.01).tolist(), ref.tolist(), [0] * len(t)))
        stream = StreamingMetrics(params.links, DT, 1.0, period_samples=400)
        tracemalloc.start()
        for row in rows:
            stream.append(*row)
        stream.result()
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    # Four times the run, the same peak (the block buffer and one period of reference path).
    assert peaks[1] < 1.2 * peaks[0] + 100_000, peaks


def test_streaming_time_to_reach_equals_the_whole_run(params):
    traj = SquareTrajectory(0.5)
    t = np.arange(0, 9.0, DT)
    ref = traj.sample_array(t)
    meas = np.interp(t - 0.07, t, ref.hip_rad, left=ref.hip_rad[0])
    starts = traj.transition_times_s(float(t[-1]))
    starts = starts[starts >= 1.0]
    hold = 0.5 * traj.period_s - traj.transition_s
    whole = time_to_reach_s(t, ref.hip_rad, meas, starts, traj.transition_s, hold)
    stream = StreamingTimeToReach(traj.transition_times_s(9.0), traj.transition_s, hold, DT, settle_s=1.0)
    for row in zip(t, ref.hip_rad, ref.knee_rad, meas, ref.knee_rad):
        stream.append(*row)
    got = stream.finish()["hip"]
    assert len(got) == len(whole) >= 6
    np.testing.assert_allclose(got, whole, rtol=0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(n=st.integers(4, 300), seed=st.integers(0, 10_000), max_lag_s=st.sampled_from([None, 0.02, 0.2]))
def test_delay_by_fft_equals_the_correlation_summed_lag_by_lag(n, seed, max_lag_s):
    # An independent form: the normalized correlation of the overlap, summed in plain Python.
    rng = np.random.default_rng(seed)
    ref = np.cumsum(rng.normal(size=n))
    meas = np.roll(ref, int(rng.integers(0, 5))) + rng.normal(0, 0.3, n)
    r, m = ref - ref.mean(), meas - meas.mean()
    max_lag = int(min(n // 4, round((max_lag_s if max_lag_s is not None else n * DT / 4) / DT)))
    corr = []
    for lag in range(-max_lag, max_lag + 1):
        a, b = (r[: n - lag], m[lag:]) if lag >= 0 else (r[-lag:], m[: n + lag])
        num = sum(float(x) * float(y) for x, y in zip(a, b))
        den = math.sqrt(sum(float(x) ** 2 for x in a) * sum(float(y) ** 2 for y in b))
        corr.append(num / den if den > 0 else -math.inf)
    j = int(np.argmax(corr))
    shift = 0.0
    if 0 < j < len(corr) - 1 and corr[j - 1] - 2 * corr[j] + corr[j + 1] < 0:
        shift = 0.5 * (corr[j - 1] - corr[j + 1]) / (corr[j - 1] - 2 * corr[j] + corr[j + 1])
    expected = (j - max_lag + shift) * DT
    assert delay_s(ref, meas, DT, max_lag_s) == pytest.approx(expected, abs=1e-9)
