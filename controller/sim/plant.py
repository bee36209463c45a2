"""The simulated orthosis: rigid-body leg driven by six PAMs, with regulators, joints, sensors.

State: joint angles and velocities (hip_rad, knee_rad, hip_rad_s, knee_rad_s) and the six
regulator output pressures. Per integration step of ``1 / plant_rate_hz`` (>= 1 kHz):

1. Regulators: the commanded pressure, delayed by the dead time and capped by the supply,
   drives a first-order lag, integrated exactly over the step.
2. Muscles: length and moment arms from the geometry, force from the PAM polynomial at the
   regulator pressure (its mid-step value), plus hysteresis (force higher while lengthening, by a
   half-width, smoothed as tanh(L_dot / 10 mm/s)), times a weakness factor, never negative.
3. Joints: tau = R(q)^T F - viscous damping - Coulomb friction (smoothed as tanh(qd / 0.05 rad/s))
   - passive stiffness about the hanging posture.
4. Rigid body: forward dynamics of controller/model/dynamics.py (extra point masses included),
   integrated by the midpoint rule (default) or classic RK4, pressures held over the step.
5. Hard end stops: a joint reaching a stop stays there and loses its velocity into the stop
   (a perfectly inelastic contact). The stop's reaction acts on that joint alone: while a joint
   rests on its stop the other moves as the leg with that joint locked, and at an impact the
   other joint keeps its generalized momentum (energy is only lost).

Sensors read th + offset + Gaussian noise (seeded).

:class:`Plant` is one rig in plain Python floats (the live simulator); :class:`BatchPlant` runs
B parameter variants at once on numpy arrays (replays for the diagnosis, parameter sweeps). Both
use the right-hand side compiled by controller/sim/compiled.py for the same :class:`PlantModel`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Iterable, Sequence

import numpy as np

from controller.sim.compiled import compile_stepper
from controller.model.dynamics import LegDynamics
from controller.sim.effects import Effect, coulomb_torque_nm, hysteresis_force_n
from controller.model.geometry import MuscleGeometry
from controller.model.pam import PamModel
from controller.model.facts import HANGING_POSTURE_RAD, JOINT_NAMES, MUSCLE_NAMES, N_MUSCLES
from controller.model.params import OrthosisParams



@dataclass(frozen=True)
class PlantModel:
    """Numbers of one simulated rig: the nominal orthosis with its effects applied.

    Per-muscle fields hold six values (muscle order); per-joint fields (hip, knee). In a stacked
    model (:meth:`stack`) each value is an array of shape (B,), one entry per variant.
    """

    dynamics: LegDynamics
    geometry: MuscleGeometry
    pam: PamModel
    time_constant_s: tuple
    dead_time_s: tuple
    hysteresis_n: tuple
    force_factor: tuple
    supply_mpa: object
    damping_nms_per_rad: tuple
    coulomb_nm: tuple
    stiffness_nm_per_rad: tuple
    sensor_offset_rad: tuple
    noise_rad: float
    end_stops_rad: tuple
    plant_rate_hz: float
    integrator: str = "midpoint"
    effects: tuple = ()

    @classmethod
    def build(cls, params: OrthosisParams, effects: Iterable[Effect] = ()) -> "PlantModel":
        effects = tuple(effects)
        # The parameter file's [effects] section first (a diagnosed model), then the effects given.
        fx = params.effects
        tau = list(fx.muscle_time_constants_s(params.pneumatics))
        dead = list(fx.muscle_dead_times_s(params.pneumatics))
        hyst = list(fx.hysteresis_n)
        factor = list(fx.force_factor)
        supply = params.pneumatics.pressure_max_mpa
        damping = list(params.joints.damping_nms_per_rad)
        coulomb = list(fx.coulomb_nm)
        stiffness = list(fx.stiffness_nm_per_rad)
        offset = list(fx.sensor_offset_rad)
        extra_mass = {"thigh": 0.0, "shank": 0.0}
        per_muscle = {"pneumatic_lag": tau, "pneumatic_delay": dead, "hysteresis": hyst, "muscle_weakness": factor}
        per_joint = {"viscous_friction": damping, "coulomb_friction": coulomb, "passive_stiffness": stiffness,
                     "sensor_offset": offset}
        for e in effects:
            if e.cause in per_muscle:
                targets = range(N_MUSCLES) if e.where == "all" else [MUSCLE_NAMES.index(e.where)]
                for i in targets:
                    per_muscle[e.cause][i] = e.value
            elif e.cause in per_joint:
                targets = range(2) if e.where == "all" else [JOINT_NAMES.index(e.where)]
                for j in targets:
                    per_joint[e.cause][j] = e.value
            elif e.cause == "supply_limit":
                supply = min(supply, e.value)
            elif e.cause == "extra_mass":
                extra_mass[e.where] += e.value
        dynamics = LegDynamics.from_params(params).with_point_masses(extra_mass["thigh"], extra_mass["shank"])
        return cls(
            dynamics=dynamics,
            geometry=MuscleGeometry.from_params(params),
            pam=PamModel.from_params(params),
            time_constant_s=tuple(tau),
            dead_time_s=tuple(dead),
            hysteresis_n=tuple(hyst),
            force_factor=tuple(factor),
            supply_mpa=supply,
            damping_nms_per_rad=tuple(damping),
            coulomb_nm=tuple(coulomb),
            stiffness_nm_per_rad=tuple(stiffness),
            sensor_offset_rad=tuple(offset),
            noise_rad=params.sensors.potentiometer_noise_rad,
            end_stops_rad=params.joints.end_stops_rad,
            plant_rate_hz=params.simulator.plant_rate_hz,
            integrator=params.simulator.integrator,
            effects=effects,
        )

    @classmethod
    def stack(cls, models: Sequence["PlantModel"]) -> "PlantModel":
        """B models with one geometry and PAM fit as one model of (B,) arrays (for BatchPlant)."""
        if not models:
            raise ValueError("stack needs at least one model")
        first = models[0]
        for m in models[1:]:
            if m.geometry != first.geometry or m.pam != first.pam:
                raise ValueError("stacked plant variants must share the muscle geometry and the PAM model")
            if m.end_stops_rad != first.end_stops_rad or m.plant_rate_hz != first.plant_rate_hz:
                raise ValueError("stacked plant variants must share end stops and plant rate")

        def col(values) -> np.ndarray:
            return np.asarray(values, dtype=float)

        dyn = LegDynamics(**{f.name: col([getattr(m.dynamics, f.name) for m in models])
                             for f in fields(LegDynamics)})

        def per_item(name: str, count: int) -> tuple:
            return tuple(col([getattr(m, name)[i] for m in models]) for i in range(count))

        return replace(
            first,
            dynamics=dyn,
            time_constant_s=per_item("time_constant_s", N_MUSCLES),
            dead_time_s=per_item("dead_time_s", N_MUSCLES),
            hysteresis_n=per_item("hysteresis_n", N_MUSCLES),
            force_factor=per_item("force_factor", N_MUSCLES),
            supply_mpa=col([m.supply_mpa for m in models]),
            damping_nms_per_rad=per_item("damping_nms_per_rad", 2),
            coulomb_nm=per_item("coulomb_nm", 2),
            stiffness_nm_per_rad=per_item("stiffness_nm_per_rad", 2),
            sensor_offset_rad=per_item("sensor_offset_rad", 2),
            effects=tuple(m.effects for m in models),
        )


def reference_accel(model: PlantModel, q1: float, q2: float, v1: float, v2: float, p: Sequence[float]):
    """The plant's right-hand side from the model-core modules, readable and slow.

    Returns (hip_rad_s2, knee_rad_s2, muscle forces [N]). The compiled kernel must equal it.
    """
    g = model.geometry.at(q1, q2)
    t1 = -model.damping_nms_per_rad[0] * v1 - model.stiffness_nm_per_rad[0] * (q1 - HANGING_POSTURE_RAD[0])
    t2 = -model.damping_nms_per_rad[1] * v2 - model.stiffness_nm_per_rad[1] * (q2 - HANGING_POSTURE_RAD[1])
    forces = []
    for i in range(N_MUSCLES):
        f = model.pam.polynomial_n(p[i], g.contraction[i])
        lengthening_m_s = -(g.moment_arm_hip_m[i] * v1 + g.moment_arm_knee_m[i] * v2)
        f += hysteresis_force_n(model.hysteresis_n[i], lengthening_m_s)
        f = max(f, 0.0) * model.force_factor[i]
        forces.append(f)
        t1 += g.moment_arm_hip_m[i] * f
        t2 += g.moment_arm_knee_m[i] * f
    t1 += coulomb_torque_nm(model.coulomb_nm[0], v1)
    t2 += coulomb_torque_nm(model.coulomb_nm[1], v2)
    a1, a2 = model.dynamics.forward(q1, q2, v1, v2, t1, t2)
    return a1, a2, forces


def _substeps(plant_rate_hz: float, control_period_s: float) -> int:
    return max(1, math.ceil(plant_rate_hz * control_period_s - 1e-9))


@dataclass
class PlantState:
    hip_rad: float
    knee_rad: float
    hip_rad_s: float
    knee_rad_s: float
    pressure_mpa: list


class Plant:
    """One simulated rig in plain Python floats: command, integrate, sense."""

    def __init__(self, model: PlantModel, control_period_s: float, seed: int = 0) -> None:
        self.model = model
        self.control_period_s = float(control_period_s)
        # A whole number of plant steps per control period, at least at the plant rate.
        self.substeps = _substeps(model.plant_rate_hz, self.control_period_s)
        self.dt_s = self.control_period_s / self.substeps
        self._advance = compile_stepper(model, self.dt_s, "scalar")
        self._delay_steps = tuple(d / self.dt_s for d in model.dead_time_s)
        self._has_delay = any(d > 0.0 for d in model.dead_time_s)
        self._rng = np.random.default_rng(seed)
        self._noise: list = []
        self._noise_i = 0
        self.reset(*HANGING_POSTURE_RAD)

    def reset(self, hip_rad: float, knee_rad: float, hip_rad_s: float = 0.0, knee_rad_s: float = 0.0,
              pressure_mpa: Sequence[float] | None = None) -> None:
        """Place the leg at a state, regulators settled at ``pressure_mpa`` (default vented)."""
        p = [0.0] * N_MUSCLES if pressure_mpa is None else [min(float(x), self.model.supply_mpa) for x in pressure_mpa]
        self.state = PlantState(float(hip_rad), float(knee_rad), float(hip_rad_s), float(knee_rad_s), p)
        self._command = list(p)
        self._history: list[tuple[int, tuple[float, ...]]] = [(-(10**12), tuple(p))]
        self._step_index = 0
        self.time_s = 0.0

    # --------------------------------------------------------------- commands
    def command(self, pressure_mpa: Sequence[float]) -> None:
        """Set the six regulator commands [MPa] from now on (zero-order hold)."""
        self._command = [float(x) for x in pressure_mpa]
        if self._has_delay:
            self._history.append((self._step_index, tuple(self._command)))
            horizon = self._step_index - max(self._delay_steps) - 2
            while len(self._history) > 2 and self._history[1][0] <= horizon:
                self._history.pop(0)

    def vent(self) -> None:
        """Command zero pressure on every regulator (the regulators still take their lag)."""
        self.command([0.0] * N_MUSCLES)

    def _regulator_input(self) -> list[float]:
        if not self._has_delay:
            return self._command
        out = []
        for i, delay in enumerate(self._delay_steps):
            reach = self._step_index - delay + 1e-9
            value = self._history[0][1][i]
            for k, cmd in self._history:
                if k > reach:
                    break
                value = cmd[i]
            out.append(value)
        return out

    # ------------------------------------------------------------ integration
    def advance_to(self, time_s: float) -> None:
        """Integrate up to ``time_s`` (rounded to whole plant steps)."""
        steps = int(round(time_s / self.dt_s)) - self._step_index
        if steps <= 0:
            return
        st = self.state
        supply = self.model.supply_mpa
        if self._has_delay:  # the delayed input may change from one step to the next
            for _ in range(steps):
                u = [x if x < supply else supply for x in self._regulator_input()]
                st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s, st.pressure_mpa = self._advance(
                    st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s, st.pressure_mpa, u, 1)
                self._step_index += 1
        else:
            u = [x if x < supply else supply for x in self._command]
            st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s, st.pressure_mpa = self._advance(
                st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s, st.pressure_mpa, u, steps)
            self._step_index += steps
        self.time_s = self._step_index * self.dt_s

    def advance(self, duration_s: float) -> None:
        self.advance_to(self.time_s + duration_s)

    # ---------------------------------------------------------------- sensors
    def sense(self) -> tuple[float, float]:
        """Potentiometer readings (hip_rad, knee_rad): true angle + offset + noise."""
        if self._noise_i >= len(self._noise):
            self._noise = (self._rng.standard_normal((4096, 2)) * self.model.noise_rad).tolist()
            self._noise_i = 0
        n1, n2 = self._noise[self._noise_i]
        self._noise_i += 1
        o1, o2 = self.model.sensor_offset_rad
        return self.state.hip_rad + o1 + n1, self.state.knee_rad + o2 + n2

    def muscle_forces_n(self) -> list[float]:
        """Forces [N] the six muscles exert now (from the readable model)."""
        st = self.state
        return reference_accel(self.model, st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s, st.pressure_mpa)[2]


@dataclass
class BatchResult:
    """Output of a batched open-loop replay: arrays of shape (B, N)."""

    time_s: np.ndarray
    hip_rad: np.ndarray
    knee_rad: np.ndarray
    hip_sensor_rad: np.ndarray
    knee_sensor_rad: np.ndarray
    pressure_mpa: np.ndarray  # (B, N, 6) regulator outputs


class BatchPlant:
    """B plant variants integrated together on numpy arrays (one geometry, many parameters)."""

    def __init__(self, model: PlantModel, control_period_s: float) -> None:
        self.model = model
        self.control_period_s = float(control_period_s)
        self.substeps = _substeps(model.plant_rate_hz, self.control_period_s)
        self.dt_s = self.control_period_s / self.substeps
        self._advance = compile_stepper(model, self.dt_s, "array")
        self.size = int(np.broadcast(*[np.asarray(v) for v in model.time_constant_s],
                                     np.asarray(model.dynamics.thigh_mass_kg)).size)

    def replay(self, commands_mpa: np.ndarray, hip_rad: float, knee_rad: float, hip_rad_s: float = 0.0,
               knee_rad_s: float = 0.0, pressure_mpa: Sequence[float] | None = None) -> BatchResult:
        """Play a sequence of commands (N, 6), one per control period, open loop.

        Every variant starts from the same state; row k of the result is the state at the start
        of control period k (when command k is issued), as a session log records it.
        """
        cmd = np.asarray(commands_mpa, dtype=float)
        if cmd.ndim != 2 or cmd.shape[1] != N_MUSCLES:
            raise ValueError(f"commands must have shape (N, {N_MUSCLES}), got {cmd.shape}")
        if not np.all(np.isfinite(cmd)):
            raise ValueError("commands contain NaN or inf")
        m, b, n = self.model, self.size, cmd.shape[0]
        ones = np.ones(b)
        q1, q2, v1, v2 = hip_rad * ones, knee_rad * ones, hip_rad_s * ones, knee_rad_s * ones
        p0 = cmd[0] if pressure_mpa is None else np.asarray(pressure_mpa, dtype=float)
        supply = np.asarray(m.supply_mpa) * ones
        p = [np.minimum(p0[i] * ones, supply) for i in range(N_MUSCLES)]
        dead = [np.asarray(d) * ones for d in m.dead_time_s]
        has_delay = any(np.any(d > 0) for d in dead)
        off1, off2 = (np.asarray(o) * ones for o in m.sensor_offset_rad)
        out_q = np.empty((b, n, 2))
        out_p = np.empty((b, n, N_MUSCLES))
        advance, period, dt = self._advance, self.control_period_s, self.dt_s
        for k in range(n):
            out_q[:, k, 0], out_q[:, k, 1] = q1, q2
            out_p[:, k, :] = np.stack(p, axis=-1)
            if has_delay:  # per-variant dead time: the input may change within the period
                for s in range(self.substeps):
                    t = (k * self.substeps + s) * dt
                    u = []
                    for i in range(N_MUSCLES):
                        j = np.floor((t - dead[i]) / period + 1e-9).astype(int)
                        u.append(np.minimum(np.where(j < 0, p0[i], cmd[np.clip(j, 0, n - 1), i]), supply))
                    q1, q2, v1, v2, p = advance(q1, q2, v1, v2, p, u, 1)
            else:
                u = [np.minimum(cmd[k, i], supply) for i in range(N_MUSCLES)]
                q1, q2, v1, v2, p = advance(q1, q2, v1, v2, p, u, self.substeps)
        time_s = np.arange(n) * period
        return BatchResult(
            time_s=time_s,
            hip_rad=out_q[:, :, 0],
            knee_rad=out_q[:, :, 1],
            hip_sensor_rad=out_q[:, :, 0] + off1[:, None],
            knee_sensor_rad=out_q[:, :, 1] + off2[:, None],
            pressure_mpa=out_p,
        )
