"""Replay a session log's commands open loop on the simulator, for many rig variants at once.

This is what the diagnosis builds on: given measured data (any log in the layout of
docs/formats.md, from the rig or the simulator), play the six commanded pressures into the
plant model, possibly with effects, and compare the simulated angles with the logged ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from controller.model.facts import MUSCLE_NAMES
from controller.model.params import OrthosisParams, ParameterError, params_from_dict, params_hash
from controller.runtime.files import load_params
from controller.runtime.logs import SessionLog
from controller.sim.effects import Effect, EffectError, check_repeats, parse_effects
from controller.sim.plant import BatchPlant, BatchResult, PlantModel


class ReplayError(ValueError):
    """A log that cannot be replayed as asked; the message names the file and the reason."""


# Logged commands beyond the regulators' range by more than this are not what any regulator
# was sent (a log in other units, or damaged): refused, not played into the plant.
PRESSURE_TOLERANCE_MPA = 0.005
# Logged angles beyond the hard end stops by more than this cannot have been measured on the
# orthosis (degrees in a radian column, another convention).
ANGLE_TOLERANCE_RAD = 0.1
# Rows are one control period apart; a step further from the median than this is a gap.
SPACING_TOLERANCE = 0.01


@dataclass
class ReplaySetup:
    """What a replay runs on, and where each part came from (said to the user)."""

    params: OrthosisParams
    effects: tuple[Effect, ...]
    model_source: str
    effects_source: str


def replay_setup(log: SessionLog, params_file: str | None = None, use_params: bool = False,
                 extra_effects: Sequence[str] = ()) -> ReplaySetup:
    """The parameters and effects a log was run with (its meta.json), plus the user's.

    Rules: the parameters recorded in meta.json are used; ``params_file`` must agree with them
    (same values) unless ``use_params`` says to replay on it instead; without a recorded model,
    ``params_file`` or the built-in defaults. The recorded effects (a simulated rig's) always
    apply; ``extra_effects`` are added to them, and a cause set twice on one target is refused
    (sim.effects.check_repeats).
    """
    meta_path = log.path.with_name("meta.json")
    meta = log.meta
    if meta is not None and not isinstance(meta, dict):
        raise ReplayError(f"session meta {meta_path} is not a JSON object")
    recorded = None
    model = meta.get("model") if meta else None
    if isinstance(model, dict) and model.get("parameters") is not None:
        try:
            recorded = params_from_dict(model["parameters"], f"{meta_path} (model.parameters)")
        except ParameterError as error:
            raise ReplayError(str(error)) from None
    given = load_params(params_file) if params_file is not None else None
    if recorded is not None and given is not None and not use_params and params_hash(recorded) != params_hash(given):
        raise ReplayError(
            f"{log.path} was run with other parameters than {params_file} ({meta_path} records "
            f"'{recorded.name}', hash {params_hash(recorded)}; the file has hash {params_hash(given)}): leave out "
            f"--params to replay on what the log ran, or add --use-params to replay on the file"
        )
    if given is not None and (recorded is None or use_params):
        params, source = given, f"{params_file} (given)"
    elif recorded is not None:
        params, source = recorded, f"'{recorded.name}', recorded in {meta_path}"
    else:
        params = load_params(None)
        source = "built-in defaults (the log has no meta.json)" if meta is None else \
            f"built-in defaults ({meta_path} records no parameters)"
    recorded_effects: tuple[Effect, ...] = ()
    effects_source = "none recorded"
    if meta and meta.get("effects"):
        specs = meta["effects"]
        if not isinstance(specs, list) or not all(isinstance(e, str) for e in specs):
            raise ReplayError(f"session meta {meta_path}: effects must be a list of cause[:where]=value texts")
        try:
            recorded_effects = parse_effects(specs)
        except EffectError as error:
            raise ReplayError(f"session meta {meta_path}: {error}") from None
        effects_source = f"{len(recorded_effects)} recorded in meta.json"
    try:
        added = parse_effects(list(extra_effects))
        check_repeats(recorded_effects + added)
    except EffectError as error:
        raise ReplayError(f"--effects: {error} (the recorded rig's effects apply already)") from None
    if added:
        effects_source += f", {len(added)} added"
    return ReplaySetup(params, recorded_effects + added, source, effects_source)


def check_replayable(log: SessionLog, params: OrthosisParams) -> float:
    """Refuse a log the plant cannot be driven by; return its control period [s].

    At least two rows, one per control period (no gaps), commands within the regulators' range
    and angles on the orthosis (within its end stops).
    """
    name = log.path
    n = len(log)
    if n < 2:
        raise ReplayError(f"session log {name} has {n} row; a replay needs at least 2 (one control period)")
    t = log.time_s
    dt = np.diff(t)
    period = float(np.median(dt))
    off = np.abs(dt - period) > SPACING_TOLERANCE * period
    if np.any(off):
        i = int(np.argmax(off))
        raise ReplayError(
            f"session log {name}: rows are not one control period ({period * 1000:.4g} ms) apart: "
            f"{dt[i] * 1000:.4g} ms from time_s = {t[i]:.6g} s to {t[i + 1]:.6g} s (lines {i + 2}-{i + 3}); "
            f"a replay needs one row per control period"
        )
    lo, hi = params.pneumatics.pressure_min_mpa, params.pneumatics.pressure_max_mpa
    commands = log.commands_mpa
    bad = (commands < lo - PRESSURE_TOLERANCE_MPA) | (commands > hi + PRESSURE_TOLERANCE_MPA)
    if np.any(bad):
        row, muscle = (int(v) for v in np.argwhere(bad)[0])
        raise ReplayError(
            f"session log {name}: p_cmd_{MUSCLE_NAMES[muscle]}_mpa is {commands[row, muscle]:.4g} MPa at time_s = "
            f"{t[row]:.6g} s (line {row + 2}), outside the regulators' range {lo:g}..{hi:g} MPa"
        )
    for joint, stops in (("hip", params.joints.hip_end_stops_rad), ("knee", params.joints.knee_end_stops_rad)):
        angle = log[f"{joint}_rad"]
        out = (angle < stops[0] - ANGLE_TOLERANCE_RAD) | (angle > stops[1] + ANGLE_TOLERANCE_RAD)
        if np.any(out):
            row = int(np.argmax(out))
            raise ReplayError(
                f"session log {name}: {joint}_rad is {angle[row]:.4g} rad at time_s = {t[row]:.6g} s (line {row + 2}), "
                f"beyond the orthosis's end stops {stops[0]:.3f}..{stops[1]:.3f} rad (radians in the orthosis "
                f"convention of docs/conventions.md?)"
            )
    return period


@dataclass
class ReplayResult:
    simulated: BatchResult  # (B, N) arrays, sensor angles include each variant's offset
    rmse_rad: np.ndarray  # (B, 2): hip, knee RMSE of simulated sensor vs logged measurement
    settle_s: float


def initial_state(log: SessionLog, window: int = 10) -> tuple[float, float, float, float]:
    """Posture and velocity at the first row: a straight-line fit over the first samples
    (the potentiometer noise would make a two-point difference useless)."""
    return initial_state_arrays(log.time_s, np.stack([log["hip_rad"], log["knee_rad"]], axis=1), window)


def initial_state_arrays(time_s: np.ndarray, angles_rad: np.ndarray, window: int = 10) -> tuple[float, float, float, float]:
    """:func:`initial_state` on arrays: ``angles_rad`` (N, 2) measured hip and knee."""
    n = min(window, len(time_s))
    t = time_s[:n]
    out = []
    for j in range(2):
        y = angles_rad[:n, j]
        if n >= 2:
            slope, intercept = np.polyfit(t - t[0], y, 1)
        else:
            slope, intercept = 0.0, float(y[0])
        out.append((float(intercept), float(slope)))
    return out[0][0], out[1][0], out[0][1], out[1][1]


def replay_log(log: SessionLog, params: OrthosisParams, variants: Sequence[Sequence[Effect]] = ((),),
               settle_s: float = 0.0) -> ReplayResult:
    """Simulate every variant (a set of effects each) under the log's commands."""
    period = check_replayable(log, params)
    models = [PlantModel.build(params, effects) for effects in variants]
    plant = BatchPlant(PlantModel.stack(models), period)
    q1, q2, v1, v2 = initial_state(log)
    p0 = log.measured_pressures_mpa
    lo, hi = params.pneumatics.pressure_min_mpa, params.pneumatics.pressure_max_mpa
    first_p = np.clip(p0[0], lo, hi) if p0 is not None and np.all(np.isfinite(p0[0])) else None
    sim = plant.replay(np.clip(log.commands_mpa, lo, hi), q1, q2, v1, v2, pressure_mpa=first_p)
    keep = log.time_s >= log.time_s[0] + settle_s
    e_hip = sim.hip_sensor_rad[:, keep] - log["hip_rad"][keep]
    e_knee = sim.knee_sensor_rad[:, keep] - log["knee_rad"][keep]
    rmse = np.stack([np.sqrt(np.mean(e_hip**2, axis=1)), np.sqrt(np.mean(e_knee**2, axis=1))], axis=1)
    return ReplayResult(sim, rmse, settle_s)
