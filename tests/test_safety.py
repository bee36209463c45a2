"""The safety layer between every controller and the muscles (controller/control/safety.py).

Limits come from the shared REFERENCE.md: commanded pressure 0 .. 0.5 MPa, software range of motion
hip pi/2 +- 0.6 rad and knee 0 .. 1.25 rad, potentiometer noise 2 mrad (1 sigma).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.model.facts import MUSCLE_NAMES
from controller.model.params import params_from_dict
from controller.control.safety import SafetyLayer

# REFERENCE.md
P_MIN_MPA, P_MAX_MPA = 0.0, 0.5
HIP_ROM = (math.pi / 2 - 0.6, math.pi / 2 + 0.6)
KNEE_ROM = (0.0, 1.25)
ROM = {"hip": HIP_ROM, "knee": KNEE_ROM}
NOISE_RAD = 0.002

HANGING = (math.pi / 2, 0.3)
VALID_P = (0.1, 0.2, 0.3, 0.05, 0.4, 0.25)

FLOAT_RE = re.compile(r"-?\d+\.\d+")


def _layer(params) -> SafetyLayer:
    return SafetyLayer(params)


def _params_with(params, **safety):
    data = params.model_dump(mode="python")
    data["safety"] = {**data["safety"], **safety}
    return params_from_dict(data)


def _assert_safe_output(verdict) -> None:
    p = verdict.pressure_mpa
    assert isinstance(p, tuple) and len(p) == 6
    for x in p:
        assert type(x) is float
        assert math.isfinite(x)
        assert P_MIN_MPA <= x <= P_MAX_MPA
    if verdict.stop:
        assert p == (0.0,) * 6
        assert isinstance(verdict.reason, str) and verdict.reason


def _names_angle(reason: str, angle: float) -> bool:
    """The reason quotes the angle (to the 3 decimals an operator reads)."""
    return any(abs(float(x) - angle) <= 0.0006 for x in FLOAT_RE.findall(reason))


def test_the_reference_orthosis_has_the_reference_limits(params):
    # The layer's limits come from the parameter file; check they are REFERENCE.md's numbers.
    layer = _layer(params)
    assert layer.pressure_min_mpa == pytest.approx(P_MIN_MPA)
    assert layer.pressure_max_mpa == pytest.approx(P_MAX_MPA)
    assert layer.rom_rad[0] == pytest.approx(HIP_ROM, abs=1e-12)
    assert layer.rom_rad[1] == pytest.approx(KNEE_ROM, abs=1e-12)
    # Tolerance well above the sensor noise, and limit + tolerance inside the hard end stops.
    assert 3 * NOISE_RAD <= layer.tolerance_rad < 0.1
    assert layer.debounce_s == 0.0


# ------------------------------------------------------------------ any input at all
scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1.0, max_value=1.0),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
    st.complex_numbers(max_magnitude=10),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e308, -1e308, 0.0, 0.5, -0.0]),
)
vectors = st.one_of(
    st.lists(scalars, min_size=0, max_size=9),
    st.lists(scalars, min_size=6, max_size=6),
    st.lists(scalars, min_size=6, max_size=6).map(tuple),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=6, max_size=6).map(np.asarray),
    scalars,
    st.dictionaries(st.text(max_size=3), scalars, max_size=6),
)
angle_vectors = st.one_of(
    st.lists(scalars, min_size=0, max_size=4),
    st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True)),
    scalars,
)
times = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-(10**400), 10**400), scalars)


@settings(max_examples=600, deadline=None)
@given(time_s=times, angles=angle_vectors, pressures=vectors)
def test_any_input_gives_six_finite_pressures_within_the_commanded_range(params, time_s, angles, pressures):
    verdict = _layer(params).filter(time_s, angles, pressures)
    _assert_safe_output(verdict)


@settings(max_examples=200, deadline=None)
@given(calls=st.lists(st.tuples(times, angle_vectors, vectors), min_size=1, max_size=8))
def test_any_sequence_of_inputs_gives_safe_output_and_a_stop_latches(params, calls):
    layer = _layer(params)
    stopped = False
    for time_s, angles, pressures in calls:
        verdict = layer.filter(time_s, angles, pressures)
        _assert_safe_output(verdict)
        if stopped:
            assert verdict.stop and verdict.pressure_mpa == (0.0,) * 6
        stopped = stopped or verdict.stop


@settings(max_examples=300, deadline=None)
@given(
    pressures=st.lists(st.floats(min_value=P_MIN_MPA, max_value=P_MAX_MPA), min_size=6, max_size=6),
    hip=st.floats(HIP_ROM[0], HIP_ROM[1]),
    knee=st.floats(KNEE_ROM[0], KNEE_ROM[1]),
    t=st.floats(0.0, 1e5),
)
def test_a_valid_command_in_range_passes_unchanged(params, pressures, hip, knee, t):
    verdict = _layer(params).filter(t, (hip, knee), pressures)
    assert not verdict.stop and verdict.reason is None and not verdict.clipped
    assert verdict.pressure_mpa == tuple(pressures)


# ------------------------------------------------------------------ non-finite commands
@settings(max_examples=300, deadline=None)
@given(
    pressures=st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=6, max_size=6),
    index=st.integers(0, 5),
    bad=st.sampled_from([float("nan"), float("inf"), -float("inf")]),
)
def test_a_nan_or_inf_anywhere_in_the_command_vents_all_and_names_the_muscle(params, pressures, index, bad):
    pressures[index] = bad
    verdict = _layer(params).filter(1.0, HANGING, pressures)
    assert verdict.stop
    assert verdict.pressure_mpa == (0.0,) * 6
    assert MUSCLE_NAMES[index] in verdict.reason


@pytest.mark.parametrize("pressures", [
    [], [0.1] * 5, [0.1] * 7, None, "abcdef", [0.1, 0.1, "x", 0.1, 0.1, 0.1], [0.1] * 5 + [None],
    [0.1] * 5 + [10**400], [0.1] * 5 + [1 + 2j], object(),
])
def test_a_malformed_command_vents_and_stops(params, pressures):
    verdict = _layer(params).filter(1.0, HANGING, pressures)
    assert verdict.stop and verdict.reason
    assert verdict.pressure_mpa == (0.0,) * 6


# ------------------------------------------------------------------ clipping
@settings(max_examples=300, deadline=None)
@given(
    pressures=st.lists(st.floats(min_value=-1e300, max_value=1e300), min_size=6, max_size=6),
)
def test_out_of_range_pressures_are_clipped_and_flagged_without_stopping(params, pressures):
    assume(any(p < P_MIN_MPA or p > P_MAX_MPA for p in pressures))
    layer = _layer(params)
    verdict = layer.filter(1.0, HANGING, pressures)
    assert not verdict.stop and verdict.reason is None
    assert verdict.clipped
    assert verdict.pressure_mpa == tuple(min(max(p, P_MIN_MPA), P_MAX_MPA) for p in pressures)
    assert layer.clip_count == 1
    # Clipping does not latch anything: the next valid command passes unchanged.
    again = layer.filter(1.005, HANGING, VALID_P)
    assert not again.stop and not again.clipped and again.pressure_mpa == VALID_P


# ------------------------------------------------------------------ range of motion
joint_sides = st.sampled_from([("hip", 0), ("hip", 1), ("knee", 0), ("knee", 1)])


def _angles(joint: str, side: int, excess: float) -> tuple[float, float]:
    lo, hi = ROM[joint]
    angle = lo - excess if side == 0 else hi + excess
    return (angle, HANGING[1]) if joint == "hip" else (HANGING[0], angle)


@settings(max_examples=300, deadline=None)
@given(where=joint_sides, beyond=st.floats(min_value=1e-4, max_value=10.0))
def test_an_angle_beyond_the_range_by_more_than_the_tolerance_stops_naming_joint_and_angle(params, where, beyond):
    joint, side = where
    tol = params.safety.rom_tolerance_rad
    angles = _angles(joint, side, tol + beyond)
    verdict = _layer(params).filter(2.0, angles, VALID_P)
    assert verdict.stop
    assert verdict.pressure_mpa == (0.0,) * 6
    assert joint in verdict.reason
    other = "knee" if joint == "hip" else "hip"
    assert not verdict.reason.startswith(other)
    angle = angles[0] if joint == "hip" else angles[1]
    assert _names_angle(verdict.reason, angle), verdict.reason


@settings(max_examples=300, deadline=None)
@given(where=joint_sides, fraction=st.floats(min_value=0.0, max_value=0.999))
def test_an_angle_beyond_the_limit_but_within_the_tolerance_does_not_stop(params, where, fraction):
    joint, side = where
    tol = params.safety.rom_tolerance_rad
    verdict = _layer(params).filter(2.0, _angles(*where, fraction * tol), VALID_P)
    assert not verdict.stop
    assert verdict.pressure_mpa == VALID_P


def test_knee_noise_around_zero_from_the_paper_sine_does_not_stop(params):
    # The paper's knee sine touches 0 rad; the potentiometers add 2 mrad (1 sigma) of noise.
    rng = np.random.default_rng(3)
    layer = _layer(params)
    t = np.arange(0, 10.0, 0.005)
    knee = 0.4 + 0.4 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(0.0, NOISE_RAD, t.size)
    hip = 1.57 + 0.4 * np.sin(2 * np.pi * 0.5 * t) + rng.normal(0.0, NOISE_RAD, t.size)
    assert knee.min() < KNEE_ROM[0]  # the noise really takes the reading below the limit
    for ti, h, k in zip(t, hip, knee):
        assert not layer.filter(float(ti), (float(h), float(k)), VALID_P).stop


@pytest.mark.parametrize("index", [0, 1])
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf"), None, "x"])
def test_a_faulty_angle_reading_stops_and_vents(params, index, bad):
    angles = list(HANGING)
    angles[index] = bad
    verdict = _layer(params).filter(1.0, angles, VALID_P)
    assert verdict.stop and verdict.pressure_mpa == (0.0,) * 6
    assert ("hip", "knee")[index] in verdict.reason


@pytest.mark.parametrize("angles", [(), (math.pi / 2,), (math.pi / 2, 0.3, 0.0), None, 1.0])
def test_a_measurement_of_the_wrong_size_stops(params, angles):
    verdict = _layer(params).filter(1.0, angles, VALID_P)
    assert verdict.stop and verdict.pressure_mpa == (0.0,) * 6


@pytest.mark.parametrize("time_s", [float("nan"), float("inf"), None, "now"])
def test_a_violation_stops_even_with_an_invalid_time(params, time_s):
    far = _angles("hip", 1, 0.2)
    verdict = _layer(params).filter(time_s, far, VALID_P)
    assert verdict.stop and verdict.pressure_mpa == (0.0,) * 6


# ------------------------------------------------------------------ debounce (params variant)
DEBOUNCE_S = 0.05


@pytest.fixture(scope="module")
def debounced(params):
    return _params_with(params, rom_debounce_s=DEBOUNCE_S)


@settings(max_examples=100, deadline=None)
@given(where=joint_sides, n_short=st.integers(1, 9), t0=st.floats(0.0, 100.0))
def test_a_violation_shorter_than_the_debounce_does_not_stop(debounced, where, n_short, t0):
    # Samples every 5 ms; the violation lasts n_short samples, less than 50 ms, then returns.
    layer = _layer(debounced)
    far = _angles(*where, debounced.safety.rom_tolerance_rad + 0.05)
    dt = 0.005
    for k in range(n_short):
        assert not layer.filter(t0 + k * dt, far, VALID_P).stop
    for k in range(n_short, n_short + 5):
        verdict = layer.filter(t0 + k * dt, HANGING, VALID_P)
        assert not verdict.stop and verdict.pressure_mpa == VALID_P
    # A second short violation starts its own timer: it does not add up with the first one.
    t1 = t0 + (n_short + 5) * dt
    for k in range(n_short):
        assert not layer.filter(t1 + k * dt, far, VALID_P).stop


@settings(max_examples=100, deadline=None)
@given(where=joint_sides, t0=st.floats(0.0, 100.0))
def test_a_violation_longer_than_the_debounce_stops(debounced, where, t0):
    layer = _layer(debounced)
    far = _angles(*where, debounced.safety.rom_tolerance_rad + 0.05)
    dt = 0.005
    verdicts = [layer.filter(t0 + k * dt, far, VALID_P) for k in range(int(round(2 * DEBOUNCE_S / dt)))]
    stops = [v.stop for v in verdicts]
    assert any(stops)
    first = stops.index(True)
    # It did not stop before the debounce time had passed, and did once it had (one sample late at most).
    assert DEBOUNCE_S - 1e-9 <= first * dt <= DEBOUNCE_S + dt + 1e-9
    assert all(stops[first:])
    assert all(v.pressure_mpa == (0.0,) * 6 for v in verdicts[first:])


def test_a_nan_angle_stops_at_once_even_with_a_debounce(debounced):
    verdict = _layer(debounced).filter(1.0, (float("nan"), 0.3), VALID_P)
    assert verdict.stop and "hip" in verdict.reason


# ------------------------------------------------------------------ latching, vent, defaults
@settings(max_examples=100, deadline=None)
@given(
    later=st.lists(
        st.tuples(
            st.floats(0, 1e4),
            st.tuples(st.floats(HIP_ROM[0], HIP_ROM[1]), st.floats(KNEE_ROM[0], KNEE_ROM[1])),
            st.lists(st.floats(P_MIN_MPA, P_MAX_MPA), min_size=6, max_size=6),
        ),
        min_size=1, max_size=10,
    ),
    cause=st.sampled_from(["nan", "rom", "sensor", "vent"]),
)
def test_once_stopped_every_later_input_is_vented_even_a_valid_one(params, later, cause):
    layer = _layer(params)
    if cause == "nan":
        first = layer.filter(0.0, HANGING, [0.1] * 5 + [float("nan")])
    elif cause == "rom":
        first = layer.filter(0.0, _angles("knee", 0, 0.5), VALID_P)
    elif cause == "sensor":
        first = layer.filter(0.0, (math.pi / 2, float("nan")), VALID_P)
    else:
        first = layer.vent("operator stop")
    assert first.stop
    reason = first.reason
    for t, angles, pressures in later:
        verdict = layer.filter(t, angles, pressures)
        assert verdict.stop
        assert verdict.pressure_mpa == (0.0,) * 6
        assert verdict.reason == reason  # the first reason is kept
    assert layer.stopped


def test_vent_stops_immediately_with_its_reason(params):
    layer = _layer(params)
    assert not layer.filter(0.0, HANGING, VALID_P).stop
    verdict = layer.vent("operator pressed stop")
    assert verdict.stop and verdict.pressure_mpa == (0.0,) * 6
    assert verdict.reason == "operator pressed stop"
    assert layer.filter(0.005, HANGING, VALID_P).pressure_mpa == (0.0,) * 6


def test_vent_without_a_reason_still_gives_one(params):
    verdict = _layer(params).vent()
    assert verdict.stop and isinstance(verdict.reason, str) and verdict.reason


def test_a_later_vent_does_not_overwrite_the_first_reason(params):
    layer = _layer(params)
    first = layer.filter(0.0, HANGING, [float("inf")] + [0.1] * 5)
    assert layer.vent("session ended").reason == first.reason


def test_defaults_fail_safe(params):
    # The shipped defaults stop at once (no debounce) on a real excursion, and a fresh layer
    # passes nothing it has not checked: the very first call with a bad reading is vented.
    assert params.safety.rom_debounce_s == 0.0
    fresh = _layer(params)
    assert fresh.filter(0.0, (float("nan"), 0.0), VALID_P).pressure_mpa == (0.0,) * 6
    fresh = _layer(params)
    assert fresh.filter(0.0, (), VALID_P).pressure_mpa == (0.0,) * 6
    fresh = _layer(params)
    assert fresh.filter(0.0, HANGING, ()).pressure_mpa == (0.0,) * 6
    fresh = _layer(params)
    assert fresh.filter(0.0, _angles("hip", 0, params.safety.rom_tolerance_rad + 1e-3), VALID_P).stop
