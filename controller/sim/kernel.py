"""The plant kernel: the simulated rig's right-hand side and integrator, written once.

This module is the single source of truth of the plant's dynamics and effects (what
controller/sim/plant.py documents): regulators, muscles (geometry of
controller/model/geometry_kernel.py, the PAM polynomial, hysteresis, weakness), joints (damping,
stiffness, Coulomb friction), the rigid body of controller/model/dynamics.py, the midpoint or RK4
step and the end stops as contacts. :class:`~controller.sim.plant.Plant` runs it for one rig,
:class:`~controller.sim.plant.BatchPlant` for many variants.

It is plain Python in a C-friendly subset: floats and ints, flat arrays indexed by the constants
below, one function per concern, no objects in the loops. ``kernel.pxd`` beside it gives the
types with which Cython compiles this same file at install when a C compiler is there (setup.py;
no fast-math, no fused multiply-add, so both agree to the last bits that libm allows). Without a
compiler the file runs as Python: slower, same results (tests/test_kernel.py holds the two to
each other, tests/test_plant.py both to the readable model). :data:`COMPILED` says which is
running. A traceback points into this file either way.

Numbers of one rig variant: a flat row of ``N_PAR`` floats (:func:`pack_numbers`, from
:meth:`~controller.sim.plant.PlantModel.kernel_numbers`; ``P_*`` name the fields). State of one variant: a row of ``N_STATE``
floats: q1, q2, v1, v2 [rad, rad/s], the six regulator outputs [MPa], then scratch slots: the
mid-step pressures, the muscle paths.
"""

import math

from controller.model.facts import HANGING_HIP_RAD
from controller.model.geometry_kernel import paths_into
from controller.model.effect_forms import COULOMB_VELOCITY_RAD_S, HYSTERESIS_VELOCITY_M_S

COMPILED = not __file__.endswith(".py")
# The effects' smoothing speeds (controller/sim/effects.py) as reciprocals: a multiplication is
# several times cheaper than a division, and the step does sixteen of them.
INV_HYSTERESIS_VELOCITY = 1.0 / HYSTERESIS_VELOCITY_M_S
INV_COULOMB_VELOCITY = 1.0 / COULOMB_VELOCITY_RAD_S

N_M = 6  # muscles
# Fields of a variant's row of numbers.
P_DT = 0  # plant step [s]
P_AF = 1  # 6: regulator lag over a step, 1 - exp(-dt / tau)
P_AH = 7  # 6: the same over half a step
P_HYST = 13  # 6: hysteresis half-width [N]
P_W = 19  # 6: force factor (weakness)
P_B1, P_B2 = 25, 26  # viscous damping [N m s/rad]
P_K1, P_K2 = 27, 28  # passive stiffness about the hanging posture [N m/rad]
P_C1, P_C2 = 29, 30  # Coulomb friction [N m]
P_KA, P_KB, P_KC, P_KG1, P_KG2 = 31, 32, 33, 34, 35  # rigid body (LegDynamics._consts)
P_LO1, P_HI1, P_LO2, P_HI2 = 36, 37, 38, 39  # end stops [rad]
P_RK4 = 40  # 1.0: classic RK4, 0.0: midpoint rule
P_PAM = 41  # 9: the PAM polynomial's a1..a9
N_PAR = 50
# Fields of a variant's state row.
S_Q1, S_Q2, S_V1, S_V2 = 0, 1, 2, 3
S_P = 4  # 6: regulator outputs [MPa]
S_PM = 10  # 6: mid-step pressures (the step's scratch)
S_G = 16  # 18: length, hip and knee moment arm of each muscle (the right-hand side's scratch)
N_STATE = 34
# The same, for Python code (the names above are C constants in the compiled module).
STATE_SIZE = N_STATE
STATE_PRESSURE = S_P
STATE_MID_PRESSURE = S_PM


def pack_numbers(dt_s, lag_step, lag_half_step, hysteresis_n, force_factor, damping, stiffness, coulomb,
                 rigid_body, end_stops, rk4, pam):
    """A variant's row of numbers (a list of ``N_PAR`` floats): the plant step [s], per muscle
    the regulator lag over a step and half a step (1 - exp(-dt / tau)), hysteresis [N] and force
    factor, per joint damping, stiffness and Coulomb friction, LegDynamics' five constants, the
    end stops ((lo, hi) per joint), RK4 or not, the PAM polynomial's nine coefficients."""
    row = [0.0] * N_PAR
    row[P_DT] = float(dt_s)
    for i in range(N_M):
        row[P_AF + i] = float(lag_step[i])
        row[P_AH + i] = float(lag_half_step[i])
        row[P_HYST + i] = float(hysteresis_n[i])
        row[P_W + i] = float(force_factor[i])
    row[P_B1], row[P_B2] = float(damping[0]), float(damping[1])
    row[P_K1], row[P_K2] = float(stiffness[0]), float(stiffness[1])
    row[P_C1], row[P_C2] = float(coulomb[0]), float(coulomb[1])
    for j in range(5):
        row[P_KA + j] = float(rigid_body[j])
    (row[P_LO1], row[P_HI1]), (row[P_LO2], row[P_HI2]) = end_stops
    row[P_RK4] = 1.0 if rk4 else 0.0
    for j in range(9):
        row[P_PAM + j] = float(pam[j])
    return row


def smooth_sign(x):
    """tanh(x), the effects' smoothing (controller/sim/effects.py), as sign(x) (1 - e) / (1 + e)
    with e = exp(-2 |x|) (which never overflows): the same function to an absolute 2e-16, at
    half the cost of libm's tanh (the step takes sixteen)."""
    e = math.exp(-2.0 * abs(x))
    t = (1.0 - e) / (1.0 + e)
    return t if x >= 0.0 else -t


def accel(par, rows, x, q1, q2, v1, v2):
    """Joint accelerations (hip, knee) [rad/s^2] at a state under the pressures ``x[S_PM:]``,
    with the stop reactions ``(a1u, a2u, a1, a2)``: the first two without them (free leg), the
    last two with a joint that rests on a stop and is pushed into it held (:func:`held_case`)."""
    c1 = math.cos(q1)
    s1 = math.sin(q1)
    c12 = math.cos(q1 + q2)
    s12 = math.sin(q1 + q2)
    c2 = c12 * c1 + s12 * s1
    s2 = s12 * c1 - c12 * s1
    # Joint torques other than the muscles': damping, stiffness about the hanging posture.
    t1 = -par[P_B1] * v1
    t2 = -par[P_B2] * v2
    if par[P_K1] != 0.0:
        t1 = t1 - par[P_K1] * (q1 - HANGING_HIP_RAD)
    if par[P_K2] != 0.0:
        t2 = t2 - par[P_K2] * q2
    a1 = par[P_PAM]
    a2 = par[P_PAM + 1]
    a3 = par[P_PAM + 2]
    a4 = par[P_PAM + 3]
    a5 = par[P_PAM + 4]
    a6 = par[P_PAM + 5]
    a7 = par[P_PAM + 6]
    a8 = par[P_PAM + 7]
    a9 = par[P_PAM + 8]
    paths_into(rows, N_M, c1, s1, c2, s2, c12, s12, x, S_G)
    for i in range(N_M):
        length = x[S_G + 3 * i]
        rh = x[S_G + 3 * i + 1]
        rk = x[S_G + 3 * i + 2]
        y = 1.0 - length * rows[16 * i + 1]  # contraction (geometry_kernel: ROW = 16, R_INV_REST = 1)
        p = x[S_PM + i]
        # PAM polynomial (controller/model/pam.py), grouped by powers of the pressure.
        f = (a1 + y * (a3 + y * (a6 + y * a9))) + p * ((a2 + y * (a5 + y * a8)) + p * (a4 + a7 * y))
        hysteresis = par[P_HYST + i]
        if hysteresis != 0.0:  # effects.hysteresis_force_n: higher while lengthening (L_dot = -r . qd)
            f = f + hysteresis * smooth_sign(-(rh * v1 + rk * v2) * INV_HYSTERESIS_VELOCITY)
        f = f if f > 0.0 else 0.0  # a PAM cannot push
        f = f * par[P_W + i]
        t1 = t1 + rh * f
        t2 = t2 + rk * f
    if par[P_C1] != 0.0:  # effects.coulomb_torque_nm: against the joint's velocity
        t1 = t1 - par[P_C1] * smooth_sign(v1 * INV_COULOMB_VELOCITY)
    if par[P_C2] != 0.0:
        t2 = t2 - par[P_C2] * smooth_sign(v2 * INV_COULOMB_VELOCITY)
    # Rigid body (controller/model/dynamics.py): qdd = M^-1 (tau - C - g).
    ka = par[P_KA]
    kb = par[P_KB]
    kc = par[P_KC]
    m11 = ka + 2.0 * kb * c2
    m12 = kc + kb * c2
    g12 = par[P_KG2] * c12
    r1 = t1 + kb * s2 * (v2 * v2 + 2.0 * v1 * v2) + par[P_KG1] * c1 + g12
    r2 = t2 - kb * s2 * v1 * v1 + g12
    idet = 1.0 / (m11 * kc - m12 * m12)
    a1u = (kc * r1 - m12 * r2) * idet
    a2u = (m11 * r2 - m12 * r1) * idet
    # A joint resting on a stop (not leaving it) and pushed into it is held.
    case = held_case(q1 <= par[P_LO1] and v1 <= 0.0, q1 >= par[P_HI1] and v1 >= 0.0,
                     q2 <= par[P_LO2] and v2 <= 0.0, q2 >= par[P_HI2] and v2 >= 0.0, a1u, a2u, m11, m12, kc)
    if case == 0:
        return a1u, a2u, a1u, a2u
    h1, h2 = held_apply(case, a1u, a2u, m11, m12, kc)
    return a1u, a2u, h1, h2


def held_case(lo1, hi1, lo2, hi2, x1, x2, m11, m12, m22):
    """Which joints the stops hold for a joint vector ``x`` (accelerations or velocities): 0 none,
    1 the knee, 2 the hip, 3 both. ``lo1, hi1, lo2, hi2``: the hip on its lower / upper stop, the
    knee on its lower / upper stop. The unique solution of the two-contact complementarity
    problem: a joint on a stop with ``x`` into it is held (x = 0) by a reaction on that joint
    alone; the other joint then moves as the leg with that joint locked, M11 y1 = M11 x1 + M12 x2
    (knee held) or M22 y2 = M22 x2 + M12 x1 (hip held). Candidates in turn: none, the knee, the
    hip, both."""
    into1 = (lo1 and x1 < 0.0) or (hi1 and x1 > 0.0)
    into2 = (lo2 and x2 < 0.0) or (hi2 and x2 > 0.0)
    if not (into1 or into2):
        return 0
    y1 = x1 + m12 / m11 * x2
    y2 = x2 + m12 / m22 * x1
    if into2 and not ((lo1 and y1 < 0.0) or (hi1 and y1 > 0.0)):
        return 1
    if into1 and not ((lo2 and y2 < 0.0) or (hi2 and y2 > 0.0)):
        return 2
    return 3


def held_apply(case, z1, z2, m11, m12, m22):
    """A joint vector ``z`` with the joints of :func:`held_case`'s ``case`` held."""
    if case == 1:
        return z1 + m12 / m11 * z2, 0.0
    if case == 2:
        return 0.0, z2 + m12 / m22 * z1
    if case == 3:
        return 0.0, 0.0
    return z1, z2


def step(par, rows, x, u, n):
    """``n`` plant steps of ``par[P_DT]`` for one variant, in place on its state row ``x``.

    ``u``: the six regulator inputs, held over the call (already delayed and capped by the
    supply). Per step: exact first-order regulator lag, midpoint rule or RK4 on the mechanics
    with the mid-step pressures, inelastic end stops."""
    dt = par[P_DT]
    h = 0.5 * dt
    q1 = x[S_Q1]
    q2 = x[S_Q2]
    v1 = x[S_V1]
    v2 = x[S_V2]
    rk4 = par[P_RK4] != 0.0
    lo1 = par[P_LO1]
    hi1 = par[P_HI1]
    lo2 = par[P_LO2]
    hi2 = par[P_HI2]
    for _ in range(n):
        for i in range(N_M):  # regulators: exact first-order lag over the step
            e = u[i] - x[S_P + i]
            x[S_PM + i] = x[S_P + i] + e * par[P_AH + i]
            x[S_P + i] = x[S_P + i] + e * par[P_AF + i]
        ka1u, ka2u, ka1, ka2 = accel(par, rows, x, q1, q2, v1, v2)
        vb1 = v1 + h * ka1
        vb2 = v2 + h * ka2
        kb1u, kb2u, kb1, kb2 = accel(par, rows, x, q1 + h * v1, q2 + h * v2, vb1, vb2)
        if rk4:
            vc1 = v1 + h * kb1
            vc2 = v2 + h * kb2
            kc1u, kc2u, kc1, kc2 = accel(par, rows, x, q1 + h * vb1, q2 + h * vb2, vc1, vc2)
            vd1 = v1 + dt * kc1
            vd2 = v2 + dt * kc2
            kd1u, kd2u, kd1, kd2 = accel(par, rows, x, q1 + dt * vc1, q2 + dt * vc2, vd1, vd2)
            s6 = dt / 6.0
            n1 = q1 + s6 * (v1 + 2.0 * vb1 + 2.0 * vc1 + vd1)
            n2 = q2 + s6 * (v2 + 2.0 * vb2 + 2.0 * vc2 + vd2)
            f1 = v1 + s6 * (ka1u + 2.0 * kb1u + 2.0 * kc1u + kd1u)
            f2 = v2 + s6 * (ka2u + 2.0 * kb2u + 2.0 * kc2u + kd2u)
            v1 = v1 + s6 * (ka1 + 2.0 * kb1 + 2.0 * kc1 + kd1)
            v2 = v2 + s6 * (ka2 + 2.0 * kb2 + 2.0 * kc2 + kd2)
        else:
            n1 = q1 + dt * vb1
            n2 = q2 + dt * vb2
            f1 = v1 + dt * kb1u
            f2 = v2 + dt * kb2u
            v1 = v1 + dt * kb1
            v2 = v2 + dt * kb2
        q1 = lo1 if n1 < lo1 else (hi1 if n1 > hi1 else n1)
        q2 = lo2 if n2 < lo2 else (hi2 if n2 > hi2 else n2)
        if q1 <= lo1 or q1 >= hi1 or q2 <= lo2 or q2 >= hi2:
            # End of the step on a stop. A joint whose end-of-step velocity without stop
            # reactions (f) would be into the stop it sits on is held: the contact problem on
            # those velocities (they carry both an impact and the pressing of a resting contact).
            # The held case then applies to the integrated velocities: an impact velocity is
            # removed by an impulse on its joint alone, so the free joint keeps its generalized
            # momentum (energy is only lost); with stages already held, a resting contact stays
            # exactly at rest. M at the new posture.
            c2 = math.cos(q2)
            m11 = par[P_KA] + 2.0 * par[P_KB] * c2
            m12 = par[P_KC] + par[P_KB] * c2
            kc = par[P_KC]
            case = held_case(q1 <= lo1, q1 >= hi1, q2 <= lo2, q2 >= hi2, f1, f2, m11, m12, kc)
            v1, v2 = held_apply(case, v1, v2, m11, m12, kc)
            case = held_case(q1 <= lo1, q1 >= hi1, q2 <= lo2, q2 >= hi2, v1, v2, m11, m12, kc)
            v1, v2 = held_apply(case, v1, v2, m11, m12, kc)
    x[S_Q1] = q1
    x[S_Q2] = q2
    x[S_V1] = v1
    x[S_V2] = v2


class Rig:
    """One variant's numbers, the muscle paths, its state row and its input row, held together so
    that :meth:`advance` (called once per control period) costs no conversion of arrays."""

    def __init__(self, par, rows, x, u):
        self.par = par
        self.rows = rows
        self.x = x
        self.u = u

    def advance(self, n):
        """:func:`step` ``n`` times, in place on the state row (read ``x``, set ``u`` between calls)."""
        step(self.par, self.rows, self.x, self.u, n)


def step_batch(par, rows, x, u, n):
    """:func:`step` for every variant ``b``: rows ``par[b]``, ``x[b]``, ``u[b]`` of 2-D arrays."""
    for b in range(x.shape[0]):
        step(par[b], rows, x[b], u[b], n)


def replay_batch(par, rows, x, u, commands, supply, n, out_q, out_p):
    """A whole open-loop replay of every variant in one call (no per-period work in Python):
    for each control period ``k`` of ``commands`` (K, 6), record the variant's angles into
    ``out_q[b, k]`` and regulator outputs into ``out_p[b, k]``, then :func:`step` it ``n`` times
    with the regulator inputs ``commands[k]`` capped by its supply ``supply[b]`` (no dead time:
    the input is held over the period). ``u`` (B, 6): the inputs' scratch rows. One variant after
    the other, so that its state stays in the cache over the whole replay."""
    for b in range(x.shape[0]):
        cap = supply[b]
        for k in range(commands.shape[0]):
            out_q[b, k, 0] = x[b, S_Q1]
            out_q[b, k, 1] = x[b, S_Q2]
            for i in range(N_M):
                out_p[b, k, i] = x[b, S_P + i]
                value = commands[k, i]
                u[b, i] = value if value < cap else cap
            step(par[b], rows, x[b], u[b], n)
