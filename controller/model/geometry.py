"""Muscle geometry: lengths, contractions and moment arms of the six PAMs.

Each muscle is a straight line from its origin to its insertion (docs/conventions.md). A point
(a, b) on a segment at absolute angle phi, with proximal joint J, sits at
``J + a u(phi) + b n(phi)`` where ``u = (cos phi, -sin phi)`` points along the segment and
``n = (sin phi, cos phi)`` points anterior.

Moment arms ``r_ij = -dL_i/dq_j`` are analytic. Turning joint j rotates every point distal to it
about the joint centre J_j, and d(X - J)/dphi = ((X - J)_y, -(X - J)_x) for this frame, so for a
muscle whose origin O is proximal to joint j and whose insertion is distal to it

    r_ij = cross(O - J_j, D) / L,     D = insertion - origin,   L = |D|,

and r_ij = 0 when both ends lie on the same side of the joint. Positive r_ij: tension drives q_j up.

The same code evaluates one posture with plain floats (fast, on the control path) or arrays of
postures with numpy. :func:`paper_lengths` evaluates the paper's law-of-cosines formulas, kept
as an independent cross-check of the point model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from controller.model import geometry_kernel
from controller.model.facts import MUSCLE_NAMES, SEGMENTS
from controller.model.geometry_kernel import PELVIS, SHANK, THIGH
from controller.model.params import OrthosisParams



class GeometrySample(NamedTuple):
    """Geometry of the six muscles at one posture (tuples in muscle order)."""

    length_m: tuple[float, ...]
    contraction: tuple[float, ...]
    moment_arm_hip_m: tuple[float, ...]
    moment_arm_knee_m: tuple[float, ...]


class GeometryArrays(NamedTuple):
    """Geometry of the six muscles at many postures: arrays of shape (..., 6)."""

    length_m: np.ndarray
    contraction: np.ndarray
    moment_arm_hip_m: np.ndarray
    moment_arm_knee_m: np.ndarray

    @property
    def moment_arms_m(self) -> np.ndarray:
        """Moment-arm matrix R with shape (..., 6, 2): tau = R^T F."""
        return np.stack([self.moment_arm_hip_m, self.moment_arm_knee_m], axis=-1)


@dataclass(frozen=True)
class MuscleSpec:
    name: str
    origin_segment: int
    origin_m: tuple[float, float]
    insertion_segment: int
    insertion_m: tuple[float, float]
    rest_length_m: float


@dataclass(frozen=True)
class MuscleGeometry:
    thigh_length_m: float
    muscles: tuple[MuscleSpec, ...]

    @classmethod
    def from_params(cls, params: OrthosisParams) -> "MuscleGeometry":
        specs = tuple(
            MuscleSpec(
                name=m.name,
                origin_segment=SEGMENTS.index(m.origin.segment),
                origin_m=tuple(m.origin.point_m),
                insertion_segment=SEGMENTS.index(m.insertion.segment),
                insertion_m=tuple(m.insertion.point_m),
                rest_length_m=m.rest_length_m,
            )
            for m in params.muscles
        )
        return cls(thigh_length_m=params.links.thigh_length_m, muscles=specs)

    @property
    def rest_lengths_m(self) -> np.ndarray:
        return np.array([m.rest_length_m for m in self.muscles])

    # ------------------------------------------------------------------ kernel
    def _kernel(self, c1, s1, c12, s12, sqrt, zero):
        """Lengths and moment arms for cos/sin of th1 and th1+th2 (floats or arrays)."""
        d21 = self.thigh_length_m
        kx, ky = d21 * c1, -d21 * s1  # knee position
        lengths, r_hip, r_knee = [], [], []
        for m in self.muscles:
            a, b = m.origin_m
            if m.origin_segment == PELVIS:
                ox, oy = a, b
            else:  # thigh
                ox, oy = a * c1 + b * s1, b * c1 - a * s1
            a, b = m.insertion_m
            if m.insertion_segment == THIGH:
                ix, iy = a * c1 + b * s1, b * c1 - a * s1
            else:  # shank
                ix, iy = kx + a * c12 + b * s12, ky + b * c12 - a * s12
            dx, dy = ix - ox, iy - oy
            length = sqrt(dx * dx + dy * dy)
            lengths.append(length)
            # Hip: origin on the pelvis and insertion distal to the hip.
            r_hip.append((ox * dy - oy * dx) / length if m.origin_segment == PELVIS else zero)
            # Knee: insertion on the shank and origin proximal to the knee.
            if m.insertion_segment == SHANK:
                r_knee.append(((ox - kx) * dy - (oy - ky) * dx) / length)
            else:
                r_knee.append(zero)
        return lengths, r_hip, r_knee

    @cached_property
    def kernel_rows(self):
        """Constants of the closed-form muscle paths (controller/model/geometry_kernel.py)."""
        return geometry_kernel.path_rows(self.thigh_length_m, [
            (m.origin_segment, m.origin_m, m.insertion_segment, m.insertion_m, m.rest_length_m)
            for m in self.muscles])

    @cached_property
    def _paths(self) -> geometry_kernel.MusclePaths:
        return geometry_kernel.MusclePaths(self.kernel_rows, len(self.muscles))

    def __getstate__(self) -> dict:  # pickled without the kernel object (rebuilt on use)
        return {k: v for k, v in self.__dict__.items() if k != "_paths"}

    def at(self, hip_rad: float, knee_rad: float) -> GeometrySample:
        """Geometry at one posture, in plain Python floats (the control path's fast form, by the
        closed form of controller/model/geometry_kernel.py)."""
        return GeometrySample(*self._paths.at(hip_rad, knee_rad))

    def at_reference(self, hip_rad: float, knee_rad: float) -> GeometrySample:
        """:meth:`at` by the generic point-model kernel (readable; tests hold ``at`` to it)."""
        c1, s1 = math.cos(hip_rad), math.sin(hip_rad)
        c12, s12 = math.cos(hip_rad + knee_rad), math.sin(hip_rad + knee_rad)
        lengths, r_hip, r_knee = self._kernel(c1, s1, c12, s12, math.sqrt, 0.0)
        contraction = tuple((m.rest_length_m - L) / m.rest_length_m for m, L in zip(self.muscles, lengths))
        return GeometrySample(tuple(lengths), contraction, tuple(r_hip), tuple(r_knee))

    def evaluate(self, hip_rad, knee_rad) -> GeometryArrays:
        """Geometry at arrays of postures (any broadcastable shapes): arrays (..., 6).

        Compiled: the closed form of :meth:`at`, posture by posture. As plain Python: the
        point model on numpy arrays (:meth:`evaluate_reference`; the same to 1e-12 m)."""
        if not geometry_kernel.COMPILED:
            return self.evaluate_reference(hip_rad, knee_rad)
        th1, th2 = np.broadcast_arrays(np.asarray(hip_rad, dtype=float), np.asarray(knee_rad, dtype=float))
        shape = th1.shape
        q1, q2 = np.ascontiguousarray(th1.ravel()), np.ascontiguousarray(th2.ravel())
        n, m = q1.size, len(self.muscles)
        out = [np.empty((n, m)) for _ in range(4)]
        self._paths.fill(q1, q2, *out)
        return GeometryArrays(*(a.reshape(shape + (m,)) for a in out))

    def evaluate_reference(self, hip_rad, knee_rad) -> GeometryArrays:
        """:meth:`evaluate` by the generic point-model kernel (readable; tests hold both to it)."""
        th1, th2 = np.broadcast_arrays(np.asarray(hip_rad, dtype=float), np.asarray(knee_rad, dtype=float))
        c1, s1 = np.cos(th1), np.sin(th1)
        c12, s12 = np.cos(th1 + th2), np.sin(th1 + th2)
        zero = np.zeros_like(th1)
        lengths, r_hip, r_knee = self._kernel(c1, s1, c12, s12, np.sqrt, zero)
        length = np.stack(lengths, axis=-1)
        rest = self.rest_lengths_m
        return GeometryArrays(
            length, (rest - length) / rest, np.stack(r_hip, axis=-1), np.stack(r_knee, axis=-1)
        )

    # ------------------------------------------------------------ range checks
    def longest_paths_in_range(
        self, hip_range_rad: tuple[float, float], knee_range_rad: tuple[float, float]
    ) -> list[tuple[float, float, float]]:
        """For each muscle: (longest length [m], hip_rad, knee_rad where it occurs) over a box.

        A 41 x 41 grid over the box, then three zooms of the grid around the best point (each to
        a tenth of the span): the length is smooth, so this finds the maximum to far below a
        micrometre, at a few milliseconds' cost (parameter files are validated on every load).
        """
        out = []
        for i in range(len(self.muscles)):
            (h0, h1), (k0, k1) = hip_range_rad, knee_range_rad
            best = (-math.inf, h0, k0)
            for _ in range(4):
                h = np.linspace(h0, h1, 41)
                k = np.linspace(k0, k1, 41)
                hh, kk = np.meshgrid(h, k, indexing="ij")
                length = self.evaluate(hh, kk).length_m[..., i]
                j = np.unravel_index(int(np.argmax(length)), length.shape)
                if length[j] > best[0]:
                    best = (float(length[j]), float(hh[j]), float(kk[j]))
                dh, dk = (h1 - h0) / 20.0, (k1 - k0) / 20.0
                h0, h1 = max(hip_range_rad[0], best[1] - dh), min(hip_range_rad[1], best[1] + dh)
                k0, k1 = max(knee_range_rad[0], best[2] - dk), min(knee_range_rad[1], best[2] + dk)
            out.append(best)
        return out


def paper_lengths(geometry: MuscleGeometry, hip_rad: float, knee_rad: float) -> tuple[float, ...]:
    """Muscle lengths by the paper's law-of-cosines formulas (its section 4.3).

    Mono-articular (hip shown; knee the same about the knee with th2):
        AB = sqrt(AC^2 + BC^2 - 2 AC BC cos(alpha)),  alpha = th + theta0 (agonist) or th - theta0
        (antagonist), theta0 the angle at the joint when th = 0.
    Bi-articular, with C the hip, D the knee, B the pelvis attachment and A the shank one:
        AC = sqrt(AD^2 + CD^2 - 2 AD CD cos(alpha2)),  alpha2 = pi - gamma - th2
        beta = acos((CD^2 + AC^2 - DA^2) / (2 CD AC)),  alpha3 = alpha1 - beta,  alpha1 = th1 +/- theta0
        AB = sqrt(AC^2 + CB^2 - 2 AC CB cos(alpha3)).
    Here gamma = -atan2(b, a) of the shank attachment (a, b): the paper measured its gamma on its
    own build. The paper writes alpha3 = alpha1 - beta for an attachment in front of the thigh
    axis; behind it (the bi-articular flexor's beyond th2 ~ 1.05 rad here) the triangle flips and
    alpha3 = alpha1 + beta. The side is the sign of sin(alpha2).
    """
    out = []
    d21 = geometry.thigh_length_m
    for m in geometry.muscles:
        if m.origin_segment == PELVIS and m.insertion_segment == THIGH:
            out.append(_mono_length(m.origin_m, m.insertion_m, hip_rad))
        elif m.origin_segment == THIGH and m.insertion_segment == SHANK:
            # Knee: the thigh attachment relative to the knee, in the thigh's (u, n) frame,
            # which the shank attachment leaves by turning through th2 as the thigh point
            # leaves the global frame by turning through th1.
            origin_rel = (m.origin_m[0] - d21, m.origin_m[1])
            out.append(_mono_length(origin_rel, m.insertion_m, knee_rad))
        elif m.origin_segment == PELVIS and m.insertion_segment == SHANK:
            out.append(_bi_length(m.origin_m, m.insertion_m, d21, hip_rad, knee_rad))
        else:
            raise ValueError(f"{m.name}: no law-of-cosines case for this attachment pair")
    return tuple(out)


def _theta0(fixed_xy: tuple[float, float], moving_ab: tuple[float, float]) -> tuple[float, str]:
    """The paper's theta0 (unsigned) and its case, for a joint at the origin of the frame."""
    psi_fixed = math.atan2(fixed_xy[1], fixed_xy[0])
    psi_moving = math.atan2(moving_ab[1], moving_ab[0])  # direction at joint angle 0
    signed = math.remainder(psi_fixed - psi_moving, 2.0 * math.pi)
    return abs(signed), ("agonist" if signed >= 0.0 else "antagonist")


def _mono_length(fixed_xy, moving_ab, angle_rad: float) -> float:
    ac = math.hypot(*fixed_xy)
    bc = math.hypot(*moving_ab)
    theta0, case = _theta0(fixed_xy, moving_ab)
    alpha = angle_rad + theta0 if case == "agonist" else angle_rad - theta0
    return math.sqrt(ac * ac + bc * bc - 2.0 * ac * bc * math.cos(alpha))


def _bi_length(pelvis_xy, shank_ab, d21: float, hip_rad: float, knee_rad: float) -> float:
    ad = math.hypot(*shank_ab)
    cd = d21
    cb = math.hypot(*pelvis_xy)
    gamma = -math.atan2(shank_ab[1], shank_ab[0])
    alpha2 = math.pi - gamma - knee_rad
    ac = math.sqrt(ad * ad + cd * cd - 2.0 * ad * cd * math.cos(alpha2))
    cos_beta = (cd * cd + ac * ac - ad * ad) / (2.0 * cd * ac)
    beta = math.acos(max(-1.0, min(1.0, cos_beta)))
    # Hip: thigh axis direction at th1 = 0 is u(0) = (1, 0).
    theta0, case = _theta0(pelvis_xy, (1.0, 0.0))
    alpha1 = hip_rad + theta0 if case == "agonist" else hip_rad - theta0
    in_front = math.sin(alpha2) <= 0.0  # attachment anterior to the thigh axis
    alpha3 = alpha1 - beta if in_front else alpha1 + beta
    return math.sqrt(ac * ac + cb * cb - 2.0 * ac * cb * math.cos(alpha3))


__all__ = [
    "MUSCLE_NAMES",
    "GeometryArrays",
    "GeometrySample",
    "MuscleGeometry",
    "MuscleSpec",
    "paper_lengths",
]
