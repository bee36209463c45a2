"""Rigid-body dynamics of the two-link leg (thigh and shank), Newton-Euler closed form.

    M(q) qdd + C(q, qd) + g(q) = tau,      q = (th1, th2) = (hip_rad, knee_rad)

with, for the links of docs/conventions.md (frame: x forward, y up, phi = pi/2 hangs down),

    M11 = I11 + I22 + m1 d1^2 + m2 (d2^2 + d21^2) + 2 m2 d2 d21 cos th2
    M12 = I22 + m2 d2^2 + m2 d2 d21 cos th2,          M22 = I22 + m2 d2^2
    C1  = -m2 d2 d21 sin th2 (th2d^2 + 2 th1d th2d),   C2 = m2 d2 d21 sin th2 th1d^2
    g1  = -(m1 d1 + m2 d21) g cos th1 - m2 d2 g cos(th1 + th2),   g2 = -m2 d2 g cos(th1 + th2)

These are the paper's C1 and C2 term for term, except gravity: the paper prints
``+ d g m cos(theta)``, which with this frame makes the hanging posture th1 = pi/2 an inverted,
unstable one. The physics (potential V = -sum m g y_com, g(q) = dV/dq) has the opposite sign;
the paper's expressions with g replaced by -g reproduce these (tests/test_dynamics.py).

Every function takes floats (plain Python math: fast on the control path) or numpy arrays of any
broadcastable shape (vectorized over samples or parameter variants). Joint damping, friction and
muscle torques are the plant's business (controller/sim/plant.py), not the rigid body's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.model.params import Links, OrthosisParams


def _xp(x):
    return np if isinstance(x, np.ndarray) else math


@dataclass(frozen=True)
class LegDynamics:
    thigh_mass_kg: float
    shank_mass_kg: float
    thigh_inertia_kgm2: float
    shank_inertia_kgm2: float
    thigh_com_m: float
    shank_com_m: float
    thigh_length_m: float
    gravity_mps2: float = 9.81

    @classmethod
    def from_links(cls, links: Links) -> "LegDynamics":
        return cls(
            thigh_mass_kg=links.thigh_mass_kg,
            shank_mass_kg=links.shank_mass_kg,
            thigh_inertia_kgm2=links.thigh_inertia_kgm2,
            shank_inertia_kgm2=links.shank_inertia_kgm2,
            thigh_com_m=links.thigh_com_m,
            shank_com_m=links.shank_com_m,
            thigh_length_m=links.thigh_length_m,
            gravity_mps2=links.gravity_mps2,
        )

    @classmethod
    def from_params(cls, params: OrthosisParams) -> "LegDynamics":
        """The leg of a parameter set, with the point masses of its ``[effects]`` section."""
        fx = params.effects
        leg = cls.from_links(params.links)
        if fx.thigh_extra_mass_kg or fx.shank_extra_mass_kg:
            leg = leg.with_point_masses(fx.thigh_extra_mass_kg, fx.shank_extra_mass_kg)
        return leg

    # Grouped constants of the closed form.
    @property
    def _k(self) -> tuple[float, float, float, float, float]:
        m1, m2 = self.thigh_mass_kg, self.shank_mass_kg
        d1, d2, d21 = self.thigh_com_m, self.shank_com_m, self.thigh_length_m
        i1, i2, g = self.thigh_inertia_kgm2, self.shank_inertia_kgm2, self.gravity_mps2
        return (
            i1 + i2 + m1 * d1 * d1 + m2 * (d2 * d2 + d21 * d21),  # M11 without the cos term
            m2 * d2 * d21,  # coupling
            i2 + m2 * d2 * d2,  # M22
            (m1 * d1 + m2 * d21) * g,  # hip gravity
            m2 * d2 * g,  # shank gravity
        )

    def __post_init__(self) -> None:
        object.__setattr__(self, "_consts", self._k)

    # ------------------------------------------------------------------ terms
    def mass_matrix(self, hip_rad, knee_rad):
        """(M11, M12, M22) of the symmetric mass matrix [kg m^2]."""
        ka, kb, kc, _, _ = self._consts
        c2 = _xp(knee_rad).cos(knee_rad)
        return ka + 2.0 * kb * c2, kc + kb * c2, kc + 0.0 * c2

    def coriolis(self, hip_rad, knee_rad, hip_rad_s, knee_rad_s):
        """(C1, C2): Coriolis and centrifugal torques [N m]."""
        kb = self._consts[1]
        s2 = _xp(knee_rad).sin(knee_rad)
        return -kb * s2 * (knee_rad_s * knee_rad_s + 2.0 * hip_rad_s * knee_rad_s), kb * s2 * hip_rad_s * hip_rad_s

    def gravity(self, hip_rad, knee_rad):
        """(g1, g2): torques [N m] that gravity's potential demands, g = dV/dq."""
        _, _, _, kg1, kg2 = self._consts
        xp = _xp(hip_rad + knee_rad)
        g12 = -kg2 * xp.cos(hip_rad + knee_rad)
        return -kg1 * xp.cos(hip_rad) + g12, g12

    def inverse(self, hip_rad, knee_rad, hip_rad_s, knee_rad_s, hip_rad_s2, knee_rad_s2):
        """Joint torques (tau_hip_nm, tau_knee_nm) for a posture, velocity and acceleration."""
        ka, kb, kc, kg1, kg2 = self._consts
        xp = _xp(hip_rad + knee_rad)
        c2, s2 = xp.cos(knee_rad), xp.sin(knee_rad)
        g12 = -kg2 * xp.cos(hip_rad + knee_rad)
        m12 = kc + kb * c2
        tau1 = (
            (ka + 2.0 * kb * c2) * hip_rad_s2
            + m12 * knee_rad_s2
            - kb * s2 * (knee_rad_s * knee_rad_s + 2.0 * hip_rad_s * knee_rad_s)
            - kg1 * xp.cos(hip_rad)
            + g12
        )
        tau2 = m12 * hip_rad_s2 + kc * knee_rad_s2 + kb * s2 * hip_rad_s * hip_rad_s + g12
        return tau1, tau2

    def forward(self, hip_rad, knee_rad, hip_rad_s, knee_rad_s, tau_hip_nm, tau_knee_nm):
        """Joint accelerations (hip_rad_s2, knee_rad_s2) under joint torques: M^-1 (tau - C - g)."""
        ka, kb, kc, kg1, kg2 = self._consts
        xp = _xp(hip_rad + knee_rad)
        c2, s2 = xp.cos(knee_rad), xp.sin(knee_rad)
        g12 = -kg2 * xp.cos(hip_rad + knee_rad)
        m11 = ka + 2.0 * kb * c2
        m12 = kc + kb * c2
        r1 = tau_hip_nm + kb * s2 * (knee_rad_s * knee_rad_s + 2.0 * hip_rad_s * knee_rad_s) + kg1 * xp.cos(hip_rad) - g12
        r2 = tau_knee_nm - kb * s2 * hip_rad_s * hip_rad_s - g12
        det = m11 * kc - m12 * m12
        return (kc * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det

    def energy(self, hip_rad, knee_rad, hip_rad_s, knee_rad_s):
        """(kinetic_j, potential_j); potential is zero with both centres of mass at hip height."""
        m11, m12, m22 = self.mass_matrix(hip_rad, knee_rad)
        kinetic = 0.5 * (m11 * hip_rad_s * hip_rad_s + 2.0 * m12 * hip_rad_s * knee_rad_s + m22 * knee_rad_s * knee_rad_s)
        _, _, _, kg1, kg2 = self._consts
        xp = _xp(hip_rad + knee_rad)
        potential = -kg1 * xp.sin(hip_rad) - kg2 * xp.sin(hip_rad + knee_rad)
        return kinetic, potential

    def with_point_masses(self, thigh_extra_kg: float = 0.0, shank_extra_kg: float = 0.0) -> "LegDynamics":
        """The same leg with point masses added at the segments' centres of mass (the inertias
        about the centres of mass are unchanged: a point mass there adds none)."""
        return replace(self, thigh_mass_kg=self.thigh_mass_kg + thigh_extra_kg,
                       shank_mass_kg=self.shank_mass_kg + shank_extra_kg)
