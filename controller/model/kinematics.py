"""Forward kinematics of the double pendulum and clinical angle conversions.

Frame (docs/conventions.md): hip at the origin, x forward, y up; a segment at absolute angle
phi points along u(phi) = (cos phi, -sin phi). The knee is at d21 u(th1), the ankle at
d21 u(th1) + dT2 u(th1 + th2): the paper's "equations of the double pendulum".
Clinical angles, as motion labs report them: hip flexion = pi/2 - th1, knee flexion = th2.
"""

from __future__ import annotations

import math

import numpy as np

from controller.model.facts import HANGING_HIP_RAD
from controller.model.params import Links



def _xp(x):
    return np if isinstance(x, np.ndarray) else math


def knee_position_m(links: Links, hip_rad, knee_rad=None):
    """Knee (x, y) [m]; ``knee_rad`` is accepted for symmetry and unused."""
    xp = _xp(hip_rad)
    d21 = links.thigh_length_m
    return d21 * xp.cos(hip_rad), -d21 * xp.sin(hip_rad)


def ankle_position_m(links: Links, hip_rad, knee_rad):
    """Ankle (x, y) [m] for postures (floats or arrays)."""
    xp = _xp(hip_rad + knee_rad)
    d21, dt2 = links.thigh_length_m, links.shank_length_m
    phi2 = hip_rad + knee_rad
    return d21 * xp.cos(hip_rad) + dt2 * xp.cos(phi2), -d21 * xp.sin(hip_rad) - dt2 * xp.sin(phi2)


def ankle_path_m(links: Links, hip_rad: np.ndarray, knee_rad: np.ndarray) -> np.ndarray:
    """Ankle path of a trajectory: array (N, 2) of (x, y) [m]."""
    x, y = ankle_position_m(links, np.asarray(hip_rad, dtype=float), np.asarray(knee_rad, dtype=float))
    return np.stack([x, y], axis=-1)


def hip_flexion_rad(hip_rad):
    """Clinical hip flexion from the orthosis hip angle th1."""
    return HANGING_HIP_RAD - hip_rad


def knee_flexion_rad(knee_rad):
    """Clinical knee flexion from the orthosis knee angle th2 (the same number)."""
    return knee_rad


def orthosis_from_clinical(hip_flexion, knee_flexion):
    """(hip_rad, knee_rad) in the orthosis convention from clinical flexion angles [rad]."""
    return HANGING_HIP_RAD - hip_flexion, knee_flexion
