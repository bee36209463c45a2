"""The one plant kernel (controller/sim/kernel.py; model/geometry_kernel.py, model/pam_kernel.py).

1. Compiled and pure Python are the same files: where the kernels were compiled at install, the
   .py sources loaded as plain Python give the same numbers (geometry, PAM inverse, steps through
   end-stop contacts, batches) to 1e-12.
2. Closed-loop sessions on the kernel equal sessions on a readable reference plant written here
   (the model-core right-hand side, the documented integrator, the stop contact solved from the
   mass matrix) to 1e-9 rad, for several trajectories, controllers and effects.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from array import array
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import controller.model.geometry_kernel as geometry_kernel
import controller.model.pam_kernel as pam_kernel
import controller.sim.kernel as kernel
import controller.sim.plant as plant_module
from controller.control.controllers import make_controller
from controller.control.safety import SafetyLayer
from controller.control.trajectories import SineTrajectory, SquareTrajectory
from controller.interface.device import Measurement
from controller.model.orthosis import OrthosisModel
from controller.sim.effects import parse_effects
from controller.sim.plant import BatchPlant, Plant, PlantModel, reference_accel

SESSION_TOL_RAD = 1e-9  # the issue: a session with the same seed gives the same log to 1e-9 rad
PURE_TOL = 1e-12  # compiled vs pure Python: the same operations in the same order (libm alike)
EFFECTS = ("hysteresis=15,coulomb_friction:hip=0.4,coulomb_friction:knee=0.25,passive_stiffness:hip=2.5,"
           "passive_stiffness:knee=4,muscle_weakness:knee_extensor=0.7,extra_mass:shank=0.6,"
           "viscous_friction:hip=0.8,supply_limit=0.4")


def load_pure(name: str, path: Path, replace: dict | None = None):
    """Import the .py source at ``path`` as plain Python under another module name (the compiled
    extension beside it is not used), with ``replace`` standing in for modules it imports."""
    saved = {k: sys.modules.get(k) for k in (replace or {})}
    sys.modules.update(replace or {})
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return module


@pytest.fixture(scope="module")
def pure():
    if not (kernel.COMPILED and geometry_kernel.COMPILED):
        pytest.skip("the kernels are not compiled here (no compiler at install): the pure Python runs, nothing to compare")
    root = Path(kernel.__file__).resolve().parents[2]
    geo = load_pure("airgait_pure_geometry_kernel", root / "controller/model/geometry_kernel.py")
    ker = load_pure("airgait_pure_kernel", root / "controller/sim/kernel.py",
                    {"controller.model.geometry_kernel": geo})
    assert not geo.COMPILED and not ker.COMPILED and ker.paths_into is geo.paths_into
    return geo, ker


@pytest.fixture(scope="module")
def pure_pam():
    if not pam_kernel.COMPILED:
        pytest.skip("the PAM kernel is not compiled here (no compiler at install): nothing to compare")
    root = Path(pam_kernel.__file__).resolve().parents[2]
    return load_pure("airgait_pure_pam_kernel", root / "controller/model/pam_kernel.py")


@settings(max_examples=300, deadline=None)
@given(force=st.one_of(st.floats(-50.0, 2000.0), st.sampled_from([0.0, float("nan"), float("inf"), 1e308])),
       y=st.one_of(st.floats(-0.2, 0.5), st.sampled_from([0.0, 0.3, float("nan"), -float("inf"), 1e200])))
def test_compiled_pam_inverse_equals_pure_python(params, pure_pam, force, y):
    from controller.model.pam import PamModel

    pam = PamModel.from_params(params)
    args = (pam.coefficients, pam.pressure_min_mpa, pam.pressure_max_mpa, pam.contraction_max)
    fast, slow = pam_kernel.PamKernel(*args), pure_pam.PamKernel(*args)
    assert fast.pressure_for_force(force, y) == slow.pressure_for_force(force, y)
    if math.isfinite(y):
        assert fast.force_bounds(y) == slow.force_bounds(y)
        assert fast.physical_branch(y) == slow.physical_branch(y)


@pytest.fixture(scope="module")
def models(params):
    return {"nominal": PlantModel.build(params), "effects": PlantModel.build(params, parse_effects([EFFECTS]))}


# ============================================================ 1. compiled == pure Python
@settings(max_examples=200, deadline=None)
@given(q1=st.floats(0.5, 2.7), q2=st.floats(-0.3, 1.6))
def test_compiled_geometry_equals_pure_python(models, pure, q1, q2):
    geo, _ = pure
    rows = models["nominal"].geometry.kernel_rows
    a, b = geometry_kernel.MusclePaths(rows, 6).at(q1, q2), geo.MusclePaths(rows, 6).at(q1, q2)
    assert np.allclose(np.array(a), np.array(b), rtol=0.0, atol=PURE_TOL)
    arrays = models["nominal"].geometry.evaluate(np.array([q1, 1.0]), np.array([q2, 0.2]))
    assert np.allclose(arrays.length_m[0], b[0], rtol=0.0, atol=PURE_TOL)
    assert np.allclose(arrays.moment_arm_knee_m[0], b[3], rtol=0.0, atol=PURE_TOL)


@pytest.mark.parametrize("which", ["nominal", "effects"])
@pytest.mark.parametrize("integrator", ["midpoint", "rk4"])
@settings(max_examples=25, deadline=None)
@given(q1=st.floats(0.87, 2.27), q2=st.floats(-0.05, 1.3), v1=st.floats(-8, 8), v2=st.floats(-8, 8),
       p=st.lists(st.floats(0.0, 0.5), min_size=6, max_size=6), u=st.lists(st.floats(0.0, 0.5), min_size=6, max_size=6))
def test_compiled_steps_equal_pure_python_through_stop_contacts(models, pure, which, integrator, q1, q2, v1, v2, p, u):
    """200 steps from anywhere in the range of motion at up to 8 rad/s: most runs hit a stop."""
    import dataclasses

    _, ker = pure
    model = dataclasses.replace(models[which], integrator=integrator)
    par = array("d", model.kernel_numbers(1e-3)[0])
    rows = model.geometry.kernel_rows
    xs = [array("d", [q1, q2, v1, v2, *p] + [0.0] * (kernel.STATE_SIZE - 10)) for _ in range(2)]
    for _ in range(4):
        kernel.step(par, rows, xs[0], array("d", u), 50)
        ker.step(list(par), rows, xs[1], list(u), 50)
        assert np.allclose(xs[0][:10], xs[1][:10], rtol=0.0, atol=PURE_TOL)


def test_batch_replay_is_the_same_compiled_and_pure(params, pure, monkeypatch):
    _, ker = pure
    specs = ["", EFFECTS, "pneumatic_delay=0.013,sensor_offset:hip=0.01", "extra_mass:thigh=1,pneumatic_lag=0.08"]
    stacked = PlantModel.stack([PlantModel.build(params, parse_effects([s] if s else [])) for s in specs])
    t = np.arange(400) * 0.005
    cmd = np.stack([0.2 + 0.15 * np.sin(2 * np.pi * f * t) for f in (0.7, 1.1, 0.4, 0.9, 1.3, 0.5)], axis=-1)
    compiled = BatchPlant(stacked, 0.005).replay(cmd, 1.5, 0.6)
    monkeypatch.setattr(plant_module, "kernel", ker)
    python = BatchPlant(stacked, 0.005).replay(cmd, 1.5, 0.6)
    assert np.abs(compiled.hip_rad - python.hip_rad).max() <= PURE_TOL
    assert np.abs(compiled.knee_rad - python.knee_rad).max() <= PURE_TOL
    assert np.abs(compiled.pressure_mpa - python.pressure_mpa).max() <= PURE_TOL


def test_whole_replay_in_the_kernel_is_the_same_compiled_and_pure(params, pure, monkeypatch):
    """Without dead times the compiled BatchPlant replays in one kernel call (replay_batch); the
    same function as plain Python, and the period-by-period path, give the same numbers."""
    _, ker = pure
    specs = ["", EFFECTS, "extra_mass:thigh=1,pneumatic_lag=0.08,supply_limit=0.3"]
    stacked = PlantModel.stack([PlantModel.build(params, parse_effects([s] if s else [])) for s in specs])
    t = np.arange(60) * 0.005
    cmd = np.stack([0.2 + 0.15 * np.sin(2 * np.pi * f * t) for f in (0.7, 1.1, 0.4, 0.9, 1.3, 0.5)], axis=-1)
    plant = BatchPlant(stacked, 0.005)
    whole = plant.replay(cmd, 1.5, 0.6)
    monkeypatch.setattr(plant_module, "kernel", ker)
    periods = BatchPlant(stacked, 0.005).replay(cmd, 1.5, 0.6)
    for name in ("hip_rad", "knee_rad", "pressure_mpa"):
        assert np.abs(getattr(whole, name) - getattr(periods, name)).max() <= PURE_TOL, name
    # replay_batch itself as plain Python, on the same inputs as the compiled call
    b, n = stacked.size, cmd.shape[0]
    outs = []
    for module in (kernel, ker):
        x = np.zeros((b, kernel.STATE_SIZE))
        x[:, :2] = 1.5, 0.6
        x[:, kernel.STATE_PRESSURE:kernel.STATE_PRESSURE + 6] = np.minimum(cmd[0], 0.3)
        q, p = np.empty((b, n, 2)), np.empty((b, n, 6))
        module.replay_batch(plant._par, plant._rows, x, np.empty((b, 6)), cmd,
                            np.ascontiguousarray(np.asarray(stacked.supply_mpa, dtype=float)), plant.substeps, q, p)
        outs.append((q, p, x))
    for a, c in zip(*outs):
        assert np.abs(a - c).max() <= PURE_TOL
    assert np.all(outs[0][1] <= 0.5 + 1e-12) and outs[0][1][2].max() <= 0.3  # the supply caps the inputs


# ============================================================ 2. kernel == readable reference plant
def held_joints(on_stop, x, mass):
    """Which joints the stops hold for a joint vector ``x``: ``on_stop[j]`` is -1 / +1 for joint
    j on its lower / upper stop (0 off). The first of: none, the knee, the hip, both, that is
    consistent (a held joint is pushed into its stop; a free joint on a stop does not move into
    it)."""
    def into(j, z):
        return on_stop[j] != 0 and on_stop[j] * z[j] > 0.0

    if not (into(0, x) or into(1, x)):
        return ()
    if into(1, x) and not into(0, hold(x, (1,), mass)):
        return (1,)
    if into(0, x) and not into(1, hold(x, (0,), mass)):
        return (0,)
    return (0, 1)


def hold(z, joints, mass):
    """``z`` with the reaction on each held joint j: M^-1 e_j lambda added, lambda such that z_j = 0
    (for one joint: the other moves as the leg with joint j locked)."""
    if len(joints) == 2:
        return np.zeros(2)
    if not joints:
        return z
    j = joints[0]
    inverse = np.linalg.inv(np.asarray(mass))
    out = z - inverse[:, j] * z[j] / inverse[j, j]
    out[j] = 0.0
    return out


class ReferencePlant(Plant):
    """The plant of plant.py's docstring written out readably: the model-core right-hand side
    (reference_accel), the exact regulator lag, the midpoint rule, stops solved from M."""

    def advance_to(self, time_s: float) -> None:
        steps = int(round(time_s / self.dt_s)) - self._step_index
        m, dt, st_ = self.model, self.dt_s, self.state
        (lo1, hi1), (lo2, hi2) = m.end_stops_rad
        lows, highs = np.array([lo1, lo2]), np.array([hi1, hi2])
        for _ in range(max(steps, 0)):
            u = [min(x, m.supply_mpa) for x in self._regulator_input()]
            p = st_.pressure_mpa
            pm = [pi + (ui - pi) * (1.0 - math.exp(-0.5 * dt / tau)) for pi, ui, tau in zip(p, u, m.time_constant_s)]
            st_.pressure_mpa = [pi + (ui - pi) * (1.0 - math.exp(-dt / tau)) for pi, ui, tau in zip(p, u, m.time_constant_s)]

            def stage(q, v):  # (free, with the reactions of a resting contact pushed into its stop)
                a = np.array(reference_accel(m, q[0], q[1], v[0], v[1], pm)[:2])
                on = [(-1 if (q[j] <= lows[j] and v[j] <= 0.0) else (1 if (q[j] >= highs[j] and v[j] >= 0.0) else 0))
                      for j in range(2)]
                return a, hold(a, held_joints(on, a, mass(m, q[1])), mass(m, q[1]))

            q, v = np.array([st_.hip_rad, st_.knee_rad]), np.array([st_.hip_rad_s, st_.knee_rad_s])
            _, k1 = stage(q, v)
            k2_free, k2 = stage(q + 0.5 * dt * v, v + 0.5 * dt * k1)
            q_new = np.clip(q + dt * (v + 0.5 * dt * k1), lows, highs)
            free_v = v + dt * k2_free
            v = v + dt * k2
            on = [(-1 if q_new[j] <= lows[j] else (1 if q_new[j] >= highs[j] else 0)) for j in range(2)]
            if any(on):  # impact and resting contact at the end of the step
                mass_new = mass(m, q_new[1])
                v = hold(v, held_joints(on, free_v, mass_new), mass_new)  # chosen on the free velocities
                v = hold(v, held_joints(on, v, mass_new), mass_new)
            st_.hip_rad, st_.knee_rad, st_.hip_rad_s, st_.knee_rad_s = (*q_new, *v)
            self._step_index += 1
        self.time_s = self._step_index * self.dt_s


def mass(model, knee_rad):
    m11, m12, m22 = model.dynamics.mass_matrix(0.0, knee_rad)
    return [[m11, m12], [m12, m22]]


def closed_loop(params, plant_class, trajectory, controller_name, effects, seed, duration_s=6.0, lag=False):
    """A session without the runtime: sense, control, safety, command, advance, at 200 Hz."""
    period = 0.005
    model = PlantModel.build(params, parse_effects([effects] if effects else []))
    plant = plant_class(model, period, seed=seed)
    ctrl = make_controller(controller_name, OrthosisModel.from_params(params), trajectory, lag_compensation=lag)
    safety = SafetyLayer(params)
    r0 = trajectory.sample(0.0)
    first = ctrl.settled_pressure_mpa(r0, Measurement(0.0, r0.hip_rad, r0.knee_rad))
    plant.reset(r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s,
                pressure_mpa=safety.filter(0.0, (r0.hip_rad, r0.knee_rad), first).pressure_mpa)
    safety.reset()
    ctrl.reset()
    rows = []
    for k in range(int(duration_s / period) + 1):
        t = k * period
        plant.advance_to(t)
        hip, knee = plant.sense()
        out = ctrl.step(trajectory.sample(t), Measurement(t, hip, knee, tuple(plant.state.pressure_mpa)))
        verdict = safety.filter(t, (hip, knee), out.pressure_mpa)
        plant.command(verdict.pressure_mpa)
        rows.append((plant.state.hip_rad, plant.state.knee_rad, hip, knee, *verdict.pressure_mpa))
        if verdict.stop:
            break
    return np.array(rows)


SESSIONS = [
    (SineTrajectory(0.5), "paper", "", 0, False),
    (SineTrajectory(1.0), "allocation", "", 3, True),
    (SquareTrajectory(0.5, transition_s=0.5), "feedback", "", 1, False),
    (SineTrajectory(0.5), "paper", "extra_mass:shank=0.5,hysteresis=10,coulomb_friction=0.3", 2, True),
    (SineTrajectory(0.5), "feedback", "pneumatic_delay=0.012,passive_stiffness:knee=3,muscle_weakness:knee_extensor=0.7", 5, False),
]


@pytest.mark.parametrize("trajectory, controller_name, effects, seed, lag", SESSIONS)
def test_a_closed_loop_session_on_the_kernel_is_the_one_on_the_readable_plant(params, trajectory, controller_name,
                                                                              effects, seed, lag):
    fast = closed_loop(params, Plant, trajectory, controller_name, effects, seed, lag=lag)
    slow = closed_loop(params, ReferencePlant, trajectory, controller_name, effects, seed, lag=lag)
    assert fast.shape == slow.shape and len(fast) > 100
    assert np.ptp(fast[:, 0]) > 0.1  # a real motion
    assert np.abs(fast[:, :4] - slow[:, :4]).max() <= SESSION_TOL_RAD
    assert np.abs(fast[:, 4:] - slow[:, 4:]).max() <= 1e-6  # commands: a controller's response to those angles


@pytest.mark.parametrize("which", ["nominal", "effects"])
def test_open_loop_onto_the_end_stops_on_the_kernel_is_the_one_on_the_readable_plant(models, which):
    """Commands that drive the thigh and the knee onto their stops, rest there, and leave."""
    t = np.arange(300) * 0.005
    cmd = np.stack([0.2 + 0.1 * np.sin(2 * np.pi * f * t) for f in (0.7, 1.1, 0.4, 0.9, 1.3, 0.5)], axis=-1)
    cmd[40:120] = [0.5, 0.0, 0.0, 0.45, 0.0, 0.0]
    cmd[160:220] = [0.0, 0.45, 0.5, 0.0, 0.0, 0.2]
    runs = []
    for plant_class in (Plant, ReferencePlant):
        plant = plant_class(models[which], 0.005)
        plant.reset(math.pi / 2, 0.3, pressure_mpa=cmd[0])
        rows = []
        for c in cmd:
            plant.command(c)
            plant.advance(0.005)
            rows.append((plant.state.hip_rad, plant.state.knee_rad, plant.state.hip_rad_s, plant.state.knee_rad_s))
        runs.append(np.array(rows))
    (lo1, _), (lo2, _) = models[which].end_stops_rad
    assert np.sum(runs[0][:, 1] == lo2) > 20  # resting on the knee's stop
    if which == "nominal":
        assert np.sum(runs[0][:, 0] == lo1) > 20  # and on the thigh's
    assert np.abs(runs[0][:, :2] - runs[1][:, :2]).max() <= SESSION_TOL_RAD
    assert np.abs(runs[0][:, 2:] - runs[1][:, 2:]).max() <= 1e-6  # velocities [rad/s]


@pytest.mark.parametrize("module", [kernel, geometry_kernel, pam_kernel])
def test_a_compiled_kernel_is_built_from_its_current_source(module):
    """An in-place build does not follow edits of the .py: a stale extension would run old code."""
    if not module.COMPILED:
        pytest.skip(f"{module.__name__} runs as plain Python here")
    compiled, source = Path(module.__file__), Path(module.__file__).with_name(module.__name__.rsplit(".", 1)[1] + ".py")
    assert compiled.stat().st_mtime >= source.stat().st_mtime, (
        f"{compiled.name} is older than {source.name}: rebuild with `pip install -e .`")
