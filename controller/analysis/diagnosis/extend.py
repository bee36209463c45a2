"""The extended model: a parameter set with the diagnosed effects, and its TOML text.

Effects the parameter file already carries go to their own fields (one lag or dead time for all
regulators, the supply pressure, joint damping); the rest to its ``[effects]`` section
(controller/model/params.py), which the simulator and the controllers' model both read.
"""

from __future__ import annotations

import json
import math
from typing import Iterable

from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES, N_MUSCLES
from controller.model.params import OrthosisParams, params_from_dict
from controller.sim.effects import Effect


def extended_params(params: OrthosisParams, effects: Iterable[Effect], name_suffix: str = " (diagnosed)") -> OrthosisParams:
    data = params.model_dump(mode="json")
    fx = data["effects"]
    pn, joints = data["pneumatics"], data["joints"]

    def per_muscle(key: str, where: str, value: float, default: list) -> list:
        values = list(fx.get(key) or default)
        for i in (range(N_MUSCLES) if where == "all" else [MUSCLE_NAMES.index(where)]):
            values[i] = value
        return values

    def per_joint(values: list, where: str, value: float) -> list:
        values = list(values)
        for j in (range(2) if where == "all" else [JOINT_NAMES.index(where)]):
            values[j] = value
        return values

    for e in effects:
        v = float(e.value)
        if e.cause == "pneumatic_lag":
            if e.where == "all" and fx.get("time_constant_s") is None:
                pn["time_constant_s"] = v
            else:
                fx["time_constant_s"] = per_muscle("time_constant_s", e.where, v, [pn["time_constant_s"]] * N_MUSCLES)
        elif e.cause == "pneumatic_delay":
            if e.where == "all" and fx.get("dead_time_s") is None:
                pn["dead_time_s"] = v
            else:
                fx["dead_time_s"] = per_muscle("dead_time_s", e.where, v, [pn["dead_time_s"]] * N_MUSCLES)
        elif e.cause == "supply_limit":
            pn["pressure_max_mpa"] = min(pn["pressure_max_mpa"], v)
        elif e.cause == "viscous_friction":
            for j in (range(2) if e.where == "all" else [JOINT_NAMES.index(e.where)]):
                joints[f"{JOINT_NAMES[j]}_damping_nms_per_rad"] = v
        elif e.cause == "extra_mass":
            fx[f"{e.where}_extra_mass_kg"] = fx[f"{e.where}_extra_mass_kg"] + v
        elif e.cause == "hysteresis":
            fx["hysteresis_n"] = per_muscle("hysteresis_n", e.where, v, fx["hysteresis_n"])
        elif e.cause == "muscle_weakness":
            fx["force_factor"] = per_muscle("force_factor", e.where, v, fx["force_factor"])
        elif e.cause == "coulomb_friction":
            fx["coulomb_nm"] = per_joint(fx["coulomb_nm"], e.where, v)
        elif e.cause == "passive_stiffness":
            fx["stiffness_nm_per_rad"] = per_joint(fx["stiffness_nm_per_rad"], e.where, v)
        elif e.cause == "sensor_offset":
            fx["sensor_offset_rad"] = per_joint(fx["sensor_offset_rad"], e.where, v)
    if not data["name"].endswith(name_suffix):
        data["name"] = data["name"] + name_suffix
    return params_from_dict(data, "the extended model")


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"a parameter value is {v}")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def params_to_toml(params: OrthosisParams, header: str = "") -> str:
    """The TOML text of a parameter set (loads back to the same values)."""
    data = params.model_dump(mode="json")
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    tables = []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            tables.append((key, value))
        elif value is not None:
            lines.append(f"{key} = {_value(value)}")
    for key, value in tables:
        if isinstance(value, list):
            for item in value:
                lines += ["", f"[[{key}]]"] + [f"{k} = {_value(v)}" for k, v in item.items() if v is not None]
        else:
            lines += ["", f"[{key}]"] + [f"{k} = {_value(v)}" for k, v in value.items() if v is not None]
    return "\n".join(lines) + "\n"
