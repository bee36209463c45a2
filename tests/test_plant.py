"""The simulated orthosis (controller/sim/plant.py, controller/sim/kernel.py).

Frame (docs/conventions.md): hip_rad = th1, the absolute thigh angle, pi/2 hangs down and
increasing th1 extends the hip; knee_rad = th2, relative, positive = flexion. Moment arm
r = -dL/dq: muscle tension drives q up when r > 0 (the hip flexor's hip arm is negative).

What is held here:
1. the kernel's right-hand side, geometry and step equal the readable model-core ones;
2. the default midpoint integrator at 1 kHz stays far below the sensor noise from RK4 at 10 kHz;
3. plant basics: rest, energy, end stops (as contacts), regulator lag, supply, dead time;
4. BatchPlant equals B scalar Plants step for step;
5. seeded, correctly scaled sensor noise.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad, solve_ivp
from scipy.optimize import fsolve

from array import array

from controller.sim import kernel
from controller.sim.effects import parse_effects
from controller.model.params import default_params, default_params_text, params_from_dict
from controller.sim.plant import BatchPlant, Plant, PlantModel, reference_accel

HALF_PI = math.pi / 2.0
HIP_FLEXOR, HIP_EXTENSOR, KNEE_FLEXOR, KNEE_EXTENSOR, BI_FLEXOR, BI_EXTENSOR = range(6)
# Hard end stops (docs/conventions.md: hip pi/2 +- 0.7, knee -0.05 to 1.3), as the parameter file
# spells them: a clipped joint sits exactly on these floats.
HIP_STOPS, KNEE_STOPS = default_params().joints.end_stops_rad
NOISE_RAD = 0.002  # potentiometer noise, 1 sigma
TAU_S = 0.05  # nominal regulator lag
VENTED = [0.0] * 6

# Every effect that enters the right-hand side, both joints given different values so that each
# per-joint term is exercised and a swapped index would show.
RHS_EFFECTS = (
    "hysteresis=15,coulomb_friction:hip=0.4,coulomb_friction:knee=0.25,passive_stiffness:hip=2.5,"
    "passive_stiffness:knee=4,muscle_weakness:knee_extensor=0.7,muscle_weakness:bi_flexor=1.2,"
    "extra_mass:shank=0.6,extra_mass:thigh=0.3,viscous_friction:hip=0.8,viscous_friction:knee=0.45"
)

# The kernel is the readable model rewritten in closed form: only rounding may differ. 1e-10 of the
# acceleration (with a 1 rad/s^2 floor: the terms summed are up to ~1e3 rad/s^2, so rounding
# is ~1e-13 rad/s^2 even where they cancel).
RHS_REL_TOL = 1e-10
GEOMETRY_TOL_M = 1e-12

hip_in_stops = st.floats(*HIP_STOPS)
knee_in_stops = st.floats(*KNEE_STOPS)
rates = st.floats(-10.0, 10.0)
pressures = st.lists(st.floats(0.0, 0.5), min_size=6, max_size=6)


def params_with(**sections):
    """The default parameter file with some keys replaced (e.g. simulator={"integrator": "rk4"})."""
    data = tomllib.loads(default_params_text())
    for section, values in sections.items():
        data[section].update(values)
    return params_from_dict(data)


@pytest.fixture(scope="module")
def models(params):
    return {"nominal": PlantModel.build(params), "all_rhs_effects": PlantModel.build(params, parse_effects([RHS_EFFECTS]))}


def kernel_accel(model, q1, q2, v1, v2, p, dt_s=1e-3):
    """The kernel's right-hand side for one rig (without stop reactions: the free leg's)."""
    numbers = model.kernel_numbers(dt_s)
    x = array("d", [0.0] * kernel.STATE_SIZE)
    x[kernel.STATE_MID_PRESSURE:kernel.STATE_MID_PRESSURE + 6] = array("d", p)  # what the right-hand side reads
    out = []
    for row in numbers:
        out.append(kernel.accel(array("d", row), model.geometry.kernel_rows, x, q1, q2, v1, v2)[:2])
    return out[0] if len(out) == 1 else out


def kernel_step(model, dt_s, q1, q2, v1, v2, p, u, n):
    x = array("d", [q1, q2, v1, v2, *p] + [0.0] * (kernel.STATE_SIZE - 10))
    kernel.step(array("d", model.kernel_numbers(dt_s)[0]), model.geometry.kernel_rows, x, array("d", u), n)
    return x[0], x[1], x[2], x[3], list(x[4:10])


def close_accel(a, ref) -> bool:
    return abs(a - ref) <= RHS_REL_TOL * max(abs(ref), 1.0)


def equilibrium(model, p, guess=(1.5, 0.5)):
    """Static posture (zero accelerations at rest) under constant pressures."""
    q, _, ier, msg = fsolve(lambda q: reference_accel(model, q[0], q[1], 0.0, 0.0, p)[:2], guess,
                            full_output=True, xtol=1e-13)
    assert ier == 1, msg
    return float(q[0]), float(q[1])


def run_logged(plant: Plant, commands) -> np.ndarray:
    """Drive a plant as a session log records it: per control instant, record the state, then
    command, then advance one control period. Rows: hip, knee, hip_s, knee_s, six pressures."""
    rows = []
    for cmd in commands:
        s = plant.state
        rows.append([s.hip_rad, s.knee_rad, s.hip_rad_s, s.knee_rad_s, *s.pressure_mpa])
        plant.command(cmd)
        plant.advance(plant.control_period_s)
    return np.array(rows)


def co_contraction_schedule(n: int, period_s: float, amplitude_mpa: float = 0.02) -> np.ndarray:
    """Commands (n, 6) changing every period: antagonist pairs around 0.2 MPa (bi-articulars
    around 0.1 MPa) with opposite sinusoidal imbalances at unrelated frequencies."""
    t = np.arange(n) * period_s
    s1 = np.sin(2 * np.pi * 0.7 * t)
    s2 = np.sin(2 * np.pi * 1.1 * t + 0.5)
    s3 = np.sin(2 * np.pi * 0.4 * t + 1.0)
    a = amplitude_mpa
    return np.stack([0.2 - a * s1, 0.2 + a * s1, 0.2 + a * s2, 0.2 - a * s2, 0.1 - a * s3, 0.1 + a * s3], axis=-1)


# ============================================================ 1. kernel == readable
@pytest.mark.parametrize("which", ["nominal", "all_rhs_effects"])
@settings(max_examples=150, deadline=None)
@given(q1=hip_in_stops, q2=knee_in_stops, v1=rates, v2=rates, p=pressures)
def test_kernel_accel_equals_reference_accel(models, which, q1, q2, v1, v2, p):
    a1, a2 = kernel_accel(models[which], q1, q2, v1, v2, p)
    r1, r2, _ = reference_accel(models[which], q1, q2, v1, v2, p)
    assert close_accel(a1, r1) and close_accel(a2, r2), ((a1, a2), (r1, r2))


@settings(max_examples=40, deadline=None)
@given(q1=hip_in_stops, q2=knee_in_stops, v1=rates, v2=rates, p=pressures)
def test_stacked_kernel_numbers_give_each_variant_its_own_accel(params, q1, q2, v1, v2, p):
    specs = ["", RHS_EFFECTS, "passive_stiffness:knee=3", "hysteresis:bi_extensor=40,extra_mass:thigh=1",
             "muscle_weakness=0.5,coulomb_friction:knee=1"]
    variants = [PlantModel.build(params, parse_effects([s] if s else [])) for s in specs]
    stacked = PlantModel.stack(variants)
    assert stacked.size == len(variants)
    for b, (a1, a2) in enumerate(kernel_accel(stacked, q1, q2, v1, v2, p)):
        r1, r2, _ = reference_accel(variants[b], q1, q2, v1, v2, p)
        assert close_accel(a1, r1) and close_accel(a2, r2), specs[b]


@settings(max_examples=300, deadline=None)
@given(q1=hip_in_stops, q2=knee_in_stops)
def test_closed_form_geometry_equals_point_model_kernel(models, q1, q2):
    geometry = models["nominal"].geometry
    fast, slow = geometry.at(q1, q2), geometry.at_reference(q1, q2)
    for name in ("length_m", "contraction", "moment_arm_hip_m", "moment_arm_knee_m"):
        assert np.allclose(getattr(fast, name), getattr(slow, name), rtol=0.0, atol=GEOMETRY_TOL_M), name


def readable_step(model, dt, q1, q2, v1, v2, p, u):
    """One plant step as plant.py documents it, on the readable right-hand side: exact lag over
    the step, mid-step pressures held for the mechanics, midpoint rule or classic RK4."""
    pm = [pi + (ui - pi) * (1.0 - math.exp(-0.5 * dt / tau)) for pi, ui, tau in zip(p, u, model.time_constant_s)]
    pn = [pi + (ui - pi) * (1.0 - math.exp(-dt / tau)) for pi, ui, tau in zip(p, u, model.time_constant_s)]

    def f(a, b, c, d):
        return np.array(reference_accel(model, a, b, c, d, pm)[:2])

    q, v, h = np.array([q1, q2]), np.array([v1, v2]), 0.5 * dt
    k1 = f(*q, *v)
    if model.integrator == "midpoint":
        k2 = f(*(q + h * v), *(v + h * k1))
        return q + dt * (v + h * k1), v + dt * k2, pn, max(abs(k1).max(), abs(k2).max())
    vb = v + h * k1
    k2 = f(*(q + h * v), *vb)
    vc = v + h * k2
    k3 = f(*(q + h * vb), *vc)
    vd = v + dt * k3
    k4 = f(*(q + dt * vc), *vd)
    qn = q + dt / 6.0 * (v + 2 * vb + 2 * vc + vd)
    vn = v + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return qn, vn, pn, max(abs(k).max() for k in (k1, k2, k3, k4))


@pytest.mark.parametrize("integrator", ["midpoint", "rk4"])
@pytest.mark.parametrize("which", ["nominal", "all_rhs_effects"])
@settings(max_examples=60, deadline=None)
@given(q1=st.floats(HIP_STOPS[0] + 0.05, HIP_STOPS[1] - 0.05), q2=st.floats(KNEE_STOPS[0] + 0.05, KNEE_STOPS[1] - 0.05),
       v1=rates, v2=rates, p=pressures, u=pressures)
def test_one_plant_step_is_the_documented_integrator_on_the_readable_rhs(models, integrator, which, q1, q2, v1, v2, p, u):
    model = dataclasses.replace(models[which], integrator=integrator)
    dt = 1e-3
    qn, vn, pn, k_max = readable_step(model, dt, q1, q2, v1, v2, p, u)
    assume(HIP_STOPS[0] < qn[0] < HIP_STOPS[1] and KNEE_STOPS[0] < qn[1] < KNEE_STOPS[1])  # no contact
    n1, n2, w1, w2, pc = kernel_step(model, dt, q1, q2, v1, v2, p, u, 1)
    # Each stage's acceleration may differ by RHS_REL_TOL (test above); a step scales it by dt.
    tol_v = 1e-12 + RHS_REL_TOL * dt * max(k_max, 1.0)
    assert abs(w1 - vn[0]) <= 4 * tol_v and abs(w2 - vn[1]) <= 4 * tol_v
    assert abs(n1 - qn[0]) <= 1e-12 + 4 * dt * tol_v and abs(n2 - qn[1]) <= 1e-12 + 4 * dt * tol_v
    assert np.allclose(pc, pn, rtol=0.0, atol=1e-15)


# ============================================================ 2. integrator accuracy
def test_midpoint_at_1khz_stays_within_a_tenth_of_the_sensor_noise_of_rk4_at_10khz(params):
    """The default integrator's error over 5 s of varied commands (changing every 5 ms) must be
    invisible to the sensors: below 0.1 x potentiometer noise = 2e-4 rad. The motion is kept off
    the end stops (a contact is resolved to one plant step, an O(dt) effect of its own)."""
    period, n = 0.005, 1000
    reference = PlantModel.build(params_with(simulator={"plant_rate_hz": 10000.0, "integrator": "rk4"}))
    default = PlantModel.build(params)
    assert default.integrator == "midpoint" and default.plant_rate_hz == 1000.0
    cmd = co_contraction_schedule(n, period)
    assert cmd.min() >= 0.05 and cmd.max() <= 0.3
    start = equilibrium(default, cmd[0], guess=(1.55, 0.7))
    runs = []
    for model in (default, reference):
        plant = Plant(model, period)
        plant.reset(*start, pressure_mpa=cmd[0])
        runs.append(run_logged(plant, cmd)[:, :2])
    mid, ref = runs
    # Preconditions: a real motion, away from the stops.
    assert np.all(np.ptp(ref, axis=0) > 0.2)
    assert ref[:, 0].min() > HIP_STOPS[0] + 0.05 and ref[:, 0].max() < HIP_STOPS[1] - 0.05
    assert ref[:, 1].min() > KNEE_STOPS[0] + 0.05 and ref[:, 1].max() < KNEE_STOPS[1] - 0.05
    assert np.abs(mid - ref).max() < 0.1 * NOISE_RAD


# ============================================================ 3. plant basics
def test_vented_leg_hanging_at_rest_stays_there(models):
    plant = Plant(models["nominal"], 0.005)
    plant.reset(HALF_PI, 0.0)
    for _ in range(400):  # 2 s
        plant.vent()
        plant.advance(0.005)
        s = plant.state
        assert abs(s.hip_rad - HALF_PI) <= 1e-9 and abs(s.knee_rad) <= 1e-9
        assert abs(s.hip_rad_s) <= 1e-9 and abs(s.knee_rad_s) <= 1e-9


def muscle_elastic_energy(model, q1, q2) -> float:
    """Energy stored in vented muscles: U = sum_i integral of max(F(0, y), 0) dL from the rest
    length (tension F does work -F dL on the leg, so tau = R^T F = -dU/dq)."""
    g = model.geometry.at(q1, q2)
    total = 0.0
    for m, length in zip(model.geometry.muscles, g.length_m):
        lm = m.rest_length_m
        value, _ = quad(lambda L: max(model.pam.polynomial_n(0.0, 1.0 - L / lm), 0.0), lm, length,
                        limit=200, epsabs=1e-13)
        total += value
    return total


def test_undamped_vented_free_swing_conserves_energy(params):
    """RK4 at 1 kHz on a ~0.7 Hz pendulum: energy error ~ (omega dt)^4 per radian of motion,
    ~1e-9 of the swing energy over 5 s. Allow 1e-4 of the swing energy.

    The knee's extension stop is only 0.05 rad from the hanging knee and a stop contact is
    inelastic, so the leg is released along the slow normal mode of the linearized pendulum
    (in which hip and knee swing nearly equally) with a 0.04 rad knee amplitude: it never
    touches a stop."""
    model = dataclasses.replace(PlantModel.build(params, parse_effects(["viscous_friction=0"])), integrator="rk4")
    assert model.damping_nms_per_rad == (0.0, 0.0)
    ka, kb, kc, kg1, kg2 = model.dynamics._consts
    mass = np.array([[ka + 2 * kb, kc + kb], [kc + kb, kc]])  # M at (pi/2, 0)
    stiffness = np.array([[kg1 + kg2, kg2], [kg2, kg2]])  # Hessian of the potential there
    w2, modes = np.linalg.eig(np.linalg.solve(mass, stiffness))
    slow = modes[:, int(np.argmin(w2))]
    start = (HALF_PI + 0.04 * slow[0] / slow[1], 0.04)
    assert abs(start[0] - HALF_PI) > 0.03  # the hip swings too

    def energy(q1, q2, v1, v2):
        return sum(model.dynamics.energy(q1, q2, v1, v2)) + muscle_elastic_energy(model, q1, q2)

    plant = Plant(model, 0.05)
    plant.reset(*start)
    e0 = energy(*start, 0.0, 0.0)
    swing = e0 - energy(HALF_PI, 0.0, 0.0, 0.0)
    assert swing > 0.005  # J: ~0.5 q^T K q for 0.04 rad at both joints
    for _ in range(100):  # 5 s
        plant.vent()
        plant.advance(0.05)
        s = plant.state
        assert HIP_STOPS[0] < s.hip_rad < HIP_STOPS[1] and KNEE_STOPS[0] < s.knee_rad < KNEE_STOPS[1]
        assert abs(energy(s.hip_rad, s.knee_rad, s.hip_rad_s, s.knee_rad_s) - e0) <= 1e-4 * swing


@pytest.mark.parametrize("muscle, joint, side", [
    (HIP_FLEXOR, 0, 0), (HIP_EXTENSOR, 0, 1), (KNEE_EXTENSOR, 1, 0), (KNEE_FLEXOR, 1, 1)])
def test_leg_driven_into_a_stop_never_passes_it_and_rests_on_it_without_velocity(models, muscle, joint, side):
    stop = (HIP_STOPS, KNEE_STOPS)[joint][side]
    into = -1.0 if side == 0 else 1.0  # the direction of motion into this stop
    cmd = list(VENTED)
    cmd[muscle] = 0.5
    plant = Plant(models["nominal"], 0.001)  # one plant step per control period: every step seen
    plant.reset(HALF_PI, 0.3)
    q, v = [], []
    for _ in range(3000):
        plant.command(cmd)
        plant.advance(0.001)
        q.append((plant.state.hip_rad, plant.state.knee_rad)[joint])
        v.append((plant.state.hip_rad_s, plant.state.knee_rad_s)[joint])
    q, v = np.array(q), np.array(v)
    assert np.all(into * (q - stop) <= 0.0)  # never beyond
    on = q == stop
    assert on.any()
    assert np.all(into * v[on] <= 0.0)  # on the stop, never moving into it
    # Resting: held exactly on the stop, at zero velocity, over the last second (the other joint's
    # transient, e.g. the knee swinging onto its own stop and kicking the thigh, is over by then:
    # knee damping 0.1 N m s/rad on ~0.05 kg m^2 decays in ~1 s).
    assert np.all(q[-1000:] == stop) and np.all(v[-1000:] == 0.0)


def locked_joint_rhs(model, p, locked: int, locked_value: float):
    """Right-hand side of the leg with one joint locked (an independent derivation of the
    contact): the free joint's row of M qdd = tau - C - g with the locked joint's qdd = qd = 0,
    so qdd_free = (tau_free - g_free) / M_free,free (C_free vanishes with the locked joint still)."""
    dyn = model.dynamics

    def rhs(_, y):
        q, w = y
        q1, q2 = (q, locked_value) if locked == 1 else (locked_value, q)
        v1, v2 = (w, 0.0) if locked == 1 else (0.0, w)
        g = model.geometry.at(q1, q2)
        forces = reference_accel(model, q1, q2, v1, v2, p)[2]
        free = 0 if locked == 1 else 1
        arms = g.moment_arm_hip_m if free == 0 else g.moment_arm_knee_m
        tau = sum(r * f for r, f in zip(arms, forces)) - model.damping_nms_per_rad[free] * w
        m11, _, m22 = dyn.mass_matrix(q1, q2)
        grav = dyn.gravity(q1, q2)[free]
        return [w, (tau - grav) / (m11 if free == 0 else m22)]

    return rhs


def test_knee_pushed_onto_its_stop_leaves_the_hip_swinging_as_a_rigid_pendulum(models):
    """A mono-articular knee extensor pressing the knee onto its extension stop exerts an internal
    torque between thigh and shank: the stop takes it, and the hip swings as one rigid pendulum.
    (A stop that only clipped the knee would pass the knee torque to the hip through the mass
    matrix coupling and drive the hip to its stop.)"""
    model = dataclasses.replace(models["nominal"], integrator="rk4")
    p = [0.0, 0.0, 0.0, 0.4, 0.0, 0.0]
    plant = Plant(model, 0.01)
    plant.reset(HALF_PI + 0.3, KNEE_STOPS[0], pressure_mpa=p)
    times = np.arange(1, 301) * 0.01
    sol = solve_ivp(locked_joint_rhs(model, p, 1, KNEE_STOPS[0]), (0.0, 3.0), [HALF_PI + 0.3, 0.0],
                    t_eval=times, rtol=1e-11, atol=1e-12, method="DOP853")
    for k, t in enumerate(times):
        plant.command(p)
        plant.advance(0.01)
        assert plant.state.knee_rad == KNEE_STOPS[0] and plant.state.knee_rad_s == 0.0
        # RK4 at 1 kHz on a ~0.7 Hz swing: ~1e-9 rad; 1e-6 rad is far below the 0.3 rad swing.
        assert abs(plant.state.hip_rad - sol.y[0, k]) < 1e-6, t


def test_thigh_held_on_its_stop_leaves_the_shank_hanging_as_a_pendulum(models):
    """Hip flexor pressing the thigh onto its flexion stop: the shank is a pendulum from a fixed
    knee. Released at rest with the shank vertical (th1 + th2 = pi/2) it stays there; released
    from 0.2 rad further flexed it swings as the locked-hip model says."""
    model = dataclasses.replace(models["nominal"], integrator="rk4")
    p = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0]
    lo = HIP_STOPS[0]
    plant = Plant(model, 0.01)
    plant.reset(lo, HALF_PI - lo, pressure_mpa=p)
    for _ in range(200):
        plant.command(p)
        plant.advance(0.01)
        assert plant.state.hip_rad == lo and plant.state.hip_rad_s == 0.0
        assert abs(plant.state.knee_rad - (HALF_PI - lo)) < 1e-9
    plant.reset(lo, HALF_PI - lo + 0.2, pressure_mpa=p)
    times = np.arange(1, 201) * 0.01
    sol = solve_ivp(locked_joint_rhs(model, p, 0, lo), (0.0, 2.0), [HALF_PI - lo + 0.2, 0.0],
                    t_eval=times, rtol=1e-11, atol=1e-12, method="DOP853")
    for k in range(len(times)):
        plant.command(p)
        plant.advance(0.01)
        assert plant.state.hip_rad == lo
        assert abs(plant.state.knee_rad - sol.y[0, k]) < 1e-6


@pytest.mark.parametrize("joint, side", [(0, 0), (0, 1), (1, 0), (1, 1)])
@settings(max_examples=60, deadline=None)
@given(gap=st.floats(0.0, 1e-4), speed=st.floats(0.5, 5.0), other=st.floats(-5.0, 5.0),
       q_other=st.floats(-0.3, 0.3))
def test_a_stop_impact_never_adds_energy_and_keeps_the_free_joints_momentum(models, joint, side, gap, speed, other, q_other):
    """Perfectly inelastic contact: the stop's impulse acts on its own joint only, so the other
    joint's generalized momentum (row of M qd) is kept, and kinetic energy can only be lost.
    Muscles removed (zero force factor) and no damping: only gravity acts during the step."""
    model = dataclasses.replace(models["nominal"], force_factor=(0.0,) * 6, damping_nms_per_rad=(0.0, 0.0))
    dyn = model.dynamics
    stops = (HIP_STOPS, KNEE_STOPS)[joint]
    into = -1.0 if side == 0 else 1.0
    q_hit = stops[side] - into * gap  # the stop is reached within the first step
    if joint == 0:
        q1, q2, v1, v2 = q_hit, 0.6 + q_other, into * speed, other
    else:
        q1, q2, v1, v2 = HALF_PI + q_other, q_hit, other, into * speed
    plant = Plant(model, 0.001)
    plant.reset(q1, q2, v1, v2)
    plant.advance(0.001)
    s = plant.state
    assert (s.hip_rad, s.knee_rad)[joint] == stops[side]
    assert into * (s.hip_rad_s, s.knee_rad_s)[joint] <= 0.0
    e_before = sum(dyn.energy(q1, q2, v1, v2))
    e_after = sum(dyn.energy(s.hip_rad, s.knee_rad, s.hip_rad_s, s.knee_rad_s))
    # Without the impact one midpoint step conserves energy to ~dt^3 |d^3E/dt^3| < 1e-5 J.
    assert e_after <= e_before + 1e-5
    # Momentum of the free joint: only gravity and Coriolis torques change it within the step.
    free = 1 - joint

    def momentum(a, b, w1, w2):
        m11, m12, m22 = dyn.mass_matrix(a, b)
        return (m11 * w1 + m12 * w2) if free == 0 else (m12 * w1 + m22 * w2)

    ka, kb, kc, kg1, kg2 = dyn._consts
    torque_bound = kg1 + kg2 + kb * (v1 * v1 + v2 * v2 + 2 * abs(v1 * v2)) + 1.0
    assert abs(momentum(s.hip_rad, s.knee_rad, s.hip_rad_s, s.knee_rad_s) - momentum(q1, q2, v1, v2)) <= 0.001 * torque_bound


@settings(max_examples=30, deadline=None)
@given(p0=pressures, u=pressures, tau=st.floats(0.01, 0.5))
def test_regulator_output_follows_an_exact_first_order_lag(params, p0, u, tau):
    model = PlantModel.build(params, parse_effects([f"pneumatic_lag={tau!r}"]))
    plant = Plant(model, 0.005)
    plant.reset(HALF_PI, 0.0, pressure_mpa=p0)
    assert plant.state.pressure_mpa == pytest.approx(p0, abs=0.0)
    plant.command(u)
    for k in range(1, 61):
        plant.advance(0.005)
        t = 0.005 * k
        expected = [b + (a - b) * math.exp(-t / tau) for a, b in zip(p0, u)]
        assert np.allclose(plant.state.pressure_mpa, expected, rtol=0.0, atol=1e-9), t


def test_regulator_step_from_vent_is_u_times_one_minus_exp(models):
    plant = Plant(models["nominal"], 0.005)
    plant.reset(HALF_PI, 0.0)
    u = [0.3, 0.1, 0.2, 0.25, 0.05, 0.4]
    plant.command(u)
    for k in range(1, 41):
        plant.advance(0.005)
        expected = [x * (1.0 - math.exp(-0.005 * k / TAU_S)) for x in u]
        assert np.allclose(plant.state.pressure_mpa, expected, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("supply", [0.1, 0.25])
def test_supply_limit_caps_the_regulator_output(params, supply):
    model = PlantModel.build(params, parse_effects([f"supply_limit={supply}"]))
    plant = Plant(model, 0.005)
    plant.reset(HALF_PI, 0.0, pressure_mpa=[0.5] * 6)  # a settled state above the supply is capped too
    assert max(plant.state.pressure_mpa) <= supply
    plant.reset(HALF_PI, 0.0)
    u = [0.5, 0.4, 0.3, supply, 0.5 * supply, 0.0]
    plant.command(u)
    for k in range(1, 121):
        plant.advance(0.005)
        expected = [min(x, supply) * (1.0 - math.exp(-0.005 * k / TAU_S)) for x in u]
        assert max(plant.state.pressure_mpa) <= supply
        assert np.allclose(plant.state.pressure_mpa, expected, rtol=0.0, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(delay_ms=st.integers(1, 100), u=pressures, old=pressures)
def test_dead_time_holds_the_old_pressure_for_the_delay_then_follows_the_lag(params, delay_ms, u, old):
    delay = delay_ms * 1e-3  # whole plant steps (1 ms), so the response starts exactly at the delay
    model = PlantModel.build(params, parse_effects([f"pneumatic_delay={delay!r}"]))
    plant = Plant(model, 0.005)
    plant.reset(HALF_PI, 0.0, pressure_mpa=old)
    plant.command(u)
    for k in range(1, delay_ms + 151):
        plant.advance(0.001)
        t = k * 1e-3
        if k <= delay_ms:
            expected = old
        else:
            expected = [b + (a - b) * math.exp(-(t - delay) / TAU_S) for a, b in zip(old, u)]
        assert np.allclose(plant.state.pressure_mpa, expected, rtol=0.0, atol=1e-9), (k, delay_ms)


# ============================================================ 4. BatchPlant == scalar Plants
BATCH_VARIANTS = [
    "",
    "extra_mass:shank=0.5",
    "pneumatic_delay=0.012",
    "pneumatic_delay:knee_flexor=0.0237,pneumatic_lag=0.08",
    "hysteresis=15",
    "sensor_offset:hip=0.02,sensor_offset:knee=-0.03",
    "coulomb_friction=0.5,passive_stiffness:knee=3,muscle_weakness:hip_flexor=0.7",
    "supply_limit=0.2,viscous_friction=1.5",
]


def batch_vs_scalar(params, cmd, start, period):
    models = [PlantModel.build(params, parse_effects([s] if s else [])) for s in BATCH_VARIANTS]
    batch = BatchPlant(PlantModel.stack(models), period)
    assert batch.size == len(models)
    result = batch.replay(cmd, *start)
    for b, model in enumerate(models):
        plant = Plant(model, period)
        plant.reset(*start, pressure_mpa=cmd[0])
        rows = run_logged(plant, cmd)
        spec = BATCH_VARIANTS[b] or "nominal"
        assert np.abs(result.hip_rad[b] - rows[:, 0]).max() <= 1e-12, spec
        assert np.abs(result.knee_rad[b] - rows[:, 1]).max() <= 1e-12, spec
        assert np.abs(result.pressure_mpa[b] - rows[:, 4:]).max() <= 1e-12, spec
        o1, o2 = model.sensor_offset_rad
        assert np.abs(result.hip_sensor_rad[b] - (rows[:, 0] + o1)).max() <= 1e-12, spec
        assert np.abs(result.knee_sensor_rad[b] - (rows[:, 1] + o2)).max() <= 1e-12, spec
    return result


def test_batch_replay_equals_separate_scalar_plants_step_for_step(params):
    period, n = 0.005, 400
    cmd = co_contraction_schedule(n, period)
    cmd[100:130, HIP_FLEXOR] += 0.05  # steps, so that the dead times show
    cmd[250:260, KNEE_EXTENSOR] -= 0.08
    result = batch_vs_scalar(params, cmd, (1.55, 0.7), period)
    assert np.ptp(result.hip_rad[0]) > 0.1  # a real motion


def test_batch_replay_equals_scalar_plants_through_end_stop_contacts(params):
    """The stop contact (held joint, impact) in a batch is the one of a single plant."""
    period, n = 0.005, 300
    cmd = co_contraction_schedule(n, period)
    cmd[40:120] = [0.5, 0.0, 0.0, 0.45, 0.0, 0.0]  # thigh and knee onto their stops
    cmd[160:220] = [0.0, 0.45, 0.5, 0.0, 0.0, 0.2]
    result = batch_vs_scalar(params, cmd, (HALF_PI, 0.3), period)
    assert np.any(result.hip_rad[0] == HIP_STOPS[0]) and np.any(result.knee_rad[0] == KNEE_STOPS[0])


# ============================================================ 5. determinism and sensors
def sense_run(model, seed, n=300):
    plant = Plant(model, 0.005, seed=seed)
    plant.reset(HALF_PI, 0.2)
    out = []
    for cmd in co_contraction_schedule(n, 0.005):
        out.append(plant.sense())
        plant.command(cmd)
        plant.advance(0.005)
    return np.array(out)


def test_same_seed_gives_identical_readings_and_different_seeds_differ(models):
    a, b, c = (sense_run(models["nominal"], seed) for seed in (7, 7, 8))
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > NOISE_RAD  # independent noise: differences of order sigma


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.03, -0.02)])
def test_sensor_noise_has_the_configured_sigma_and_offset_shifts_the_mean(params, offset):
    model = PlantModel.build(params, parse_effects([f"sensor_offset:hip={offset[0]},sensor_offset:knee={offset[1]}"]))
    n = 20000
    plant = Plant(model, 0.005, seed=3)
    plant.reset(HALF_PI, 0.0)  # vented, hanging: the true angles stay put
    readings = np.array([plant.sense() for _ in range(n)])
    errors = readings - np.array([plant.state.hip_rad, plant.state.knee_rad])
    # Standard errors: of the mean sigma/sqrt(n), of the std sigma/sqrt(2n). Allow 5 of each.
    assert np.all(np.abs(errors.mean(axis=0) - np.array(offset)) < 5 * NOISE_RAD / math.sqrt(n))
    assert np.all(np.abs(errors.std(axis=0, ddof=1) - NOISE_RAD) < 5 * NOISE_RAD / math.sqrt(2 * n))
    # The two joints' noise is independent: |correlation| within 5 / sqrt(n).
    assert abs(np.corrcoef(errors.T)[0, 1]) < 5 / math.sqrt(n)
