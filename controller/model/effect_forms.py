"""The smooth forms of the effects with a sign, defined once for every layer: the plant kernel
(controller/sim/kernel.py), the controllers' model (controller/model/orthosis.py), the diagnosis
and the bench's hysteresis fit all use these."""

from __future__ import annotations

import math

# Hysteresis (force higher while the muscle lengthens, by a half-width) and
# Coulomb friction (against the joint's velocity) are tanh-smoothed over these speeds.
HYSTERESIS_VELOCITY_M_S = 0.01
COULOMB_VELOCITY_RAD_S = 0.05


def hysteresis_force_n(half_width_n, lengthening_m_s, tanh=math.tanh):
    """Force added to a muscle's static force while it lengthens at ``lengthening_m_s`` [m/s]
    (negative while it shortens): ``half_width_n * tanh(lengthening / 10 mm/s)``. Pass
    ``tanh=np.tanh`` for arrays."""
    return half_width_n * tanh(lengthening_m_s / HYSTERESIS_VELOCITY_M_S)


def coulomb_torque_nm(torque_nm, velocity_rad_s, tanh=math.tanh):
    """Coulomb friction torque opposing the joint's velocity, smoothed over 0.05 rad/s."""
    return -torque_nm * tanh(velocity_rad_s / COULOMB_VELOCITY_RAD_S)
