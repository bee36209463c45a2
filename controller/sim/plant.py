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

:class:`Plant` is one rig (the live simulator); :class:`BatchPlant` runs B parameter variants at
once (replays for the diagnosis, parameter sweeps). Both run the one plant kernel,
controller/sim/kernel.py, on the numbers of a :class:`PlantModel` (:meth:`PlantModel.kernel_numbers`).
:func:`reference_accel` is the same right-hand side from the model-core modules, readable and
slow: the tests hold the kernel to it.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, fields, replace
from typing import Iterable, Sequence

import numpy as np

from controller.sim import kernel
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

    @property
    def size(self) -> int:
        """Number of variants: 1 for a built model, B for a stacked one."""
        return int(np.broadcast(*[np.asarray(v) for v in self.time_constant_s],
                                np.asarray(self.dynamics.thigh_mass_kg)).size)

    def kernel_numbers(self, dt_s: float) -> np.ndarray:
        """The kernel's numbers (controller/sim/kernel.py, :func:`~controller.sim.kernel.pack_numbers`) for a plant step of
        ``dt_s``: an array (size, N_PAR), one row per variant."""
        if self.integrator not in ("midpoint", "rk4"):
            raise ValueError(f"unknown integrator {self.integrator!r}")
        b = self.size

        def column(value) -> np.ndarray:  # a field as B values
            return np.broadcast_to(np.asarray(value, dtype=float), (b,))

        tau = [column(t) for t in self.time_constant_s]
        per_muscle = {
            "lag_step": [1.0 - np.exp(-dt_s / t) for t in tau],
            "lag_half_step": [1.0 - np.exp(-0.5 * dt_s / t) for t in tau],
            "hysteresis_n": [column(v) for v in self.hysteresis_n],
            "force_factor": [column(v) for v in self.force_factor],
            "damping": [column(v) for v in self.damping_nms_per_rad],
            "stiffness": [column(v) for v in self.stiffness_nm_per_rad],
            "coulomb": [column(v) for v in self.coulomb_nm],
            "rigid_body": [column(v) for v in self.dynamics._consts],
        }
        rows = [kernel.pack_numbers(dt_s, end_stops=self.end_stops_rad, rk4=self.integrator == "rk4",
                                    pam=self.pam.coefficients,
                                    **{name: [v[i] for v in values] for name, values in per_muscle.items()})
                for i in range(b)]
        return np.array(rows, dtype=float)

def reference_accel(model: PlantModel, q1: float, q2: float, v1: float, v2: float, p: Sequence[float]):
    """The plant's right-hand side from the model-core modules, readable and slow.

    Returns (hip_rad_s2, knee_rad_s2, muscle forces [N]). The kernel must equal it (without
    the stop reactions, which act only on a joint resting on its stop).
    """
    g = model.geometry.at_reference(q1, q2)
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
        if model.size != 1:
            raise ValueError("a Plant is one rig: use BatchPlant for a stacked model")
        self._par = array("d", model.kernel_numbers(self.dt_s)[0].tolist())
        self._rows = model.geometry.kernel_rows
        self._x = array("d", [0.0] * kernel.STATE_SIZE)
        self._u = array("d", [0.0] * N_MUSCLES)
        self._rig = kernel.Rig(self._par, self._rows, self._x, self._u)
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
        st, x, u = self.state, self._x, self._u
        x[0], x[1], x[2], x[3] = st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s
        for i in range(N_MUSCLES):
            x[kernel.STATE_PRESSURE + i] = st.pressure_mpa[i]
        supply = self.model.supply_mpa
        if self._has_delay:  # the delayed input may change from one step to the next
            for _ in range(steps):
                for i, value in enumerate(self._regulator_input()):
                    u[i] = value if value < supply else supply
                self._rig.advance(1)
                self._step_index += 1
        else:
            for i, value in enumerate(self._command):
                u[i] = value if value < supply else supply
            self._rig.advance(steps)
            self._step_index += steps
        st.hip_rad, st.knee_rad, st.hip_rad_s, st.knee_rad_s = x[0], x[1], x[2], x[3]
        st.pressure_mpa = x[kernel.STATE_PRESSURE:kernel.STATE_PRESSURE + N_MUSCLES].tolist()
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
        self.size = model.size
        self._par = np.ascontiguousarray(model.kernel_numbers(self.dt_s))
        self._rows = model.geometry.kernel_rows

    def _step(self, x: np.ndarray, u: np.ndarray, n: int) -> None:
        """``n`` kernel steps of every variant, in place on the state rows ``x`` (B, N_STATE)."""
        if kernel.COMPILED:
            kernel.step_batch(self._par, self._rows, x, u, n)
            return
        # The same kernel as plain Python: on lists, which Python indexes much faster than arrays.
        par, rows = self._par.tolist(), self._rows
        xs, us = x.tolist(), u.tolist()
        for b in range(len(xs)):
            kernel.step(par[b], rows, xs[b], us[b], n)
        x[:] = xs

    def _replay_periods(self, x, cmd, p0, supply, dead, has_delay, out_q, out_p) -> None:
        """:meth:`replay` period by period from Python: with dead times (the input may change
        within a period), or on the kernel as plain Python."""
        period, dt, substeps, n = self.control_period_s, self.dt_s, self.substeps, cmd.shape[0]
        p = kernel.STATE_PRESSURE
        muscle = np.arange(N_MUSCLES)
        for k in range(n):
            out_q[:, k, :] = x[:, :2]
            out_p[:, k, :] = x[:, p:p + N_MUSCLES]
            if has_delay:  # per-variant dead time: the input may change within the period
                t = (k * substeps + np.arange(substeps)) * dt  # the period's plant steps
                j = np.floor((t[:, None, None] - dead[None]) / period + 1e-9).astype(int)  # (S, B, 6)
                held = np.where(j < 0, p0[muscle], cmd[np.clip(j, 0, n - 1), muscle])
                u_steps = np.minimum(held, supply[None])
                for s in range(substeps):
                    self._step(x, np.ascontiguousarray(u_steps[s]), 1)
            else:
                self._step(x, np.ascontiguousarray(np.minimum(cmd[k][None, :], supply)), substeps)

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
        p0 = cmd[0] if pressure_mpa is None else np.asarray(pressure_mpa, dtype=float)
        supply = (np.asarray(m.supply_mpa) * ones)[:, None]  # (B, 1)
        x = np.zeros((b, kernel.STATE_SIZE))
        x[:, 0], x[:, 1], x[:, 2], x[:, 3] = hip_rad, knee_rad, hip_rad_s, knee_rad_s
        p = kernel.STATE_PRESSURE
        x[:, p:p + N_MUSCLES] = np.minimum(p0[None, :], supply)
        dead = np.stack([np.asarray(d, dtype=float) * ones for d in m.dead_time_s], axis=-1)  # (B, 6)
        has_delay = bool(np.any(dead > 0))
        off1, off2 = (np.asarray(o) * ones for o in m.sensor_offset_rad)
        out_q = np.empty((b, n, 2))
        out_p = np.empty((b, n, N_MUSCLES))
        period, substeps = self.control_period_s, self.substeps
        if kernel.COMPILED and not has_delay:  # the whole replay in the kernel, one call
            kernel.replay_batch(self._par, self._rows, x, np.empty((b, N_MUSCLES)), np.ascontiguousarray(cmd),
                                np.ascontiguousarray(supply[:, 0]), substeps, out_q, out_p)
        else:
            self._replay_periods(x, cmd, p0, supply, dead, has_delay, out_q, out_p)
        time_s = np.arange(n) * period
        return BatchResult(
            time_s=time_s,
            hip_rad=out_q[:, :, 0],
            knee_rad=out_q[:, :, 1],
            hip_sensor_rad=out_q[:, :, 0] + off1[:, None],
            knee_sensor_rad=out_q[:, :, 1] + off2[:, None],
            pressure_mpa=out_p,
        )
