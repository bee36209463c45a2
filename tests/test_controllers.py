"""Controllers: each produces the torque it claims, within the muscles' reach, as the paper says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.control.controllers import (
    AllocationController,
    FeedbackController,
    LagCompensated,
    PaperController,
    _pair_forces,
    allocate_forces,
    make_controller,
)
from controller.interface.device import Measurement
from controller.model.orthosis import OrthosisModel
from controller.model.facts import MUSCLE_NAMES
from controller.model.pam import PressureFlag
from controller.control.trajectories import RefSample, SineTrajectory

posture = st.tuples(st.floats(math.pi / 2 - 0.5, math.pi / 2 + 0.5), st.floats(0.0, 1.2))
motion = st.tuples(*[st.floats(-2.0, 2.0)] * 2, *[st.floats(-10.0, 10.0)] * 2)


@pytest.fixture(scope="module")
def model(params):
    return OrthosisModel.from_params(params)


def _ref(q, m) -> RefSample:
    return RefSample(q[0], q[1], m[0], m[1], m[2], m[3])


def _torque(model, ref, forces):
    g = model.geometry.at(ref.hip_rad, ref.knee_rad)
    return (sum(r * f for r, f in zip(g.moment_arm_hip_m, forces)),
            sum(r * f for r, f in zip(g.moment_arm_knee_m, forces)))


def _wanted(model, ref):
    t1, t2 = model.dynamics.inverse(*ref)
    b1, b2 = model.damping_nms_per_rad
    return t1 + b1 * ref.hip_rad_s, t2 + b2 * ref.knee_rad_s


def test_pair_split_is_the_papers_rule_for_equal_arms():
    # C = (F_ag - F_ant) l with the antagonist at R: F_ag = C / l + R (paper, section 4.4).
    l, base = 0.09, 60.0
    for c in (-5.0, -0.1, 0.0, 0.1, 5.0):
        f_pos, f_neg = _pair_forces(c, l, -l, base)
        if c >= 0:
            assert f_neg == base and f_pos == pytest.approx(c / l + base)
        else:
            assert f_pos == base and f_neg == pytest.approx(-c / l + base)


@settings(max_examples=200, deadline=None)
@given(c=st.floats(-20, 20), r_pos=st.floats(0.02, 0.12), r_neg=st.floats(-0.12, -0.02))
def test_pair_split_gives_the_torque_and_is_continuous(c, r_pos, r_neg):
    base = 60.0
    f_pos, f_neg = _pair_forces(c, r_pos, r_neg, base)
    assert f_pos * r_pos + f_neg * r_neg == pytest.approx(c, abs=1e-9)
    assert min(f_pos, f_neg) == pytest.approx(base)
    # Continuity at the switch (both muscles at the base force).
    switch = base * (r_pos + r_neg)
    below, above = _pair_forces(switch - 1e-9, r_pos, r_neg, base), _pair_forces(switch, r_pos, r_neg, base)
    assert np.allclose(below, above, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(q=posture, m=motion)
def test_paper_controller_produces_the_computed_torque(model, q, m):
    ref = _ref(q, m)
    out = PaperController(model).compute(ref, Measurement(0.0, q[0], q[1]))
    assert out.tau_ref_nm == pytest.approx(model.dynamics.inverse(*ref))
    if any(f & (PressureFlag.ABOVE_REACH | PressureFlag.BELOW_REACH) for f in out.flags):
        return  # saturated: the torque is not claimed
    assert _torque(model, ref, out.force_n) == pytest.approx(_wanted(model, ref), abs=1e-9)
    # Antagonists and the bi-articular pair at the base force R.
    base = model.params.control.base_force_n
    assert out.force_n[4] == out.force_n[5] == base
    assert min(out.force_n[0], out.force_n[1]) == pytest.approx(base)
    assert min(out.force_n[2], out.force_n[3]) == pytest.approx(base)
    # The pressures give those forces at the reference contraction (the closed-form inverse).
    g = model.geometry.at(*q)
    for p, f, y in zip(out.pressure_mpa, out.force_n, g.contraction):
        assert model.pam.force_n(p, y) == pytest.approx(f, abs=1e-6)


def test_paper_controller_is_open_loop(model):
    ref = _ref((1.6, 0.5), (0.3, -0.2, 1.0, 2.0))
    c = PaperController(model)
    a = c.step(ref, Measurement(0.0, 1.6, 0.5))
    b = c.step(ref, Measurement(0.005, 1.2, 0.9))
    assert a == b


def _random_allocation_problem(rng, model):
    q = (rng.uniform(1.07, 2.07), rng.uniform(0.0, 1.2))
    g = model.geometry.at(*q)
    bounds = [model.pam.force_bounds_n(y) for y in g.contraction]
    return g, [b[0] for b in bounds], [b[1] for b in bounds]


def test_allocation_is_the_constrained_least_squares_optimum(model):
    """Against scipy's SLSQP on the same problem: same torque, no larger objective."""
    from scipy.optimize import minimize

    rng = np.random.default_rng(7)
    base = 60.0
    checked = 0
    for _ in range(60):
        g, lo, hi = _random_allocation_problem(rng, model)
        tau = (rng.uniform(-15, 15), rng.uniform(-8, 8))
        forces, exact = allocate_forces(tau, g.moment_arm_hip_m, g.moment_arm_knee_m, lo, hi, base)
        a = np.array([g.moment_arm_hip_m, g.moment_arm_knee_m])
        f = np.array(forces)
        assert np.all(f >= np.array(lo) - 1e-9) and np.all(f <= np.array(hi) + 1e-9)
        if not exact:
            continue
        checked += 1
        assert a @ f == pytest.approx(tau, abs=1e-5)
        # Scaled to order one (forces in hectonewtons, torques in N m) for the solver's sake.
        s = 100.0
        ref = minimize(lambda x: np.sum((x - base / s) ** 2), np.clip(np.full(6, base), lo, hi) / s, method="SLSQP",
                       jac=lambda x: 2 * (x - base / s), bounds=[(l / s, h / s) for l, h in zip(lo, hi)],
                       constraints=[{"type": "eq", "fun": lambda x: s * (a @ x) - tau, "jac": lambda x: s * a}],
                       options={"ftol": 1e-14, "maxiter": 500})
        assert ref.success, ref.message
        assert np.sum((f - base) ** 2) <= s * s * ref.fun * (1 + 1e-6) + 1e-6
    assert checked >= 50


def test_allocation_of_an_unreachable_torque_is_the_closest_reachable(model):
    from scipy.optimize import lsq_linear

    g, lo, hi = _random_allocation_problem(np.random.default_rng(3), model)
    tau = (500.0, -300.0)  # far beyond any PAM
    forces, exact = allocate_forces(tau, g.moment_arm_hip_m, g.moment_arm_knee_m, lo, hi, 60.0)
    assert not exact
    a = np.array([g.moment_arm_hip_m, g.moment_arm_knee_m])
    best = lsq_linear(a, np.array(tau), bounds=(lo, hi))
    err = np.linalg.norm(a @ np.array(forces) - tau)
    assert err <= np.linalg.norm(a @ best.x - tau) * (1 + 1e-3)


@settings(max_examples=100, deadline=None)
@given(q=posture, m=motion)
def test_allocation_controller_produces_the_computed_torque_near_the_base_force(model, q, m):
    ref = _ref(q, m)
    out = AllocationController(model).compute(ref, Measurement(0.0, q[0], q[1]))
    if out.torque_shortfall_nm != (0.0, 0.0):
        # Out of reach: the shortfall is what the muscles, at the forces chosen, leave undone.
        short = np.subtract(_wanted(model, ref), _torque(model, ref, out.force_n))
        assert short == pytest.approx(out.torque_shortfall_nm, abs=1e-9)
        return
    assert _torque(model, ref, out.force_n) == pytest.approx(_wanted(model, ref), abs=1e-5)
    # Never further from the base force, in the least-squares sense, than the paper's split.
    paper = PaperController(model).compute(ref, Measurement(0.0, q[0], q[1]))
    base = model.params.control.base_force_n
    assert sum((f - base) ** 2 for f in out.force_n) <= sum((f - base) ** 2 for f in paper.force_n) + 1e-6


def test_feedback_with_zero_gains_and_a_perfect_track_is_the_feedforward(model):
    traj = SineTrajectory(0.5)
    fb = FeedbackController(model, kp_per_s2=(0, 0), kd_per_s=(0, 0), velocity_filter_hz=1000.0)
    alloc = AllocationController(model)
    dt = 0.001
    for k in range(400):
        r = traj.sample(k * dt)
        out = fb.step(r, Measurement(k * dt, r.hip_rad, r.knee_rad))
    # Velocity estimated from exact samples lags by about dt/2: the torques match to that order.
    ref_out = alloc.compute(r, Measurement(k * dt, r.hip_rad, r.knee_rad))
    assert np.allclose(out.pressure_mpa, ref_out.pressure_mpa, atol=2e-3)


def test_feedback_pushes_towards_the_reference(model):
    """A hip behind the reference (below it) gets more extension torque: the extensor pulls harder."""
    ref = _ref((1.6, 0.4), (0, 0, 0, 0))
    fb = FeedbackController(model)
    on = fb.step(ref, Measurement(0.0, 1.6, 0.4))
    fb.reset()
    behind = fb.step(ref, Measurement(0.0, 1.55, 0.4))
    assert behind.force_n[1] > on.force_n[1]  # hip_extensor
    assert behind.force_n[0] <= on.force_n[0] + 1e-9  # hip_flexor


def test_lag_compensation_inverts_the_regulator_lag(model):
    """Drive an exact first-order lag with the compensated commands: the output follows the wanted
    pressures far better than when driven with the wanted pressures themselves."""
    traj = SineTrajectory(1.0)
    tau = model.params.pneumatics.time_constant_s
    period = 0.005
    plain = PaperController(model)
    comp = LagCompensated(PaperController(model), traj, step_s=period)
    p_plain = np.array(plain.compute(traj.sample(0.0), Measurement(0.0, 1.57, 0.4)).pressure_mpa)
    p_comp = p_plain.copy()
    alpha = 1 - math.exp(-period / tau)
    err_plain, err_comp = [], []
    for k in range(1, 800):
        t = k * period
        u_plain = np.array(plain.compute(traj.sample(t - period), Measurement(t - period, 0, 0)).pressure_mpa)
        u_comp = np.array(comp.step(traj.sample(t - period), Measurement(t - period, 0, 0)).pressure_mpa)
        # Zero-order hold over the period, exact lag.
        p_plain += (u_plain - p_plain) * alpha
        p_comp += (u_comp - p_comp) * alpha
        wanted = np.array(plain.compute(traj.sample(t), Measurement(t, 0, 0)).pressure_mpa)
        if t > 1.0:
            err_plain.append(np.max(np.abs(p_plain - wanted)))
            err_comp.append(np.max(np.abs(p_comp - wanted)))
    assert max(err_comp) < 0.2 * max(err_plain)


def test_make_controller_names(model):
    traj = SineTrajectory(0.1)
    for name in ("paper", "allocation", "feedback"):
        assert make_controller(name, model, traj).name == name
        assert make_controller(name, model, traj, lag_compensation=True).name == f"{name}+lag"
    with pytest.raises(ValueError, match="unknown controller"):
        make_controller("pid", model, traj)
    with pytest.raises(ValueError, match="base force"):
        PaperController(model, base_force_n=-1.0)


# ------------------------------------------------------------------ saturation, per muscle
# Bit i of ControlOutput.saturation_mask: muscle i could not deliver the force the controller
# wanted (at the pressure limit wanting more, or at the least pressure wanting less). The
# expectations below come from the physics, not from the controllers' code paths.

def _support_side(model, q, tau):
    """For a torque demand far beyond the muscles, the closest reachable torque is the zonotope's
    support point in the demand's direction: muscle i at its greatest force when its moment arms
    point along the demand (r_i . tau > 0), at its least force when against it."""
    g = model.geometry.at(*q)
    return [int(np.sign(rh * tau[0] + rk * tau[1])) for rh, rk in zip(g.moment_arm_hip_m, g.moment_arm_knee_m)]


def _assert_mask_from_sides(model, out, sides):
    pn = model.params.pneumatics
    expected = 0
    for i, side in enumerate(sides):
        if side > 0:
            assert out.pressure_mpa[i] == pytest.approx(pn.pressure_max_mpa), MUSCLE_NAMES[i]
            assert out.flags[i] & PressureFlag.ABOVE_REACH, MUSCLE_NAMES[i]
        elif side < 0:
            assert out.pressure_mpa[i] == pytest.approx(pn.pressure_min_mpa), MUSCLE_NAMES[i]
            assert out.flags[i] & PressureFlag.BELOW_REACH, MUSCLE_NAMES[i]
        if side:
            expected |= 1 << i
    assert out.saturation_mask == expected


HANGING = (math.pi / 2, 0.4)


def test_paper_controller_flags_the_agonist_beyond_its_reach(model):
    # A hip extension acceleration of 200 rad/s^2 (th1 increases: the thigh swings back): the
    # paper's split puts C/l + R on the hip extensor, more than it can pull at 0.5 MPa.
    ref = _ref(HANGING, (0.0, 0.0, 200.0, 0.0))
    out = PaperController(model).compute(ref, Measurement(0.0, *HANGING))
    g = model.geometry.at(*HANGING)
    base = model.params.control.base_force_n
    t1, t2 = _wanted(model, ref)
    t1 -= base * (g.moment_arm_hip_m[4] + g.moment_arm_hip_m[5])
    t2 -= base * (g.moment_arm_knee_m[4] + g.moment_arm_knee_m[5])
    f_ext, f_flex = _pair_forces(t1, g.moment_arm_hip_m[1], g.moment_arm_hip_m[0], base)
    f_kflex, f_kext = _pair_forces(t2, g.moment_arm_knee_m[2], g.moment_arm_knee_m[3], base)
    wanted = (f_flex, f_ext, f_kflex, f_kext, base, base)
    upper = [model.pam.force_bounds_n(y)[1] for y in g.contraction]
    over = [i for i in range(6) if wanted[i] > upper[i]]
    assert over == [1]  # the hip extensor alone
    assert out.saturation_mask == 1 << 1
    assert out.pressure_mpa[1] == pytest.approx(model.params.pneumatics.pressure_max_mpa)
    # The torque left undone: what the extensor wanted minus what it pulls at 0.5 MPa.
    miss = wanted[1] - upper[1]
    assert out.torque_shortfall_nm == pytest.approx((g.moment_arm_hip_m[1] * miss, g.moment_arm_knee_m[1] * miss))


@pytest.mark.parametrize("name", ["paper", "allocation", "feedback"])
def test_a_slow_paper_sine_saturates_no_muscle(model, name):
    traj = SineTrajectory(0.1)
    ctrl = make_controller(name, model, traj)
    for t in np.arange(0.0, 10.0, 0.5):
        r = traj.sample(float(t))
        out = ctrl.step(r, Measurement(float(t), r.hip_rad, r.knee_rad))
        assert out.saturation_mask == 0 and out.torque_shortfall_nm == (0.0, 0.0), t


def test_allocation_flags_every_muscle_held_at_a_bound_by_a_demand_beyond_reach(model):
    ref = _ref(HANGING, (0.0, 0.0, 3000.0, 0.0))
    out = AllocationController(model).compute(ref, Measurement(0.0, *HANGING))
    tau = _wanted(model, ref)
    sides = _support_side(model, HANGING, tau)
    assert sides[1] == 1 and sides[0] == -1  # hip extensor at 0.5 MPa, hip flexor vented
    _assert_mask_from_sides(model, out, sides)
    short = np.subtract(tau, _torque(model, ref, out.force_n))
    assert out.torque_shortfall_nm == pytest.approx(tuple(short), abs=1e-6)
    assert short[0] > 1000.0  # most of the 1.2 kN m hip demand is out of reach


def test_allocation_flags_a_muscle_held_at_zero_force_while_the_torque_is_met(model):
    # A moderate extension demand: the least-squares optimum wants the hip flexor (and the
    # bi-articular flexor) below zero force; they sit vented, the others make the torque exactly.
    ref = _ref(HANGING, (0.0, 0.0, 50.0, 0.0))
    out = AllocationController(model).compute(ref, Measurement(0.0, *HANGING))
    assert out.torque_shortfall_nm == (0.0, 0.0)
    assert _torque(model, ref, out.force_n) == pytest.approx(_wanted(model, ref), abs=1e-6)
    g = model.geometry.at(*HANGING)
    lower = [model.pam.force_bounds_n(y)[0] for y in g.contraction]
    # Unconstrained, the forces closest to R giving the torque: R + A^T lambda (A 2 x 6).
    a = np.array([g.moment_arm_hip_m, g.moment_arm_knee_m])
    base = model.params.control.base_force_n
    held = [i for i in range(6) if out.force_n[i] <= lower[i] + 1e-9]
    free = [i for i in range(6) if i not in held]
    lam = np.linalg.lstsq(a[:, free].T, np.array(out.force_n)[free] - base, rcond=None)[0]
    wanted = base + a.T @ lam
    expected = sum(1 << i for i in held if wanted[i] < lower[i])
    assert expected == (1 << 0) | (1 << 4)
    assert out.saturation_mask == expected
    for i in held:
        assert out.pressure_mpa[i] == pytest.approx(model.params.pneumatics.pressure_min_mpa)


def test_feedback_flags_the_muscles_when_its_correction_is_beyond_reach(model):
    # A stiff position gain on a hip 0.1 rad behind the reference: 1e4 rad/s^2 of correction.
    fb = FeedbackController(model, kp_per_s2=(1e5, 0.0), kd_per_s=(0.0, 0.0))
    ref = _ref(HANGING, (0.0, 0.0, 0.0, 0.0))
    meas = (HANGING[0] - 0.1, HANGING[1])
    out = fb.step(ref, Measurement(0.0, *meas))
    t1, t2 = model.dynamics.inverse(*meas, 0.0, 0.0, 1e4, 0.0)
    sides = _support_side(model, HANGING, (t1, t2))  # muscles at the reference posture
    _assert_mask_from_sides(model, out, sides)
    assert out.torque_shortfall_nm[0] > 0.0
    # And with the default gains the same small error is within reach: nothing saturates.
    fb = FeedbackController(model)
    calm = fb.step(ref, Measurement(0.0, HANGING[0] - 0.01, HANGING[1]))
    assert calm.saturation_mask == 0


class _Ramp(PaperController):
    """Pressures that ramp at a known rate (MPa/s) from a known level: u = p + tau dp/dt."""

    def __init__(self, model, level_mpa, rate_mpa_s):
        super().__init__(model)
        self.level, self.rate = level_mpa, rate_mpa_s

    def compute(self, ref, meas):
        p = self.level + self.rate * meas.time_s
        return super().compute(ref, meas)._replace(pressure_mpa=(p,) * 6, flags=(0,) * 6)


@pytest.mark.parametrize("level, rate, bit", [(0.45, 2.0, PressureFlag.ABOVE_REACH),
                                               (0.05, -2.0, PressureFlag.BELOW_REACH),
                                               (0.2, 0.5, None)])
def test_lag_compensation_flags_a_lead_beyond_the_pressure_range(model, level, rate, bit):
    # tau = 50 ms: the lead is p + 0.05 * 2 = p + 0.1 MPa -> above 0.5 from p = 0.45; the
    # falling ramp leads below zero; a slow ramp in mid range needs no more than it may command.
    comp = LagCompensated(_Ramp(model, level, rate), SineTrajectory(0.1), dead_time_s=0.0, step_s=0.005)
    out = comp.step(SineTrajectory(0.1).sample(0.0), Measurement(0.0, *HANGING))
    lead = level + rate * model.params.pneumatics.time_constant_s
    assert out.pressure_mpa == pytest.approx((lead,) * 6)
    if bit is None:
        assert out.saturation_mask == 0
    else:
        assert all(f & bit for f in out.flags) and out.saturation_mask == 0b111111


def test_saturation_reaches_the_log_and_the_metrics(tmp_path):
    """End to end: the feedback controller on the 0.5 Hz square (its PD correction runs into the
    muscles' limits at each step). The log's saturation_mask is each period's output mask; a
    muscle flagged is commanded exactly at 0.5 MPa (wanting more) or 0 MPa (wanting less), and
    a muscle commanded at 0.5 MPa is flagged; the metrics count the flagged time."""
    from controller.runtime.logs import read_log
    from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

    masks, flags = [], []

    def observe(sample):
        masks.append(sample.output.saturation_mask)
        flags.append(sample.output.flags)

    cfg = SessionConfig(trajectory=TrajectorySpec(kind="square", frequency_hz=0.5), controller="feedback",
                        duration_s=4.0, name="saturating")
    result = run_session(cfg, tmp_path, observer=observe)
    log = read_log(result.folder)
    logged = log["saturation_mask"].astype(int)
    assert logged.tolist() == masks
    assert np.count_nonzero(logged) > 10
    commands = log.commands_mpa
    p_max = result.meta["model"]["parameters"]["pneumatics"]["pressure_max_mpa"]
    for row, mask in enumerate(logged):
        for i in range(6):
            flagged = bool(mask >> i & 1)
            if flagged and flags[row][i] & PressureFlag.ABOVE_REACH:
                assert commands[row, i] == pytest.approx(p_max)
            elif flagged:
                assert commands[row, i] == pytest.approx(0.0)
            if commands[row, i] >= p_max:
                assert flagged, (row, MUSCLE_NAMES[i])
    t = log.time_s
    keep = t >= t[0] + cfg.settle_s
    rate = result.meta["rate_hz"]
    assert result.metrics.saturation_s == pytest.approx(np.count_nonzero(logged[keep]) / rate)
    assert result.metrics.saturation_s > 0.0
