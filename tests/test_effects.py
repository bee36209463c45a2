"""Effects: how a real rig differs from the nominal model (controller/sim/effects.py), how
PlantModel.build applies them, and that each one changes the simulated motion the way physics says.

Frame (docs/conventions.md): hip_rad = th1 (pi/2 hangs, increasing = extension), knee_rad = th2
(positive = flexion). Moment arm r = -dL/dq: tension drives q up when r > 0.

Two scenarios recur:
* HOLD: constant co-contraction with an imbalance (hip flexed ~0.09 rad, knee flexed ~0.54 rad),
  started from its exact static equilibrium;
* the locked-knee pendulum: the knee extensor pins the knee on its extension stop, so the leg is one
  rigid compound pendulum about the hip, with closed-form period and decay. Near the hanging
  posture the vented hip and bi-articular muscles are slack (checked), so only gravity, the joint
  terms and the effect act on the hip.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, fsolve

from controller.sim.effects import ALLOWED_WHERE, ESTIMATE_KEYS, Effect, EffectError, make_effect, parse_effect, parse_effects
from controller.model.geometry import MuscleGeometry
from controller.model.facts import MUSCLE_NAMES
from controller.sim.plant import Plant, PlantModel, reference_accel

HALF_PI = math.pi / 2.0
HIP_FLEXOR, HIP_EXTENSOR, KNEE_FLEXOR, KNEE_EXTENSOR, BI_FLEXOR, BI_EXTENSOR = range(6)
HOLD = [0.22, 0.18, 0.2, 0.2, 0.05, 0.05]
KNEE_LOCK = [0.0, 0.0, 0.0, 0.4, 0.0, 0.0]
DT = 0.001


def build(params, *specs):
    return PlantModel.build(params, parse_effects(list(specs)))


# ================================================================== parsing
@pytest.mark.parametrize("text, cause, where, value", [
    ("hysteresis=15", "hysteresis", "all", 15.0),
    ("extra_mass:shank=0.5", "extra_mass", "shank", 0.5),
    ("muscle_weakness:knee_extensor=0.7", "muscle_weakness", "knee_extensor", 0.7),
    ("  pneumatic_delay : bi_flexor = 2e-2 ", "pneumatic_delay", "bi_flexor", 0.02),
    ("sensor_offset:hip=-0.01", "sensor_offset", "hip", -0.01),
    ("coulomb_friction:all=0.3", "coulomb_friction", "all", 0.3),
    ("supply_limit=0.3", "supply_limit", "all", 0.3),
    ("pneumatic_delay=0", "pneumatic_delay", "all", 0.0),  # inclusive lower bounds
    ("muscle_weakness=2", "muscle_weakness", "all", 2.0),  # and upper bounds
    ("supply_limit=0.5", "supply_limit", "all", 0.5),
    ("sensor_offset:knee=-0.5", "sensor_offset", "knee", -0.5),
])
def test_parse_effect_accepts_the_command_line_forms(text, cause, where, value):
    e = parse_effect(text)
    assert (e.cause, e.where, e.value) == (cause, where, value)
    assert e.estimate_key == ESTIMATE_KEYS[cause]


def test_parse_effects_splits_comma_separated_lists_in_order():
    effects = parse_effects(["hysteresis=15,extra_mass:shank=0.5", "pneumatic_lag=0.08,", "sensor_offset:hip=0.01"])
    assert [(e.cause, e.where, e.value) for e in effects] == [
        ("hysteresis", "all", 15.0), ("extra_mass", "shank", 0.5), ("pneumatic_lag", "all", 0.08),
        ("sensor_offset", "hip", 0.01)]
    assert parse_effects([]) == ()


@pytest.mark.parametrize("text, fragments", [
    ("backlash=2", ["unknown effect", "backlash", "hysteresis"]),  # lists the known causes
    ("extra_mass:hip=0.5", ["extra_mass", "hip", "thigh", "shank"]),
    ("extra_mass=0.5", ["extra_mass", "thigh", "shank"]),  # a point mass needs a segment
    ("supply_limit:hip=0.3", ["supply_limit", "hip"]),
    ("coulomb_friction:hip_flexor=1", ["coulomb_friction", "hip_flexor"]),
    ("muscle_weakness:quadriceps=0.5", ["muscle_weakness", "quadriceps"]),
    ("extra_mass:shank=-1", ["extra_mass", "mass_kg", "-1"]),
    ("pneumatic_lag=0", ["pneumatic_lag", "time_constant_s", "0"]),
    ("muscle_weakness=0", ["muscle_weakness", "force_factor"]),
    ("supply_limit=0.6", ["supply_limit", "pressure_mpa", "0.6"]),
    ("pneumatic_delay=-0.01", ["pneumatic_delay", "delay_s"]),
    ("hysteresis=-1", ["hysteresis", "force_n"]),
    ("viscous_friction:knee=-0.1", ["viscous_friction"]),
    ("sensor_offset:hip=0.6", ["sensor_offset", "offset_rad"]),
    ("hysteresis=nan", ["hysteresis", "nan"]),
    ("hysteresis=inf", ["hysteresis", "inf"]),
    ("hysteresis=abc", ["hysteresis=abc", "not a number"]),
    ("hysteresis=", ["not a number"]),
    ("hysteresis", ["hysteresis", "cause[:where]=value"]),
])
def test_parse_effect_rejects_bad_effects_with_a_one_line_message(text, fragments):
    with pytest.raises(EffectError) as info:
        parse_effect(text)
    message = str(info.value)
    assert "\n" not in message and message.strip()
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_parse_effects_rejects_a_bad_item_of_a_list():
    with pytest.raises(EffectError, match="backlash"):
        parse_effects(["hysteresis=15,backlash=2"])


def test_effect_error_is_a_value_error_and_make_effect_raises_it():
    assert issubclass(EffectError, ValueError)
    with pytest.raises(EffectError):
        make_effect("extra_mass", "all", 1.0)


_RANGES = {  # the documented ranges (effects.py), for drawing valid values
    "pneumatic_lag": (1e-4, 2.0), "pneumatic_delay": (0.0, 0.5), "hysteresis": (0.0, 500.0),
    "coulomb_friction": (0.0, 20.0), "viscous_friction": (0.0, 50.0), "extra_mass": (0.0, 20.0),
    "passive_stiffness": (0.0, 500.0), "sensor_offset": (-0.5, 0.5), "muscle_weakness": (1e-4, 2.0),
    "supply_limit": (1e-4, 0.5),
}


@st.composite
def effects(draw):
    cause = draw(st.sampled_from(sorted(ESTIMATE_KEYS)))
    where = draw(st.sampled_from(ALLOWED_WHERE[cause]))
    value = draw(st.floats(*_RANGES[cause]))
    return make_effect(cause, where, value)


@settings(max_examples=300, deadline=None)
@given(effect=effects())
def test_spec_round_trips_through_parse_effect(effect):
    """Session metadata records effects by spec(); a replay parses them back: exactly."""
    text = effect.spec()
    assert parse_effect(text) == effect
    assert ("=" in text) and text.startswith(effect.cause)
    assert (":" in text) == (effect.where != "all")


def test_spec_keeps_the_short_form_for_short_values():
    assert parse_effect("hysteresis=15").spec() == "hysteresis=15"
    assert parse_effect("extra_mass:shank=0.5").spec() == "extra_mass:shank=0.5"


# ============================================================ PlantModel.build
PER_ITEM_FIELDS = ("time_constant_s", "dead_time_s", "hysteresis_n", "force_factor", "damping_nms_per_rad",
                   "coulomb_nm", "stiffness_nm_per_rad", "sensor_offset_rad")


def model_values(model: PlantModel) -> dict:
    """Every number of a model, flat: {field or dynamics.field: value}."""
    out = {f.name: getattr(model, f.name) for f in dataclasses.fields(model) if f.name not in ("dynamics", "effects")}
    out.update({f"dynamics.{f.name}": getattr(model.dynamics, f.name) for f in dataclasses.fields(model.dynamics)})
    return out


def nominal_with(changes: dict, nominal: dict) -> dict:
    out = dict(nominal)
    for key, value in changes.items():
        if isinstance(value, dict):  # {index: value} into a per-item tuple
            items = list(nominal[key])
            for i, v in value.items():
                items[i] = v
            value = tuple(items)
        out[key] = value
    return out


M1, M2 = 1.34, 0.97  # paper Table 3


@pytest.mark.parametrize("spec, changes", [
    ("pneumatic_lag=0.1", {"time_constant_s": (0.1,) * 6}),
    ("pneumatic_lag:knee_flexor=0.1", {"time_constant_s": {KNEE_FLEXOR: 0.1}}),
    ("pneumatic_delay:bi_extensor=0.02", {"dead_time_s": {BI_EXTENSOR: 0.02}}),
    ("hysteresis=12", {"hysteresis_n": (12.0,) * 6}),
    ("hysteresis:hip_extensor=12", {"hysteresis_n": {HIP_EXTENSOR: 12.0}}),
    ("coulomb_friction:knee=0.7", {"coulomb_nm": (0.0, 0.7)}),
    ("coulomb_friction=0.7", {"coulomb_nm": (0.7, 0.7)}),
    ("viscous_friction:hip=1.2", {"damping_nms_per_rad": (1.2, 0.1)}),  # the total, nominal replaced
    ("extra_mass:thigh=0.4", {"dynamics.thigh_mass_kg": M1 + 0.4}),
    ("extra_mass:shank=0.4", {"dynamics.shank_mass_kg": M2 + 0.4}),
    ("passive_stiffness:hip=3", {"stiffness_nm_per_rad": (3.0, 0.0)}),
    ("sensor_offset:knee=-0.02", {"sensor_offset_rad": (0.0, -0.02)}),
    ("muscle_weakness:knee_extensor=0.6", {"force_factor": {KNEE_EXTENSOR: 0.6}}),
    ("muscle_weakness=0.6", {"force_factor": (0.6,) * 6}),
    ("supply_limit=0.3", {"supply_mpa": 0.3}),
])
def test_build_applies_each_effect_to_its_field_and_only_there(params, spec, changes):
    nominal = PlantModel.build(params)
    model = build(params, spec)
    assert model.effects == parse_effects([spec])
    expected = nominal_with(changes, model_values(nominal))
    got = model_values(model)
    assert got.keys() == expected.keys()
    for key in got:
        if isinstance(got[key], (int, float, tuple)):  # numbers, per-item and nested tuples
            assert np.allclose(np.asarray(got[key], float), np.asarray(expected[key], float), rtol=0.0, atol=1e-15), key
        else:  # geometry, PAM model, integrator name
            assert got[key] == expected[key], key


def test_nominal_build_carries_the_parameter_file(params):
    m = PlantModel.build(params)
    assert m.time_constant_s == (0.05,) * 6 and m.dead_time_s == (0.0,) * 6
    assert m.hysteresis_n == (0.0,) * 6 and m.force_factor == (1.0,) * 6
    assert m.damping_nms_per_rad == (0.3, 0.1) and m.coulomb_nm == (0.0, 0.0)
    assert m.stiffness_nm_per_rad == (0.0, 0.0) and m.sensor_offset_rad == (0.0, 0.0)
    assert m.supply_mpa == 0.5 and m.noise_rad == 0.002
    assert (m.dynamics.thigh_mass_kg, m.dynamics.shank_mass_kg) == (M1, M2)


# ================================================================ scenarios
def equilibrium(model, p, guess=(1.5, 0.5)):
    q, _, ier, msg = fsolve(lambda q: reference_accel(model, q[0], q[1], 0.0, 0.0, p)[:2], guess,
                            full_output=True, xtol=1e-13)
    assert ier == 1, msg
    return float(q[0]), float(q[1])


@pytest.fixture(scope="module")
def hold_posture(params):
    return equilibrium(PlantModel.build(params), HOLD)


def settle(model, start, p, seconds=4.0):
    """Posture after holding constant pressures (from their settled regulator output)."""
    plant = Plant(model, 0.005)
    plant.reset(*start, pressure_mpa=p)
    plant.command(p)
    plant.advance(seconds)
    s = plant.state
    assert abs(s.hip_rad_s) < 1e-4 and abs(s.knee_rad_s) < 1e-4  # settled
    return np.array([s.hip_rad, s.knee_rad])


def step_response(model, start, before, after, seconds, dt=DT):
    """From rest under ``before`` (settled), command ``after`` at t = 0; sample every plant step.
    Returns times and rows (hip, knee, six pressures)."""
    plant = Plant(model, 0.005)
    plant.reset(*start, pressure_mpa=before)
    plant.command(after)
    t, rows = [0.0], [[plant.state.hip_rad, plant.state.knee_rad, *plant.state.pressure_mpa]]
    for k in range(1, int(round(seconds / dt)) + 1):
        plant.advance(dt)
        t.append(k * dt)
        rows.append([plant.state.hip_rad, plant.state.knee_rad, *plant.state.pressure_mpa])
    return np.array(t), np.array(rows)


def locked_knee(model):
    """The compound pendulum of the leg with the knee locked at its extension stop:
    equilibrium hip angle, inertia about the hip, gravity (+ passive) stiffness, decay rate."""
    lo2 = model.end_stops_rad[1][0]
    ka, kb, kc, kg1, kg2 = model.dynamics._consts
    stiff = model.stiffness_nm_per_rad[0]
    q_eq = brentq(lambda q: -kg1 * math.cos(q) - kg2 * math.cos(q + lo2) + stiff * (q - HALF_PI), 1.2, 1.9)
    inertia = ka + 2.0 * kb * math.cos(lo2)
    k = kg1 * math.sin(q_eq) + kg2 * math.sin(q_eq + lo2) + stiff
    sigma = model.damping_nms_per_rad[0] / (2.0 * inertia)
    return q_eq, inertia, k, sigma


def locked_knee_swing(model, offset, seconds):
    """Release the hip ``offset`` from the locked-knee equilibrium; hip deviation every plant step."""
    q_eq = locked_knee(model)[0]
    lo2 = model.end_stops_rad[1][0]
    plant = Plant(model, DT)
    plant.reset(q_eq + offset, lo2, pressure_mpa=KNEE_LOCK)
    x = [offset]
    for k in range(int(round(seconds / DT))):
        plant.command(KNEE_LOCK)
        plant.advance(DT)
        assert plant.state.knee_rad == lo2  # the knee stays locked on its stop
        if k % 50 == 0:  # nothing but the knee extensor pulls
            forces = plant.muscle_forces_n()
            assert all(f == 0.0 for i, f in enumerate(forces) if i != KNEE_EXTENSOR)
        x.append(plant.state.hip_rad - q_eq)
    return np.arange(len(x)) * DT, np.array(x)


def upward_crossing_times(t, x):
    i = np.nonzero((x[:-1] < 0.0) & (x[1:] >= 0.0))[0]
    return t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])


def maxima(x):
    i = np.nonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))[0] + 1
    return i, x[i]


def measured_period(t, x):
    return float(np.mean(np.diff(upward_crossing_times(t, x))))


def predicted_period(model):
    _, inertia, k, sigma = locked_knee(model)
    return 2.0 * math.pi / math.sqrt(k / inertia - sigma * sigma)


def measured_decay_rate(t, x):
    i, peaks = maxima(x)
    return -float(np.polyfit(t[i], np.log(peaks), 1)[0])


# Small-amplitude pendulum: the period grows by ~th0^2/16 (5.6e-5 at 0.03 rad); the midpoint
# rule at 1 kHz shifts the frequency by ~(omega dt)^2 / 24 ~ 1e-6. Allow 1e-4.
PERIOD_REL_TOL = 1e-4
SWING_RAD = 0.03


# ============================================================ one test per effect
def test_pneumatic_lag_makes_pressure_and_angle_respond_later(params, hold_posture):
    """First-order lag: a pressure step reaches 63.2 % (1 - 1/e) of its size at t = tau. The
    joint is driven by the pressure, so its response is delayed as well."""
    after = list(HOLD)
    after[HIP_FLEXOR] += 0.05
    results = {}
    for tau in (0.05, 0.15):
        model = build(params, f"pneumatic_lag={tau}") if tau != 0.05 else PlantModel.build(params)
        t, rows = step_response(model, hold_posture, HOLD, after, 0.5)
        p = rows[:, 2 + HIP_FLEXOR]
        t63 = t[np.argmax(p >= HOLD[HIP_FLEXOR] + (1.0 - math.exp(-1.0)) * 0.05)]
        assert tau <= t63 <= tau + DT  # sampled every plant step
        t_move = t[np.argmax(np.abs(rows[:, 0] - hold_posture[0]) > 0.01)]
        results[tau] = t_move
    assert results[0.15] > results[0.05]


def test_pneumatic_delay_shifts_the_whole_response_by_the_delay(params, hold_posture):
    """Dead time d: nothing changes before d, then exactly the nominal response, shifted by d."""
    after = list(HOLD)
    after[HIP_FLEXOR] += 0.05
    after[KNEE_EXTENSOR] -= 0.03
    delay = 0.03
    t, nominal = step_response(PlantModel.build(params), hold_posture, HOLD, after, 0.6)
    _, delayed = step_response(build(params, f"pneumatic_delay={delay}"), hold_posture, HOLD, after, 0.6)
    shift = int(round(delay / DT))
    assert np.abs(delayed[: shift + 1] - delayed[0]).max() < 1e-9  # at rest in equilibrium
    assert np.abs(delayed[shift:] - nominal[: len(t) - shift]).max() < 1e-9
    assert np.abs(nominal[shift:, 0] - nominal[shift, 0]).max() > 0.01  # the response is real


def muscle_loop(model, start, seconds=4.0):
    """Hip flexor at a constant 0.2 MPa while the hip extensor's command oscillates (1 Hz) and
    moves the hip: the flexor's length, speed and force every control period (last half)."""
    p = np.array([0.2, 0.2, 0.2, 0.2, 0.05, 0.05])
    plant = Plant(model, 0.005)
    plant.reset(*start, pressure_mpa=p)
    rows = []
    for k in range(int(seconds / 0.005)):
        s = plant.state
        g = model.geometry.at(s.hip_rad, s.knee_rad)
        speed = -(g.moment_arm_hip_m[HIP_FLEXOR] * s.hip_rad_s)  # dL/dt = -r qd
        rows.append((g.length_m[HIP_FLEXOR], speed, plant.muscle_forces_n()[HIP_FLEXOR], s.hip_rad))
        cmd = p.copy()
        cmd[HIP_EXTENSOR] = 0.2 + 0.03 * math.sin(2 * math.pi * k * 0.005)
        plant.command(cmd)
        plant.advance(0.005)
    return np.array(rows[len(rows) // 2:])


def force_gap_at_mid_length(rows, min_speed):
    """Force while lengthening minus force while shortening, both at the middle length (a linear
    fit of each branch over the central 30 % of the length range)."""
    length, speed, force = rows[:, 0], rows[:, 1], rows[:, 2]
    mid, span = 0.5 * (length.min() + length.max()), np.ptp(length)
    near = np.abs(length - mid) < 0.15 * span
    fits = []
    for branch in (speed > min_speed, speed < -min_speed):
        sel = near & branch
        assert sel.sum() >= 10
        fits.append(np.polyval(np.polyfit(length[sel] - mid, force[sel], 1), 0.0))
    return fits[0] - fits[1]


def test_hysteresis_makes_force_higher_lengthening_than_shortening_and_damps_motion(params):
    """At one length and one (constant) pressure the nominal PAM force is one number; with a
    hysteresis half-width H it is higher by H while lengthening and lower by H while shortening
    (smoothed by tanh(L_dot / 10 mm/s): over 20 mm/s at least 2H tanh(2) = 1.93 H apart)."""
    h = 15.0
    nominal = PlantModel.build(params)
    start = equilibrium(nominal, [0.2, 0.2, 0.2, 0.2, 0.05, 0.05])
    rows_nom = muscle_loop(nominal, start)
    rows_h = muscle_loop(build(params, f"hysteresis:hip_flexor={h}"), start)
    assert abs(force_gap_at_mid_length(rows_nom, 0.02)) < 0.05 * h
    gap = force_gap_at_mid_length(rows_h, 0.02)
    assert 2 * h * math.tanh(2.0) - 0.05 * h < gap < 2 * h + 0.05 * h
    # The loop dissipates: the same drive moves the leg less, the more so with all muscles hysteretic.
    amplitude = {name: np.ptp(r[:, 3]) for name, r in (
        ("nominal", rows_nom), ("flexor", rows_h), ("all", muscle_loop(build(params, f"hysteresis={h}"), start)))}
    assert amplitude["all"] < amplitude["flexor"] < amplitude["nominal"]


def test_viscous_friction_sets_the_decay_rate_of_the_free_swing(params):
    """Linear damped pendulum: amplitude ~ exp(-sigma t), sigma = b / (2 I) (logarithmic decrement
    sigma T). More joint damping, faster decay, in exact proportion."""
    rates = {}
    for b in (0.3, 1.0):
        model = build(params, f"viscous_friction:hip={b}") if b != 0.3 else PlantModel.build(params)
        t, x = locked_knee_swing(model, SWING_RAD, 5.0)
        sigma = locked_knee(model)[3]
        rates[b] = measured_decay_rate(t, x)
        assert rates[b] == pytest.approx(sigma, rel=1e-3)
    assert rates[1.0] > rates[0.3]


def test_coulomb_friction_takes_a_fixed_decrement_per_swing_and_stops_it(params):
    """With viscous damping (factor r = exp(-sigma T/2) per half swing) and Coulomb torque C, a half
    swing runs about an offset c = C/k on the side it came from: a_1 = (a_0 - c) r - c. The
    nominal leg loses only the factor r. Coulomb friction stops small swings for good, where
    viscous damping only shrinks them geometrically."""
    coulomb = 0.2
    model = build(params, f"coulomb_friction:hip={coulomb}")
    nominal = PlantModel.build(params)
    _, _, k, _ = locked_knee(model)
    r = math.exp(-locked_knee(model)[3] * predicted_period(model) / 2.0)
    c = coulomb / k
    a0 = 0.15
    t, x = locked_knee_swing(model, a0, 3.0)
    _, xn = locked_knee_swing(nominal, a0, 3.0)
    first_trough, first_trough_nominal = maxima(-x)[1][0], maxima(-xn)[1][0]  # magnitudes
    # Pendulum nonlinearity (~th^2 / 8 of the stiffness) and the tanh smoothing near the turning
    # points: a few 0.1 % of the swing; allow 5 % of the Coulomb decrement 2c (~2.5 mrad).
    assert abs(first_trough - ((a0 - c) * r - c)) < 0.05 * 2 * c
    assert first_trough_nominal == pytest.approx(a0 * r, abs=0.05 * 2 * c)
    late = t > 2.5
    assert np.abs(x[late]).max() < 0.1 * np.abs(xn[late]).max()


def test_extra_mass_on_the_shank_lowers_it_and_changes_the_swing_as_a_compound_pendulum(params, hold_posture):
    """Static: the equilibrium under the same pressures moves so that the added weight sinks
    (its work on the displacement dq^T K dq > 0 for a stable posture): the shank's centre of mass
    ends lower, and the flexed knee extends toward hanging. Dynamic: compound pendulum
    T = 2 pi sqrt(I / (m g d)); a point mass at the shank COM (0.55 m from the hip, beyond the
    equivalent length I/(m d) ~ 0.54 m) lengthens the period slightly."""
    viscous = "viscous_friction=3"  # for settling only, the same in both
    d21, d2 = params.links.thigh_length_m, params.links.shank_com_m
    nominal = settle(build(params, viscous), hold_posture, HOLD)
    heavy = settle(build(params, viscous, "extra_mass:shank=0.5"), hold_posture, HOLD)

    def shank_com_height(q):
        return -(d21 * math.sin(q[0]) + d2 * math.sin(q[0] + q[1]))

    assert shank_com_height(heavy) < shank_com_height(nominal) - 1e-4
    assert heavy[1] < nominal[1] - 1e-3  # the knee extends toward hanging (th2 -> 0)

    periods = {}
    for name, model in (("nominal", PlantModel.build(params)), ("heavy", build(params, "extra_mass:shank=0.5"))):
        t, x = locked_knee_swing(model, SWING_RAD, 5.0)
        periods[name] = measured_period(t, x)
        assert periods[name] == pytest.approx(predicted_period(model), rel=PERIOD_REL_TOL)
    assert periods["heavy"] > periods["nominal"] * (1 + 2 * PERIOD_REL_TOL)


def test_extra_mass_on_the_thigh_lowers_the_thigh(params, hold_posture):
    viscous = "viscous_friction=3"
    nominal = settle(build(params, viscous), hold_posture, HOLD)
    heavy = settle(build(params, viscous, "extra_mass:thigh=0.5"), hold_posture, HOLD)
    # The thigh hangs flexed (th1 < pi/2): its COM height -d1 sin th1 drops as th1 -> pi/2.
    assert hold_posture[0] < HALF_PI
    assert math.sin(heavy[0]) > math.sin(nominal[0])


def test_passive_stiffness_raises_the_natural_frequency_and_reduces_static_deflection(params, hold_posture):
    """A spring K about the hanging posture adds to the gravity stiffness: omega^2 = (k + K) / I.
    Under a constant muscle imbalance it stores 1/2 K |q - hang|^2, which the new equilibrium
    lowers (same argument as a weight): the deflection from hanging shrinks."""
    stiff = build(params, "passive_stiffness=5")
    nominal = PlantModel.build(params)
    periods = {}
    for name, model in (("nominal", nominal), ("stiff", stiff)):
        t, x = locked_knee_swing(model, SWING_RAD, 5.0)
        periods[name] = measured_period(t, x)
        assert periods[name] == pytest.approx(predicted_period(model), rel=PERIOD_REL_TOL)
    assert periods["stiff"] < periods["nominal"]
    hang = np.array([HALF_PI, 0.0])
    free = settle(build(params, "viscous_friction=3"), hold_posture, HOLD)
    sprung = settle(build(params, "viscous_friction=3", "passive_stiffness=5"), hold_posture, HOLD)
    assert np.linalg.norm(sprung - hang) < np.linalg.norm(free - hang) - 1e-3


@pytest.mark.parametrize("offset", [(0.03, 0.0), (-0.02, 0.04)])
def test_sensor_offset_shifts_the_readings_not_the_motion(params, hold_posture, offset):
    nominal = PlantModel.build(params)
    shifted = build(params, f"sensor_offset:hip={offset[0]}", f"sensor_offset:knee={offset[1]}")
    runs = []
    for model in (nominal, shifted):
        plant = Plant(model, 0.005, seed=11)
        plant.reset(*hold_posture, pressure_mpa=HOLD)
        rows = []
        for k in range(400):
            cmd = list(HOLD)
            cmd[HIP_FLEXOR] += 0.02 * math.sin(2 * math.pi * k * 0.005)
            reading = plant.sense()
            rows.append((plant.state.hip_rad, plant.state.knee_rad, *reading))
            plant.command(cmd)
            plant.advance(0.005)
        runs.append(np.array(rows))
    base, off = runs
    assert np.array_equal(base[:, :2], off[:, :2])  # the true motion is untouched
    # Same seed, same noise: the readings differ by exactly the offset; on average,
    # reading - true = offset within 5 standard errors of the mean.
    assert np.allclose(off[:, 2:] - base[:, 2:], offset, rtol=0.0, atol=1e-12)
    err = off[:, 2:] - off[:, :2]
    assert np.all(np.abs(err.mean(axis=0) - offset) < 5 * 0.002 / math.sqrt(len(err)))


@settings(max_examples=50, deadline=None)
@given(q1=st.floats(HALF_PI - 0.6, HALF_PI + 0.6), q2=st.floats(0.0, 1.25), v1=st.floats(-3, 3), v2=st.floats(-3, 3),
       p=st.lists(st.floats(0.0, 0.5), min_size=6, max_size=6), muscle=st.sampled_from(range(6)),
       factor=st.floats(0.1, 2.0))
def test_muscle_weakness_scales_that_muscles_force_only(params, q1, q2, v1, v2, p, muscle, factor):
    nominal = PlantModel.build(params)
    weak = PlantModel.build(params, [make_effect("muscle_weakness", MUSCLE_NAMES[muscle], factor)])
    f_nom = reference_accel(nominal, q1, q2, v1, v2, p)[2]
    f_weak = reference_accel(weak, q1, q2, v1, v2, p)[2]
    for i in range(6):
        expected = f_nom[i] * (factor if i == muscle else 1.0)
        assert f_weak[i] == pytest.approx(expected, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("muscle, joint", [
    (HIP_FLEXOR, 0), (HIP_EXTENSOR, 0), (KNEE_FLEXOR, 1), (KNEE_EXTENSOR, 1)])
def test_muscle_weakness_lets_the_held_joint_sag_away_from_the_muscles_action(params, hold_posture, muscle, joint):
    """A muscle drives its joint in the direction of its moment arm's sign. Weakened, it gives
    up torque (1 - f) F r: the stable posture moves the other way, dq_j = -(K^-1)_jj (1 - f) F r_j
    with (K^-1)_jj > 0, i.e. against sign(r_j)."""
    g = MuscleGeometry.from_params(params).at(*hold_posture)
    arm = (g.moment_arm_hip_m, g.moment_arm_knee_m)[joint][muscle]
    viscous = "viscous_friction=3"
    nominal = settle(build(params, viscous), hold_posture, HOLD)
    weak = settle(PlantModel.build(params, parse_effects([viscous]) + (
        make_effect("muscle_weakness", MUSCLE_NAMES[muscle], 0.8),)), hold_posture, HOLD)
    assert (weak[joint] - nominal[joint]) * math.copysign(1.0, arm) < -1e-3
    # And anatomically: weak hip flexor -> hip extends (th1 up); weak knee extensor -> knee flexes.
    expected_sign = {HIP_FLEXOR: 1, HIP_EXTENSOR: -1, KNEE_FLEXOR: -1, KNEE_EXTENSOR: 1}[muscle]
    assert (weak[joint] - nominal[joint]) * expected_sign > 0


def test_supply_limit_makes_commands_above_it_act_as_commands_at_it(params, hold_posture):
    supply = 0.25
    limited = build(params, f"supply_limit={supply}")
    n = 400
    t = np.arange(n) * 0.005
    high = np.array(HOLD) + 0.2 * np.sin(2 * np.pi * 1.3 * t)[:, None] * np.array([1, -1, 1, -1, 1, -1])
    high = np.clip(high, 0.0, 0.5)
    assert high.max() > supply + 0.1  # commands well above the supply
    clipped = np.minimum(high, supply)
    results = []
    for model, commands in ((limited, high), (limited, clipped), (PlantModel.build(params), clipped)):
        plant = Plant(model, 0.005)
        plant.reset(*hold_posture, pressure_mpa=np.minimum(HOLD, supply))
        rows = []
        for cmd in commands:
            s = plant.state
            rows.append((s.hip_rad, s.knee_rad, *s.pressure_mpa))
            plant.command(cmd)
            plant.advance(0.005)
        results.append(np.array(rows))
    assert results[0][:, 2:].max() <= supply
    assert np.array_equal(results[0], results[1])
    assert np.array_equal(results[1], results[2])  # the supply acts only through the regulators


@pytest.mark.parametrize("specs", [
    ["extra_mass:shank=0.3,extra_mass:shank=0.2"],  # was summed
    ["supply_limit=0.3", "supply_limit=0.4"],  # was the minimum
    ["hysteresis=10", "hysteresis:hip_flexor=5"],  # was overwritten, order-dependent
    ["sensor_offset:knee=0.01", "sensor_offset=0.02"],
])
def test_one_rule_for_repetition_a_cause_sets_one_value_per_target(specs):
    with pytest.raises(EffectError, match="both set"):
        parse_effects(specs)
    # Different targets of one cause are not repeats.
    assert len(parse_effects(["extra_mass:shank=0.3", "extra_mass:thigh=0.2", "hysteresis:hip_flexor=5",
                              "hysteresis:bi_flexor=2"])) == 4
