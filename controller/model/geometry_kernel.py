"""The muscle paths in closed form: the fast geometry of controller/model/geometry.py.

One function, :func:`muscle_path`, gives a muscle's length and moment arms from the cosines and
sines of the joint angles and a row of constants of its attachment points. It is the geometry of
the controller path (``MuscleGeometry.at`` / ``evaluate``) and of the plant kernel
(controller/sim/kernel.py), and the only place the closed form is written.

It is the point model of geometry.py with dot products folded, so that each muscle's squared
length is a short trigonometric polynomial (c1 = cos th1, c2 = cos th2, c12 = cos(th1 + th2)):

* pelvis -> thigh:  L^2 = |P|^2 + |T|^2 - 2 (E1 c1 + E2 s1),        r_hip  = (E2 c1 - E1 s1) / L
* thigh -> shank:   L^2 = |O_k|^2 + |S|^2 - 2 (F1 c2 + F2 s2),      r_knee = (F2 c2 - F1 s2) / L
* pelvis -> shank:  L^2 = |P|^2 + |S_g|^2 - 2 (G1 c1 + G2 s1 + G3 c12 + G4 s12), with
  |S_g|^2 = d21^2 + |S|^2 + 2 d21 (a c2 + b s2);  r_hip = (G2 c1 - G1 s1 + G4 c12 - G3 s12) / L,
  r_knee = (d21 (a s2 - b c2) + G4 c12 - G3 s12) / L

(E, F, G: constants of the attachment points, :func:`path_rows`). Tests hold it to the generic
point model of geometry.py to 1e-12 m.

The module is plain Python in a C-friendly subset (floats, ints, flat arrays, no objects in the
loops). ``geometry_kernel.pxd`` beside it gives the types with which Cython compiles it at
install when a C compiler is there (setup.py); without one the same file runs as Python, with
the same results. :data:`COMPILED` says which is running.
"""

import math
from array import array

COMPILED = not __file__.endswith(".py")

PELVIS, THIGH, SHANK = 0, 1, 2
# A muscle's kind: which segments it joins (so which joints it crosses).
PELVIS_THIGH, THIGH_SHANK, PELVIS_SHANK = 0, 1, 2
# Layout of a muscle's row in the flat array of :func:`path_rows`.
ROW = 16
R_KIND, R_INV_REST = 0, 1
R_K = 2  # first of the kind's constants


def path_rows(thigh_length_m, muscles):
    """Flat ``array('d')`` of ``ROW`` numbers per muscle, in order, from the thigh length and
    ``(origin_segment, (a, b), insertion_segment, (a, b), rest_length_m)`` per muscle."""
    d21 = float(thigh_length_m)
    out = array("d", [0.0] * (ROW * len(muscles)))
    for i, (o_seg, (oa, ob), i_seg, (ia, ib), rest) in enumerate(muscles):
        oa, ob, ia, ib = float(oa), float(ob), float(ia), float(ib)
        if (o_seg, i_seg) == (PELVIS, THIGH):
            e1, e2 = oa * ia + ob * ib, oa * ib - ob * ia
            k = [PELVIS_THIGH, oa * oa + ob * ob + ia * ia + ib * ib, 2 * e1, 2 * e2, e2, e1]
        elif (o_seg, i_seg) == (THIGH, SHANK):
            ea = oa - d21
            f1, f2 = ea * ia + ob * ib, ea * ib - ob * ia
            k = [THIGH_SHANK, ea * ea + ob * ob + ia * ia + ib * ib, 2 * f1, 2 * f2, f2, f1]
        elif (o_seg, i_seg) == (PELVIS, SHANK):
            g1, g2 = d21 * oa, -d21 * ob
            g3, g4 = ia * oa + ib * ob, ib * oa - ia * ob
            k = [PELVIS_SHANK, oa * oa + ob * ob + d21 * d21 + ia * ia + ib * ib, 2 * d21 * ia, 2 * d21 * ib,
                 2 * g1, 2 * g2, 2 * g3, 2 * g4, g1, g2, g3, g4, d21 * ia, d21 * ib]
        else:
            raise ValueError(f"muscle {i}: no closed-form path from segment {o_seg} to segment {i_seg}")
        out[ROW * i + R_KIND] = float(k[0])
        out[ROW * i + R_INV_REST] = 1.0 / float(rest)
        for j, value in enumerate(k[1:]):
            out[ROW * i + R_K + j] = float(value)
    return out


def muscle_path(rows, i, c1, s1, c2, s2, c12, s12):
    """(length_m, moment_arm_hip_m, moment_arm_knee_m) of muscle ``i``; an arm is 0.0 for a joint
    the muscle does not cross."""
    r = ROW * i + R_K
    kind = rows[ROW * i + R_KIND]
    if kind == PELVIS_THIGH:
        length = math.sqrt(rows[r] - rows[r + 1] * c1 - rows[r + 2] * s1)
        inv = 1.0 / length
        return length, (rows[r + 3] * c1 - rows[r + 4] * s1) * inv, 0.0
    if kind == THIGH_SHANK:
        length = math.sqrt(rows[r] - rows[r + 1] * c2 - rows[r + 2] * s2)
        inv = 1.0 / length
        return length, 0.0, (rows[r + 3] * c2 - rows[r + 4] * s2) * inv
    w = rows[r + 10] * c12 - rows[r + 9] * s12
    length = math.sqrt(rows[r] + rows[r + 1] * c2 + rows[r + 2] * s2 - rows[r + 3] * c1 - rows[r + 4] * s1
                       - rows[r + 5] * c12 - rows[r + 6] * s12)
    inv = 1.0 / length
    return (length, (rows[r + 8] * c1 - rows[r + 7] * s1 + w) * inv,
            (rows[r + 11] * s2 - rows[r + 12] * c2 + w) * inv)


def paths_into(rows, n, c1, s1, c2, s2, c12, s12, out, at):
    """:func:`muscle_path` of the ``n`` muscles into ``out[at + 3 i : at + 3 i + 3]``: one call
    for all six (the plant kernel's right-hand side)."""
    for i in range(n):
        length, rh, rk = muscle_path(rows, i, c1, s1, c2, s2, c12, s12)
        out[at + 3 * i] = length
        out[at + 3 * i + 1] = rh
        out[at + 3 * i + 2] = rk


class MusclePaths:
    """The paths of ``n`` muscles from the rows of :func:`path_rows`, for one posture at a time
    (:meth:`at`) or many (:meth:`fill`). Compiled, it holds the rows as a C array view: a call
    costs no conversion of its arguments."""

    def __init__(self, rows, n):
        self.rows = rows
        self.n = n

    def at(self, q1, q2):
        """The geometry at one posture: four tuples (lengths [m], contractions, hip and knee
        moment arms [m])."""
        rows = self.rows
        c1 = math.cos(q1)
        s1 = math.sin(q1)
        c12 = math.cos(q1 + q2)
        s12 = math.sin(q1 + q2)
        c2 = c12 * c1 + s12 * s1
        s2 = s12 * c1 - c12 * s1
        lengths = []
        contractions = []
        hips = []
        knees = []
        for i in range(self.n):
            length, rh, rk = muscle_path(rows, i, c1, s1, c2, s2, c12, s12)
            lengths.append(length)
            contractions.append(1.0 - length * rows[ROW * i + R_INV_REST])
            hips.append(rh)
            knees.append(rk)
        return tuple(lengths), tuple(contractions), tuple(hips), tuple(knees)

    def fill(self, q1, q2, length, contraction, r_hip, r_knee):
        """:meth:`at` for postures ``q1[k], q2[k]``, into rows of (K, n) arrays."""
        rows = self.rows
        for k in range(q1.shape[0]):
            c1 = math.cos(q1[k])
            s1 = math.sin(q1[k])
            c12 = math.cos(q1[k] + q2[k])
            s12 = math.sin(q1[k] + q2[k])
            c2 = c12 * c1 + s12 * s1
            s2 = s12 * c1 - c12 * s1
            for i in range(self.n):
                L, rh, rk = muscle_path(rows, i, c1, s1, c2, s2, c12, s12)
                length[k, i] = L
                contraction[k, i] = 1.0 - L * rows[ROW * i + R_INV_REST]
                r_hip[k, i] = rh
                r_knee[k, i] = rk
