"""The plant's right-hand side and integrator compiled into straight-line Python.

The simulator evaluates muscle geometry, PAM forces and rigid-body dynamics two (midpoint) or
four (RK4) times per plant step. Written generically, with loops over muscles and calls into the
geometry, PAM and dynamics modules, one evaluation costs ~7 us; specialized to one parameter set,
with the attachment points folded into constants, no loops and no calls, it costs ~3 us. This
module generates the specialized functions from a :class:`~controller.sim.plant.PlantModel`.

The geometry here is the closed form of the point model of controller/model/geometry.py, written with
dot products so that each muscle's squared length is a short trigonometric polynomial:

* pelvis -> thigh:  L^2 = |P|^2 + |T|^2 - 2 (E1 c1 + E2 s1),        r_hip  = (E2 c1 - E1 s1) / L
* thigh -> shank:   L^2 = |O_k|^2 + |S|^2 - 2 (F1 c2 + F2 s2),      r_knee = (F2 c2 - F1 s2) / L
* pelvis -> shank:  L^2 = |P|^2 + |S_g|^2 - 2 (G1 c1 + G2 s1 + G3 c12 + G4 s12), with
  |S_g|^2 = d21^2 + |S|^2 + 2 d21 (a c2 + b s2);  r_hip = (G2 c1 - G1 s1 + G4 c12 - G3 s12) / L,
  r_knee = (d21 (a s2 - b c2) + G4 c12 - G3 s12) / L

(c1 = cos th1, c2 = cos th2, c12 = cos(th1 + th2); E, F, G constants of the attachment points).
The tests hold the compiled functions to controller/model/geometry.py, pam.py and dynamics.py
(tests/test_plant.py) to 1e-12.

``mode="scalar"`` gives functions on floats; ``mode="array"`` the same on numpy arrays of shape
(B,), for B parameter variants at once: per-variant parameters (lags, masses, friction ...) may
then be arrays.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from controller.model.facts import HANGING_HIP_RAD, N_MUSCLES
from controller.model.geometry import PELVIS, SHANK, THIGH
from controller.sim.effects import COULOMB_VELOCITY_RAD_S, HYSTERESIS_VELOCITY_M_S



def _nonzero(value) -> bool:
    return bool(np.any(np.asarray(value) != 0.0))


def _lit(x: float) -> str:
    text = repr(float(x))
    return f"({text})" if text.startswith("-") else text


def _trig_lines(fn: str, q1: str, q2: str) -> list[str]:
    return [f"c1 = {fn}cos({q1}); s1 = {fn}sin({q1}); c12 = {fn}cos({q1} + {q2}); s12 = {fn}sin({q1} + {q2})",
            "c2 = c12 * c1 + s12 * s1; s2 = s12 * c1 - c12 * s1"]


def _muscle_geometry_lines(geometry, m, fn: str, sfx: str = "") -> list[str]:
    """Lines setting ``L<sfx>`` (length [m]) and ``rh<sfx>``/``rk<sfx>`` (moment arms [m]) of one
    muscle from the names of :func:`_trig_lines`. A muscle crossing one joint sets only its arm."""
    d21 = geometry.thigh_length_m
    oa, ob = m.origin_m
    ia, ib = m.insertion_m
    kind = (m.origin_segment, m.insertion_segment)
    L, iL, rh, rk, w = (f"{n}{sfx}" for n in ("L", "iL", "rh", "rk", "w"))
    if kind == (PELVIS, THIGH):
        e1, e2 = oa * ia + ob * ib, oa * ib - ob * ia
        const = oa * oa + ob * ob + ia * ia + ib * ib
        return [f"{L} = {fn}sqrt({_lit(const)} - {_lit(2 * e1)} * c1 - {_lit(2 * e2)} * s1); {iL} = 1.0 / {L}",
                f"{rh} = ({_lit(e2)} * c1 - {_lit(e1)} * s1) * {iL}"]
    if kind == (THIGH, SHANK):
        ea = oa - d21
        f1, f2 = ea * ia + ob * ib, ea * ib - ob * ia
        const = ea * ea + ob * ob + ia * ia + ib * ib
        return [f"{L} = {fn}sqrt({_lit(const)} - {_lit(2 * f1)} * c2 - {_lit(2 * f2)} * s2); {iL} = 1.0 / {L}",
                f"{rk} = ({_lit(f2)} * c2 - {_lit(f1)} * s2) * {iL}"]
    if kind == (PELVIS, SHANK):
        g1, g2 = d21 * oa, -d21 * ob
        g3, g4 = ia * oa + ib * ob, ib * oa - ia * ob
        const = oa * oa + ob * ob + d21 * d21 + ia * ia + ib * ib
        return [
            f"{w} = {_lit(g4)} * c12 - {_lit(g3)} * s12; "
            f"{L} = {fn}sqrt({_lit(const)} + {_lit(2 * d21 * ia)} * c2 + {_lit(2 * d21 * ib)} * s2"
            f" - {_lit(2 * g1)} * c1 - {_lit(2 * g2)} * s1 - {_lit(2 * g3)} * c12 - {_lit(2 * g4)} * s12); "
            f"{iL} = 1.0 / {L}",
            f"{rh} = ({_lit(g2)} * c1 - {_lit(g1)} * s1 + {w}) * {iL}",
            f"{rk} = ({_lit(d21 * ia)} * s2 - {_lit(d21 * ib)} * c2 + {w}) * {iL}",
        ]
    raise ValueError(f"{m.name}: no compiled geometry for this attachment pair")


def _accel_lines(model, mode: str, values: dict, q1: str, q2: str, v1: str, v2: str, p: list[str],
                 out: tuple[str, str]) -> list[str]:
    """Lines computing joint accelerations ``out`` from a state and six pressure names."""
    geometry, pam, dyn = model.geometry, model.pam, model.dynamics
    a1, a2, a3, a4, a5, a6, a7, a8, a9 = (float(c) for c in pam.coefficients)
    fn = "np." if mode == "array" else ""
    L: list[str] = _trig_lines(fn, q1, q2)
    emit = L.append
    values["B1"], values["B2"] = model.damping_nms_per_rad
    emit(f"t1 = -B1 * {v1}; t2 = -B2 * {v2}")
    k1, k2 = model.stiffness_nm_per_rad
    if _nonzero(k1):
        values["K1"] = k1
        emit(f"t1 = t1 - K1 * ({q1} - {_lit(HANGING_HIP_RAD)})")
    if _nonzero(k2):
        values["K2"] = k2
        emit(f"t2 = t2 - K2 * ({q2})")
    for i, m in enumerate(geometry.muscles):
        emit(f"# {m.name}")
        has_hip, has_knee = m.origin_segment == PELVIS, m.insertion_segment == SHANK
        L += _muscle_geometry_lines(geometry, m, fn)
        emit(f"y = 1.0 - L * {_lit(1.0 / m.rest_length_m)}; x = {p[i]}")
        emit(
            f"f = ({_lit(a1)} + y * ({_lit(a3)} + y * ({_lit(a6)} + y * {_lit(a9)})))"
            f" + x * (({_lit(a2)} + y * ({_lit(a5)} + y * {_lit(a8)})) + x * ({_lit(a4)} + {_lit(a7)} * y))"
        )
        hyst = model.hysteresis_n[i]
        if _nonzero(hyst):
            values[f"H{i}"] = hyst
            speed = " + ".join(s for s, on in ((f"rh * {v1}", has_hip), (f"rk * {v2}", has_knee)) if on)
            emit(f"f = f + H{i} * {fn}tanh(-({speed}) * {_lit(1.0 / HYSTERESIS_VELOCITY_M_S)})")
        emit("f = np.maximum(f, 0.0)" if mode == "array" else "f = f if f > 0.0 else 0.0")
        factor = model.force_factor[i]
        if np.any(np.asarray(factor) != 1.0):
            values[f"W{i}"] = factor
            emit(f"f = f * W{i}")
        if has_hip:
            emit("t1 = t1 + rh * f")
        if has_knee:
            emit("t2 = t2 + rk * f")
    c1_, c2_ = model.coulomb_nm
    if _nonzero(c1_):
        values["C1"] = c1_
        emit(f"t1 = t1 - C1 * {fn}tanh({v1} * {_lit(1.0 / COULOMB_VELOCITY_RAD_S)})")
    if _nonzero(c2_):
        values["C2"] = c2_
        emit(f"t2 = t2 - C2 * {fn}tanh({v2} * {_lit(1.0 / COULOMB_VELOCITY_RAD_S)})")
    # Rigid body (controller/model/dynamics.py): qdd = M^-1 (tau - C - g). Masses may vary per variant.
    for name, value in zip(("KA", "KB", "KC", "KG1", "KG2"), dyn._consts):
        values[name] = value
    emit("m11 = KA + 2.0 * KB * c2; m12 = KC + KB * c2; g12 = KG2 * c12")
    emit(f"r1 = t1 + KB * s2 * ({v2} * {v2} + 2.0 * {v1} * {v2}) + KG1 * c1 + g12")
    emit(f"r2 = t2 - KB * s2 * {v1} * {v1} + g12")
    emit("idet = 1.0 / (m11 * KC - m12 * m12)")
    emit(f"{out[0]} = (KC * r1 - m12 * r2) * idet; {out[1]} = (m11 * r2 - m12 * r1) * idet")
    return L


def _held_case_lines(mode: str, x: tuple[str, str], stops: tuple[str, str, str, str], m22: str) -> list[str]:
    """Lines setting ``hk``, ``hh``, ``hb`` (knee held, hip held, both held; bools or masks): the
    unique solution of the two-contact complementarity problem for a joint vector ``x``
    (accelerations or velocities). ``stops``: boolean expressions (hip on its lower stop, hip on
    its upper stop, knee lower, knee upper). A joint on a stop with ``x`` into it is held (x = 0)
    by a reaction on that joint alone; the other joint then moves as the leg with that joint
    locked: M11 y1 = M11 x1 + M12 x2 (knee held) or M22 y2 = M22 x2 + M12 x1 (hip held), with
    ``m11``, ``m12`` in scope. Candidates in turn: none, the knee, the hip, both."""
    x1, x2 = x
    lo_1, hi_1, lo_2, hi_2 = stops
    if mode == "array":
        return [
            f"sl1 = {lo_1}; su1 = {hi_1}; sl2 = {lo_2}; su2 = {hi_2}",
            f"i1 = (sl1 & ({x1} < 0.0)) | (su1 & ({x1} > 0.0)); i2 = (sl2 & ({x2} < 0.0)) | (su2 & ({x2} > 0.0))",
            f"y1 = {x1} + m12 / m11 * {x2}; y2 = {x2} + m12 / {m22} * {x1}",
            "hk = i2 & ~((sl1 & (y1 < 0.0)) | (su1 & (y1 > 0.0)))",
            "hh = ~hk & i1 & ~((sl2 & (y2 < 0.0)) | (su2 & (y2 > 0.0))); hb = (i1 | i2) & ~hk & ~hh",
        ]
    return [
        f"sl1 = {lo_1}; su1 = {hi_1}; sl2 = {lo_2}; su2 = {hi_2}",
        "hk = hh = hb = False",
        f"if (sl1 and {x1} < 0.0) or (su1 and {x1} > 0.0) or (sl2 and {x2} < 0.0) or (su2 and {x2} > 0.0):",
        f"    y1 = {x1} + m12 / m11 * {x2}; y2 = {x2} + m12 / {m22} * {x1}",
        f"    if ((sl2 and {x2} < 0.0) or (su2 and {x2} > 0.0)) and not ((sl1 and y1 < 0.0) or (su1 and y1 > 0.0)):",
        "        hk = True",
        f"    elif ((sl1 and {x1} < 0.0) or (su1 and {x1} > 0.0)) and not ((sl2 and y2 < 0.0) or (su2 and y2 > 0.0)):",
        "        hh = True",
        "    else:",
        "        hb = True",
    ]


def _held_apply_lines(mode: str, z: tuple[str, str], m22: str) -> list[str]:
    """Lines applying the held case (``hk``/``hh``/``hb``) to a joint vector ``z``."""
    z1, z2 = z
    if mode == "array":
        return [f"y1 = {z1} + m12 / m11 * {z2}; y2 = {z2} + m12 / {m22} * {z1}",
                f"{z1} = np.where(hk, y1, np.where(hh | hb, 0.0, {z1})); {z2} = np.where(hk | hb, 0.0, np.where(hh, y2, {z2}))"]
    return ["if hk:", f"    {z1} = {z1} + m12 / m11 * {z2}; {z2} = 0.0",
            "elif hh:", f"    {z2} = {z2} + m12 / {m22} * {z1}; {z1} = 0.0",
            "elif hb:", f"    {z1} = 0.0; {z2} = 0.0"]


def _contact_lines(model, mode: str, q1: str, q2: str, v1: str, v2: str, a: tuple[str, str]) -> list[str]:
    """Lines after :func:`_accel_lines` (whose ``m11``, ``m12``, ``KC`` they use) holding a joint
    that rests on an end stop (not leaving it) and is pushed into it: the stop's reaction keeps
    its acceleration at zero and the other joint moves as the leg with that joint locked, not with
    the unconstrained coupling of M^-1. The unconstrained values are kept as ``<a>u``."""
    (lo1, hi1), (lo2, hi2) = model.end_stops_rad
    if mode == "array":
        stops = (f"(({q1}) <= {_lit(lo1)}) & ({v1} <= 0.0)", f"(({q1}) >= {_lit(hi1)}) & ({v1} >= 0.0)",
                 f"(({q2}) <= {_lit(lo2)}) & ({v2} <= 0.0)", f"(({q2}) >= {_lit(hi2)}) & ({v2} >= 0.0)")
    else:
        stops = (f"({q1}) <= {_lit(lo1)} and {v1} <= 0.0", f"({q1}) >= {_lit(hi1)} and {v1} >= 0.0",
                 f"({q2}) <= {_lit(lo2)} and {v2} <= 0.0", f"({q2}) >= {_lit(hi2)} and {v2} >= 0.0")
    return ([f"{a[0]}u = {a[0]}; {a[1]}u = {a[1]}"] + _held_case_lines(mode, a, stops, "KC")
            + _held_apply_lines(mode, a, "KC"))


def _build(inner: str, values: dict, mode: str, what: str) -> Callable:
    """Compile ``make(<values>)`` around the inner function's source and call it."""
    namespace: dict[str, object] = {"np": np}
    if mode == "scalar":  # closure-bound math functions: cheaper than attribute lookups
        values = {**values, "cos": math.cos, "sin": math.sin, "sqrt": math.sqrt, "tanh": math.tanh}
    source = f"def make({', '.join(sorted(values))}):\n{inner}"
    exec(compile(source, f"<airgait {what} {mode}>", "exec"), namespace)
    func = namespace["make"](**values)
    func.source = source  # kept for inspection and debugging
    return func


def _check_mode(mode: str) -> None:
    if mode not in ("scalar", "array"):
        raise ValueError(f"mode must be 'scalar' or 'array', not {mode!r}")


def compile_accel(model, mode: str = "scalar") -> Callable:
    """``accel(q1, q2, v1, v2, p) -> (a1, a2)``: joint accelerations [rad/s^2] for a state and
    the six regulator pressures ``p`` [MPa]."""
    _check_mode(mode)
    values: dict[str, object] = {}
    lines = _accel_lines(model, mode, values, "q1", "q2", "v1", "v2", [f"p[{i}]" for i in range(N_MUSCLES)],
                         ("a1", "a2"))
    lines.append("return a1, a2")
    body = "\n".join("        " + line for line in lines)
    return _build("    def accel(q1, q2, v1, v2, p):\n" + body + "\n    return accel\n", values, mode, "accel")


def compile_stepper(model, dt_s: float, mode: str = "scalar") -> Callable:
    """``advance(q1, q2, v1, v2, p, u, n) -> (q1, q2, v1, v2, p)``: ``n`` plant steps of ``dt_s``.

    ``p``: the six regulator output pressures (a list); ``u``: their six inputs, held over the
    call (already delayed and capped by the supply). Per step: exact first-order regulator lag,
    midpoint rule or RK4 on the mechanics with the mid-step pressures, inelastic end stops.
    """
    _check_mode(mode)
    values: dict[str, object] = {}
    for i, tau in enumerate(model.time_constant_s):
        values[f"AF{i}"] = 1.0 - np.exp(-dt_s / np.asarray(tau, dtype=float)) if mode == "array" else 1.0 - math.exp(-dt_s / tau)
        values[f"AH{i}"] = (1.0 - np.exp(-0.5 * dt_s / np.asarray(tau, dtype=float)) if mode == "array"
                            else 1.0 - math.exp(-0.5 * dt_s / tau))
    pm = [f"pm{i}" for i in range(N_MUSCLES)]
    lines: list[str] = [", ".join(f"p{i}" for i in range(N_MUSCLES)) + " = p",
                        ", ".join(f"u{i}" for i in range(N_MUSCLES)) + " = u",
                        f"dt = {_lit(dt_s)}; h = {_lit(0.5 * dt_s)}",
                        "for _ in range(n):"]
    body: list[str] = []
    for i in range(N_MUSCLES):
        body.append(f"e = u{i} - p{i}; pm{i} = p{i} + e * AH{i}; p{i} = p{i} + e * AF{i}")
    body += _accel_lines(model, mode, values, "q1", "q2", "v1", "v2", pm, ("ka1", "ka2"))
    body += _contact_lines(model, mode, "q1", "q2", "v1", "v2", ("ka1", "ka2"))
    body.append("vb1 = v1 + h * ka1; vb2 = v2 + h * ka2")
    body += _accel_lines(model, mode, values, "q1 + h * v1", "q2 + h * v2", "vb1", "vb2", pm, ("kb1", "kb2"))
    body += _contact_lines(model, mode, "q1 + h * v1", "q2 + h * v2", "vb1", "vb2", ("kb1", "kb2"))
    if model.integrator == "rk4":
        body.append("vc1 = v1 + h * kb1; vc2 = v2 + h * kb2")
        body += _accel_lines(model, mode, values, "q1 + h * vb1", "q2 + h * vb2", "vc1", "vc2", pm, ("kc1", "kc2"))
        body += _contact_lines(model, mode, "q1 + h * vb1", "q2 + h * vb2", "vc1", "vc2", ("kc1", "kc2"))
        body.append("vd1 = v1 + dt * kc1; vd2 = v2 + dt * kc2")
        body += _accel_lines(model, mode, values, "q1 + dt * vc1", "q2 + dt * vc2", "vd1", "vd2", pm, ("kd1", "kd2"))
        body += _contact_lines(model, mode, "q1 + dt * vc1", "q2 + dt * vc2", "vd1", "vd2", ("kd1", "kd2"))
        body.append("s6 = dt / 6.0")
        body.append("n1 = q1 + s6 * (v1 + 2.0 * vb1 + 2.0 * vc1 + vd1); n2 = q2 + s6 * (v2 + 2.0 * vb2 + 2.0 * vc2 + vd2)")
        body.append("f1 = v1 + s6 * (ka1u + 2.0 * kb1u + 2.0 * kc1u + kd1u); f2 = v2 + s6 * (ka2u + 2.0 * kb2u + 2.0 * kc2u + kd2u)")
        body.append("v1 = v1 + s6 * (ka1 + 2.0 * kb1 + 2.0 * kc1 + kd1); v2 = v2 + s6 * (ka2 + 2.0 * kb2 + 2.0 * kc2 + kd2)")
    elif model.integrator == "midpoint":
        body.append("n1 = q1 + dt * vb1; n2 = q2 + dt * vb2; f1 = v1 + dt * kb1u; f2 = v2 + dt * kb2u")
        body.append("v1 = v1 + dt * kb1; v2 = v2 + dt * kb2")
    else:
        raise ValueError(f"unknown integrator {model.integrator!r}")
    (lo1, hi1), (lo2, hi2) = model.end_stops_rad
    # End of the step. Stops: a joint whose end-of-step velocity without stop reactions (f1, f2)
    # would be into the stop it sits on is held, the unique solution of the contact problem on
    # those velocities (they carry both an impact and the pressing of a resting contact). The held
    # case then applies to the integrated velocities: an impact velocity is removed by an impulse
    # on its joint alone, so the free joint keeps its generalized momentum (energy only lost);
    # with stages already held, a resting contact stays exactly at rest. M at the new posture.
    stops = (f"q1 <= {_lit(lo1)}", f"q1 >= {_lit(hi1)}", f"q2 <= {_lit(lo2)}", f"q2 >= {_lit(hi2)}")
    if mode == "array":
        body.append(f"q1 = np.clip(n1, {_lit(lo1)}, {_lit(hi1)}); q2 = np.clip(n2, {_lit(lo2)}, {_lit(hi2)})")
        body.append("c2 = np.cos(q2); m11 = KA + 2.0 * KB * c2; m12 = KC + KB * c2")
        body += _held_case_lines(mode, ("f1", "f2"), stops, "KC") + _held_apply_lines(mode, ("v1", "v2"), "KC")
        body += _held_case_lines(mode, ("v1", "v2"), stops, "KC") + _held_apply_lines(mode, ("v1", "v2"), "KC")
    else:
        for q, n, lo, hi in (("q1", "n1", lo1, hi1), ("q2", "n2", lo2, hi2)):
            body.append(f"{q} = {_lit(lo)} if {n} < {_lit(lo)} else ({_lit(hi)} if {n} > {_lit(hi)} else {n})")
        body.append(f"if q1 <= {_lit(lo1)} or q1 >= {_lit(hi1)} or q2 <= {_lit(lo2)} or q2 >= {_lit(hi2)}:")
        body.append("    c2 = cos(q2); m11 = KA + 2.0 * KB * c2; m12 = KC + KB * c2")
        inner = (_held_case_lines(mode, ("f1", "f2"), stops, "KC") + _held_apply_lines(mode, ("v1", "v2"), "KC")
                 + _held_case_lines(mode, ("v1", "v2"), stops, "KC") + _held_apply_lines(mode, ("v1", "v2"), "KC"))
        body += ["    " + line for line in inner]
    lines += ["    " + line for line in body]
    lines.append("return q1, q2, v1, v2, [" + ", ".join(f"p{i}" for i in range(N_MUSCLES)) + "]")
    text = "\n".join("        " + line for line in lines)
    return _build("    def advance(q1, q2, v1, v2, p, u, n):\n" + text + "\n    return advance\n", values, mode, "stepper")


def compile_geometry(geometry, mode: str = "scalar") -> Callable:
    """``at(q1, q2) -> (lengths, contractions, r_hip, r_knee)``: tuples of six floats (scalar) or
    six arrays shaped like the angles (array mode)."""
    _check_mode(mode)
    fn = "np." if mode == "array" else ""
    zero = "np.zeros_like(c1)" if mode == "array" else "0.0"
    lines = _trig_lines(fn, "q1", "q2")
    names = {"L": [], "y": [], "rh": [], "rk": []}
    for i, m in enumerate(geometry.muscles):
        lines += _muscle_geometry_lines(geometry, m, fn, str(i))
        lines.append(f"y{i} = 1.0 - L{i} * {_lit(1.0 / m.rest_length_m)}")
        names["L"].append(f"L{i}")
        names["y"].append(f"y{i}")
        names["rh"].append(f"rh{i}" if m.origin_segment == PELVIS else zero)
        names["rk"].append(f"rk{i}" if m.insertion_segment == SHANK else zero)
    groups = ", ".join("(" + ", ".join(names[k]) + ",)" for k in ("L", "y", "rh", "rk"))
    lines.append(f"return {groups}")
    body = "\n".join("        " + line for line in lines)
    return _build("    def at(q1, q2):\n" + body + "\n    return at\n", {}, mode, "geometry")
