"""The orthosis model as controllers see it: dynamics, muscle geometry and PAM force model."""

from __future__ import annotations

from dataclasses import dataclass

from controller.model.dynamics import LegDynamics
from controller.model.geometry import MuscleGeometry
from controller.model.kinematics import ankle_position_m, hip_flexion_rad, knee_position_m
from controller.model.pam import PamModel, describe_flags
from controller.model.facts import MUSCLE_NAMES
from controller.model.params import OrthosisParams, default_params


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
