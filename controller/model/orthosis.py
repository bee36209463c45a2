"""The orthosis model as controllers see it: dynamics, muscle geometry and PAM force model."""

from __future__ import annotations

import functools
from dataclasses import dataclass

from controller.model.effect_forms import coulomb_torque_nm, hysteresis_force_n
from controller.model.dynamics import LegDynamics
from controller.model.geometry import MuscleGeometry
from controller.model.kinematics import ankle_position_m, hip_flexion_rad, knee_position_m
from controller.model.pam import PamModel, describe_flags
from controller.model.facts import HANGING_POSTURE_RAD, MUSCLE_NAMES
from controller.model.params import OrthosisParams, default_params

# The smoothing speeds of the simulator's Coulomb friction and hysteresis
# (controller/sim/effects.py, which this layer cannot import; tests hold them equal).


@dataclass(frozen=True)
class OrthosisModel:
    params: OrthosisParams
    dynamics: LegDynamics
    geometry: MuscleGeometry
    pam: PamModel

    @classmethod
    def from_params(cls, params: OrthosisParams | None = None) -> "OrthosisModel":
        params = default_params() if params is None else params
        return cls(
            params=params,
            dynamics=LegDynamics.from_params(params),
            geometry=MuscleGeometry.from_params(params),
            pam=PamModel.from_params(params),
        )

    @property
    def damping_nms_per_rad(self) -> tuple[float, float]:
        return self.params.joints.damping_nms_per_rad

    # The parameter file's [effects] (a diagnosed model): what the controllers compensate.
    @functools.cached_property  # the parameters are frozen; asked every control period
    def has_effects(self) -> bool:
        fx = self.params.effects
        return (any(fx.hysteresis_n) or any(f != 1.0 for f in fx.force_factor) or any(fx.coulomb_nm)
                or any(fx.stiffness_nm_per_rad) or any(fx.sensor_offset_rad))

    def passive_torque_nm(self, hip_rad: float, knee_rad: float, hip_rad_s: float, knee_rad_s: float) -> tuple[float, float]:
        """Torques the joints' Coulomb friction and passive stiffness exert (not the damping)."""
        fx = self.params.effects
        (c1, c2), (k1, k2) = fx.coulomb_nm, fx.stiffness_nm_per_rad
        t1 = -k1 * (hip_rad - HANGING_POSTURE_RAD[0]) + coulomb_torque_nm(c1, hip_rad_s)
        t2 = -k2 * (knee_rad - HANGING_POSTURE_RAD[1]) + coulomb_torque_nm(c2, knee_rad_s)
        return t1, t2

    def commanded_forces_n(self, forces_n, moment_arm_hip_m, moment_arm_knee_m, hip_rad_s: float,
                           knee_rad_s: float) -> tuple[float, ...]:
        """The static-model forces to ask of each muscle for it to deliver ``forces_n``: divided by
        its force factor, less its hysteresis at the muscle's lengthening speed."""
        fx = self.params.effects
        out = []
        for i, f in enumerate(forces_n):
            f = f / fx.force_factor[i]
            h = fx.hysteresis_n[i]
            if h:
                lengthening = -(moment_arm_hip_m[i] * hip_rad_s + moment_arm_knee_m[i] * knee_rad_s)
                f -= hysteresis_force_n(h, lengthening)
            out.append(f)
        return tuple(out)

    def quick_look(
        self,
        hip_rad: float,
        knee_rad: float,
        hip_rad_s: float = 0.0,
        knee_rad_s: float = 0.0,
        hip_rad_s2: float = 0.0,
        knee_rad_s2: float = 0.0,
        force_n: float | None = None,
    ) -> dict:
        """The engineer's quick look at one posture and motion (the ``airgait model`` command).

        Joint torques by inverse dynamics (rigid body, and with the nominal joint damping), and
        for each muscle its length, contraction, moment arms and the pressure it needs to pull
        ``force_n`` (default: the base force R).
        """
        force = self.params.control.base_force_n if force_n is None else float(force_n)
        tau_hip, tau_knee = self.dynamics.inverse(hip_rad, knee_rad, hip_rad_s, knee_rad_s, hip_rad_s2, knee_rad_s2)
        b_hip, b_knee = self.damping_nms_per_rad
        geo = self.geometry.at(hip_rad, knee_rad)
        muscles = []
        for i, name in enumerate(MUSCLE_NAMES):
            pressure, flags = self.pam.pressure_for_force(force, geo.contraction[i])
            low, high = self.pam.force_bounds_n(geo.contraction[i])
            muscles.append(
                {
                    "name": name,
                    "length_m": geo.length_m[i],
                    "contraction": geo.contraction[i],
                    "moment_arm_hip_m": geo.moment_arm_hip_m[i],
                    "moment_arm_knee_m": geo.moment_arm_knee_m[i],
                    "force_n": force,
                    "pressure_mpa": pressure,
                    "pressure_status": describe_flags(flags),
                    "force_range_n": [low, high],
                }
            )
        knee = knee_position_m(self.params.links, hip_rad)
        ankle = ankle_position_m(self.params.links, hip_rad, knee_rad)
        return {
            "posture": {
                "hip_rad": hip_rad,
                "knee_rad": knee_rad,
                "hip_flexion_rad": hip_flexion_rad(hip_rad),
                "knee_flexion_rad": knee_rad,
                "knee_position_m": list(knee),
                "ankle_position_m": list(ankle),
            },
            "motion": {
                "hip_rad_s": hip_rad_s,
                "knee_rad_s": knee_rad_s,
                "hip_rad_s2": hip_rad_s2,
                "knee_rad_s2": knee_rad_s2,
            },
            "torque": {
                "tau_hip_nm": tau_hip,
                "tau_knee_nm": tau_knee,
                "tau_hip_with_damping_nm": tau_hip + b_hip * hip_rad_s,
                "tau_knee_with_damping_nm": tau_knee + b_knee * knee_rad_s,
            },
            "muscles": muscles,
        }
