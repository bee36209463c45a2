"""Recorded-walk trajectory: reading, cycle detection, Fourier fit and periodic replay."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.control.recorded import (
    RecordedTrajectory,
    Recording,
    detect_period,
    fit_cycle,
)
from controller.control.trajectories import TrajectoryError
from controller.data import DEFAULT_WALK_FILE
from controller.runtime.files import read_recording, recorded_trajectory_from_file

DATA_DIR = Path(__file__).resolve().parents[1] / "controller" / "data"
DEFAULT_WALK = DATA_DIR / DEFAULT_WALK_FILE
# The shared cross-check data sits beside the project root (not part of the project).
REAL_WALK = Path(__file__).resolve().parents[2] / "shared" / "data" / "gait" / "walk_angles_100hz.tsv"

# Software range of motion (shared REFERENCE.md): hip pi/2 +- 0.6 rad, knee 0 .. 1.25 rad.
HIP_ROM_RAD = 0.6
KNEE_MAX_RAD = 1.25
KNEE_MIN_MARGIN_RAD = math.radians(2.0)


def _generator():
    """The script that wrote default_walk.csv, loaded from its file (it is not a module)."""
    spec = importlib.util.spec_from_file_location("make_default_walk", DATA_DIR / "make_default_walk.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def walk() -> RecordedTrajectory:
    return RecordedTrajectory.default()


# ------------------------------------------------------------------ the shipped default walk


def test_default_walk_csv_is_the_generator_output() -> None:
    text = DEFAULT_WALK.read_text()
    assert text.splitlines()[0] == "time_s,hip_flexion_deg,knee_flexion_deg"
    # The CSV is exactly what the key-point script makes: nothing hand-edited or copied in.
    assert text == _generator().make_csv_text()


def test_default_walk_period_is_the_generated_one() -> None:
    gen = _generator()
    rec = read_recording(DEFAULT_WALK)
    dt_s = 1.0 / gen.RATE_HZ
    estimate = detect_period(rec)
    assert abs(estimate.period_s - gen.PERIOD_S) < min(0.01 * gen.PERIOD_S, dt_s)
    assert estimate.correlation > 0.99
    assert RecordedTrajectory.default().detected_period_s == pytest.approx(estimate.period_s)


def test_default_walk_is_normative_and_inside_range_of_motion(walk: RecordedTrajectory) -> None:
    ref = walk.sample_array(np.linspace(0.0, walk.period_s, 2001))
    assert np.all(np.abs(ref.hip_rad - math.pi / 2) <= HIP_ROM_RAD)
    assert np.all(ref.knee_rad >= KNEE_MIN_MARGIN_RAD)
    assert np.all(ref.knee_rad <= KNEE_MAX_RAD)
    # Normative sagittal shapes (Winter, Perry): hip about +30 / -10 deg, knee swing peak ~60 deg.
    hip_flexion_deg = np.degrees(math.pi / 2 - ref.hip_rad)
    knee_flexion_deg = np.degrees(ref.knee_rad)
    assert 28.0 <= hip_flexion_deg.max() <= 34.0
    assert -12.0 <= hip_flexion_deg.min() <= -8.0
    assert 58.0 <= knee_flexion_deg.max() <= 66.0
    # The cycle starts at heel strike: the knee is nearly straight there.
    assert knee_flexion_deg[0] < 8.0
    # A clean band-limited file: the fit is exact up to the CSV's 1e-5 deg rounding.
    assert walk.cycle.hip_fit_rmse_rad < 1e-5
    assert walk.cycle.knee_fit_rmse_rad < 1e-5


# ------------------------------------------------------------------ synthetic recordings


def _gait_like_flexion_rad(phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A band-limited (4 harmonics) periodic hip and knee flexion, period 1 in ``phase``."""
    x = 2.0 * np.pi * phase
    hip_deg = 12.0 + 18.0 * np.cos(x) + 4.0 * np.sin(x) + 2.0 * np.cos(2 * x) - 1.0 * np.sin(3 * x)
    knee_deg = (
        25.0 - 10.0 * np.cos(x + 0.3) - 15.0 * np.cos(2 * x - 0.6) + 5.0 * np.sin(3 * x) + 2.0 * np.cos(4 * x)
    )
    return np.radians(hip_deg), np.radians(knee_deg)


def _write_csv(path: Path, columns: dict[str, list]) -> None:
    names = list(columns)
    rows = zip(*(columns[n] for n in names))
    lines = [",".join(names)] + [",".join(str(v) for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")


SYNTHETIC_CASES = [
    # period [s], rate [Hz], unit, start phase [cycles], duration [s], time jitter [fraction of dt]
    (1.234, 120.0, "deg", 0.37, 4.1, 0.0),
    (0.97, 250.0, "rad", 0.81, 3.3, 0.0),
    (1.6, 120.0, "rad", 0.05, 5.3, 0.0),
    (2.0, 250.0, "deg", 0.62, 6.7, 0.0),
    (1.1, 100.0, "deg", 0.5, 3.05, 0.2),  # jittered time stamps, as a rig's clock gives
]


@pytest.mark.parametrize("period_s, rate_hz, unit, start_phase, duration_s, jitter", SYNTHETIC_CASES)
def test_synthetic_recording_gives_back_period_and_signal(
    tmp_path: Path, period_s: float, rate_hz: float, unit: str, start_phase: float, duration_s: float,
    jitter: float,
) -> None:
    rng = np.random.default_rng(7)
    n = int(duration_s * rate_hz)
    time_s = 12.5 + (np.arange(n) + jitter * rng.uniform(-0.5, 0.5, n)) / rate_hz
    hip_flexion, knee_flexion = _gait_like_flexion_rad(time_s / period_s + start_phase)
    scale = 180.0 / math.pi if unit == "deg" else 1.0
    path = tmp_path / f"synthetic_{unit}.csv"
    # Odd column order and columns the reader must ignore (one of them not even numeric).
    _write_csv(
        path,
        {
            "ankle_flexion_deg": list(rng.normal(size=n)),
            f"knee_flexion_{unit}": [repr(float(v)) for v in knee_flexion * scale],
            "marker": ["heel"] * n,
            "time_s": [repr(float(v)) for v in time_s],
            f"hip_flexion_{unit}": [repr(float(v)) for v in hip_flexion * scale],
        },
    )
    trajectory = recorded_trajectory_from_file(path)
    cycle = trajectory.cycle
    # The signal is exactly periodic: parabolic peak refinement lands well within 0.1 %.
    assert trajectory.detected_period_s == pytest.approx(period_s, rel=1e-3)
    assert trajectory.period_s == trajectory.detected_period_s
    # Band-limited with 4 harmonics; the fit uses more, so it is exact up to the period error.
    assert cycle.harmonics >= 4
    assert cycle.hip_fit_rmse_rad < 1e-3
    assert cycle.knee_fit_rmse_rad < 1e-3
    assert abs(cycle.hip_join_mismatch_rad) < 1e-2 and abs(cycle.knee_join_mismatch_rad) < 1e-2
    # The replay reproduces the orthosis-convention signal: th1 = pi/2 - flexion, th2 = flexion.
    t_replay = np.linspace(0.0, 2.0 * trajectory.period_s, 400)
    ref = trajectory.sample_array(t_replay)
    true_hip, true_knee = _gait_like_flexion_rad((cycle.start_time_s + t_replay) / period_s + start_phase)
    assert np.max(np.abs(ref.hip_rad - (math.pi / 2 - true_hip))) < 2e-3
    assert np.max(np.abs(ref.knee_rad - true_knee)) < 2e-3


def test_reader_converts_units_and_convention_and_tolerates_export_quirks(tmp_path: Path) -> None:
    path = tmp_path / "quirks.csv"
    # Byte-order mark, spaces and capitals in the header, CRLF, a blank trailing line.
    path.write_bytes(
        "\ufeff Time_s , Hip_Flexion_Deg ,knee_flexion_deg ,extra\r\n"
        "0.0,30,5,x\r\n0.01,20,10,y\r\n0.02,-10,60,z\r\n\r\n".encode("utf-8")
    )
    rec = read_recording(path)
    assert rec.source == "quirks.csv" and rec.n_samples == 3
    np.testing.assert_allclose(rec.time_s, [0.0, 0.01, 0.02])
    np.testing.assert_allclose(rec.hip_rad, math.pi / 2 - np.radians([30.0, 20.0, -10.0]))
    np.testing.assert_allclose(rec.knee_rad, np.radians([5.0, 10.0, 60.0]))


# ------------------------------------------------------------------ replay properties


def _fd_bounds(trajectory: RecordedTrajectory, order: int) -> float:
    """Bound on |d^order q / dt^order| from the series: sum_k (k w)^order |c_k|, both joints."""
    c = trajectory.cycle
    k = np.arange(1, c.harmonics + 1)
    w = 2.0 * math.pi / trajectory.period_s
    amplitude = np.maximum(np.hypot(c.hip_cos_rad, c.hip_sin_rad), np.hypot(c.knee_cos_rad, c.knee_sin_rad))
    return float(np.sum((k * w) ** order * amplitude))


@pytest.fixture(scope="module", params=[None, 2.0], ids=["detected_period", "period_2s"])
def replay(request) -> RecordedTrajectory:
    return RecordedTrajectory.default(period_s=request.param)


@settings(max_examples=60, deadline=None)
@given(t_s=st.floats(-20.0, 20.0), cycles=st.integers(1, 5))
def test_replay_is_periodic_across_the_join(t_s: float, cycles: int) -> None:
    for trajectory in (RecordedTrajectory.default(), RecordedTrajectory.default(period_s=2.0)):
        a = trajectory.sample(t_s)
        b = trajectory.sample(t_s + cycles * trajectory.period_s)
        # Position, velocity and acceleration all match: no jump for the computed torque.
        for x, y in zip(a, b):
            assert abs(x - y) <= 1e-9 * max(1.0, abs(x))


def test_replay_join_is_smooth_at_cycle_boundary(replay: RecordedTrajectory) -> None:
    # Just before and just after t = period: the series has no seam at all.
    p = replay.period_s
    before, at, after = replay.sample(p - 1e-7), replay.sample(p), replay.sample(p + 1e-7)
    start = replay.sample(0.0)
    for i in range(6):
        assert at[i] == pytest.approx(start[i], abs=1e-9)
        assert abs(after[i] - before[i]) <= 2e-7 * _fd_bounds(replay, i // 2 + 1) + 1e-12


def test_derivatives_equal_finite_differences(replay: RecordedTrajectory) -> None:
    h = 1e-3
    eps = np.finfo(float).eps
    # Central differences: truncation h^2/6 q''' (first), h^2/12 q'''' (second), plus rounding.
    tol_velocity = h * h / 6.0 * _fd_bounds(replay, 3) + 4.0 * eps * 2.0 / h
    tol_acceleration = h * h / 12.0 * _fd_bounds(replay, 4) + 8.0 * eps * 2.0 / (h * h)
    tol_acc_from_velocity = h * h / 6.0 * _fd_bounds(replay, 4) + 4.0 * eps * _fd_bounds(replay, 1) / h
    for t_s in np.linspace(-1.0, 2.5 * replay.period_s, 37):
        minus, mid, plus = replay.sample(t_s - h), replay.sample(t_s), replay.sample(t_s + h)
        for j in range(2):
            velocity_fd = (plus[j] - minus[j]) / (2.0 * h)
            acceleration_fd = (plus[j] - 2.0 * mid[j] + minus[j]) / (h * h)
            acceleration_from_velocity = (plus[2 + j] - minus[2 + j]) / (2.0 * h)
            assert abs(mid[2 + j] - velocity_fd) <= tol_velocity
            assert abs(mid[4 + j] - acceleration_fd) <= tol_acceleration
            assert abs(mid[4 + j] - acceleration_from_velocity) <= tol_acc_from_velocity
    # The tolerances are tight enough to matter: far below the signals' own size.
    assert tol_velocity < 1e-3 * _fd_bounds(replay, 1)
    assert tol_acceleration < 1e-3 * _fd_bounds(replay, 2)


def test_sample_equals_sample_array(replay: RecordedTrajectory) -> None:
    t_s = np.concatenate([np.linspace(-7.3, 11.9, 301), [0.0, replay.period_s, 3600.0 + 0.123]])
    arrays = replay.sample_array(t_s)
    np.testing.assert_array_equal(arrays.time_s, t_s)
    for i, t in enumerate(t_s):
        one = replay.sample(float(t))
        assert all(isinstance(v, float) for v in one)
        for j in range(6):
            assert one[j] == pytest.approx(arrays[j + 1][i], rel=1e-12, abs=1e-11)


def test_longer_period_stretches_time(walk: RecordedTrajectory) -> None:
    slow = RecordedTrajectory.default(period_s=2.0)
    base_s = walk.period_s
    stretch = 2.0 / base_s
    assert slow.period_s == 2.0 and slow.detected_period_s == pytest.approx(base_s)
    for t_s in np.linspace(0.0, 2.0 * base_s, 23):
        fast, stretched = walk.sample(t_s), slow.sample(t_s * stretch)
        # Same posture; velocity scales with 1/stretch, acceleration with 1/stretch^2.
        assert stretched[0] == pytest.approx(fast[0], abs=1e-12)
        assert stretched[1] == pytest.approx(fast[1], abs=1e-12)
        assert stretched[2] == pytest.approx(fast[2] / stretch, abs=1e-10)
        assert stretched[3] == pytest.approx(fast[3] / stretch, abs=1e-10)
        assert stretched[4] == pytest.approx(fast[4] / stretch**2, abs=1e-9)
        assert stretched[5] == pytest.approx(fast[5] / stretch**2, abs=1e-9)


def test_describe_is_json_ready_and_complete(walk: RecordedTrajectory) -> None:
    info = json.loads(json.dumps(walk.describe()))
    assert info["kind"] == "recorded" == walk.kind
    assert info["source"] == DEFAULT_WALK_FILE
    assert info["period_s"] == info["detected_period_s"] == walk.period_s
    assert info["harmonics"] == walk.cycle.harmonics == len(info["hip_cos_rad"])
    assert set(info["fit_rmse_rad"]) == {"hip", "knee"}
    assert set(info["join_mismatch_rad"]) == {"hip", "knee"}
    assert info["cycle_start_time_s"] == walk.cycle.start_time_s
    # The coefficients in meta.json reproduce the reference.
    x = 2.0 * math.pi * 0.3
    hip = info["hip_mean_rad"] + sum(
        a * math.cos((k + 1) * x) + b * math.sin((k + 1) * x)
        for k, (a, b) in enumerate(zip(info["hip_cos_rad"], info["hip_sin_rad"]))
    )
    assert hip == pytest.approx(walk.sample(0.3 * walk.period_s).hip_rad, abs=1e-12)


# ------------------------------------------------------------------ bad inputs


def _default_rows(duration_s: float, rate_hz: float = 100.0) -> dict[str, list]:
    time_s = np.arange(int(duration_s * rate_hz) + 1) / rate_hz
    hip, knee = _gait_like_flexion_rad(time_s / 1.1)
    return {"time_s": list(time_s), "hip_flexion_rad": list(hip), "knee_flexion_rad": list(knee)}


def _raises_one_line(path: Path, *fragments: str, **kwargs) -> str:
    with pytest.raises(TrajectoryError) as info:
        recorded_trajectory_from_file(path, **kwargs)
    message = str(info.value)
    assert "\n" not in message and message
    for fragment in fragments:
        assert fragment.lower() in message.lower(), message
    return message


def test_missing_file(tmp_path: Path) -> None:
    _raises_one_line(tmp_path / "nope.csv", "not found", "nope.csv")


def test_unreadable_file(tmp_path: Path) -> None:
    _raises_one_line(tmp_path, "cannot read")  # a directory
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00\x81\x9c garbage")
    _raises_one_line(binary, "not a utf-8")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    _raises_one_line(empty, "empty")


@pytest.mark.parametrize(
    "header, fragments",
    [
        (
            "hip_flexion_deg,knee_flexion_deg",
            ["no time_s column", "found columns: hip_flexion_deg, knee_flexion_deg"],
        ),
        (
            "time_s,knee_flexion_deg,foo",
            ["no hip_flexion_deg/_rad column", "found columns: time_s, knee_flexion_deg, foo"],
        ),
        ("time_s,hip_flexion_rad", ["no knee_flexion_deg/_rad column"]),
        ("a,b,c", ["only unknown columns", "found columns: a, b, c"]),
        (
            "time_s,hip_flexion_deg,hip_flexion_rad,knee_flexion_deg",
            ["both hip_flexion_deg and hip_flexion_rad"],
        ),
        ("time_s,time_s,hip_flexion_deg,knee_flexion_deg", ["time_s", "2 times"]),
    ],
)
def test_missing_or_unknown_columns(tmp_path: Path, header: str, fragments: list[str]) -> None:
    path = tmp_path / "cols.csv"
    width = header.count(",") + 1
    path.write_text(header + "\n" + "\n".join(",".join(["0.1"] * width) for _ in range(5)) + "\n")
    _raises_one_line(path, *fragments)


@pytest.mark.parametrize(
    "column, bad, fragments",
    [
        ("knee_flexion_rad", "nan", ["knee_flexion_rad", "nan", "line 6", "row 5", "time_s = 0.04"]),
        ("hip_flexion_rad", "inf", ["hip_flexion_rad", "inf", "row 5"]),
        ("hip_flexion_rad", "abc", ["non-numeric", "'abc'", "hip_flexion_rad", "row 5", "time_s = 0.04"]),
        ("time_s", "0.04s", ["non-numeric", "time_s", "row 5", "after time_s = 0.03"]),
        ("knee_flexion_rad", "", ["empty value", "knee_flexion_rad", "row 5"]),
        ("time_s", "0.03", ["not strictly increasing", "row 5", "0.03 after 0.03"]),
        ("time_s", "0.01", ["not strictly increasing", "row 5"]),
    ],
)
def test_bad_values_name_column_row_and_time(
    tmp_path: Path, column: str, bad: str, fragments: list[str]
) -> None:
    columns = _default_rows(3.3)
    columns[column][4] = bad  # data row 5, file line 6, time 0.04 s
    path = tmp_path / "bad.csv"
    _write_csv(path, columns)
    _raises_one_line(path, *fragments)


def test_too_few_samples(tmp_path: Path) -> None:
    path = tmp_path / "two.csv"
    path.write_text("time_s,hip_flexion_deg,knee_flexion_deg\n0,1,2\n0.01,1,2\n")
    _raises_one_line(path, "only 2 samples")


@pytest.mark.parametrize("cycles", [0.5, 0.9])
def test_too_short_for_a_gait_cycle(tmp_path: Path, cycles: float) -> None:
    path = tmp_path / "short.csv"
    _write_csv(path, _default_rows(cycles * 1.1))
    _raises_one_line(path, "too short to hold a gait cycle")


def test_no_periodic_cycle(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    time_s = np.arange(500) / 100.0
    path = tmp_path / "noise.csv"
    _write_csv(
        path,
        {"time_s": list(time_s), "hip_flexion_deg": list(rng.normal(0, 10, 500)),
         "knee_flexion_deg": list(30 + rng.normal(0, 10, 500))},
    )
    _raises_one_line(path, "no periodic gait cycle found")
    ramp = tmp_path / "ramp.csv"  # a slow drift matches no shifted copy of itself
    _write_csv(
        ramp,
        {"time_s": list(time_s), "hip_flexion_deg": list(2 * time_s), "knee_flexion_deg": list(5 * time_s)},
    )
    _raises_one_line(ramp, "no periodic gait cycle found")


def test_bad_parameters(tmp_path: Path) -> None:
    _raises_one_line(DEFAULT_WALK, "too few for 60 harmonics", harmonics=60)
    _raises_one_line(DEFAULT_WALK, "harmonics must be a positive integer", harmonics=0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(TrajectoryError, match="period_s must be a positive"):
            RecordedTrajectory.default(period_s=bad)


def test_recording_validates_direct_construction() -> None:
    with pytest.raises(TrajectoryError, match="not strictly increasing at row 3"):
        Recording("x", [0.0, 0.1, 0.1], [1.5] * 3, [0.2] * 3)
    with pytest.raises(TrajectoryError, match="NaN"):
        Recording("x", [0.0, 0.1, 0.2], [1.5, math.nan, 1.5], [0.2] * 3)


# ------------------------------------------------------------------ a real walk


def test_real_treadmill_walk(tmp_path: Path) -> None:
    if not REAL_WALK.exists():
        pytest.skip(f"real walk {REAL_WALK} is absent (shared data is not part of the project)")
    data = np.loadtxt(REAL_WALK)
    path = tmp_path / "real_walk.csv"
    # FORMATS layout, rad, clinical convention (the file's columns: time, hip, knee, ankle).
    columns = {"time_s": data[:, 0], "hip_flexion_rad": data[:, 1], "knee_flexion_rad": data[:, 2]}
    _write_csv(path, {name: list(values) for name, values in columns.items()})
    rec = read_recording(path)
    cycle = fit_cycle(rec)
    # Treadmill walking strides last 0.9 .. 1.4 s.
    assert 0.9 <= cycle.period_s <= 1.4
    assert cycle.correlation > 0.9

    # Stride-to-stride variation: the data against itself one period later.
    t = rec.time_s
    overlap = t + cycle.period_s <= t[-1]
    window = (t >= cycle.start_time_s) & (t <= cycle.start_time_s + cycle.period_s)
    fitted_hip, fitted_knee = cycle.evaluate_at_time(t)
    for joint, measured, fitted, fit_rmse in (
        ("hip", rec.hip_rad, fitted_hip, cycle.hip_fit_rmse_rad),
        ("knee", rec.knee_rad, fitted_knee, cycle.knee_fit_rmse_rad),
    ):
        one_period_later = np.interp(t[overlap] + cycle.period_s, t, measured)
        variation = float(np.sqrt(np.mean((one_period_later - measured[overlap]) ** 2)))
        # The fit follows its own stride much closer than strides follow each other.
        assert fit_rmse < 0.5 * variation, joint
        assert fit_rmse < math.radians(2.0), joint
        # The other strides are as close to the fitted cycle as to each other.
        others = float(np.sqrt(np.mean((fitted - measured)[~window] ** 2)))
        assert others < 1.5 * variation, joint
        assert others < math.radians(5.0), joint
    # Starting at heel strike keeps the raw join mismatch to stride-to-stride size.
    assert abs(cycle.knee_join_mismatch_rad) < math.radians(5.0)
    assert abs(cycle.hip_join_mismatch_rad) < math.radians(5.0)
