"""Replay a session log's commands open loop on the simulator, for many rig variants at once.

This is what the diagnosis builds on: given measured data (any log in the layout of
docs/formats.md, from the rig or the simulator), play the six commanded pressures into the
plant model, possibly with effects, and compare the simulated angles with the logged ones.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from controller.sim.effects import Effect
from controller.runtime.logs import SessionLog
from controller.model.params import OrthosisParams
from controller.sim.plant import BatchPlant, BatchResult, PlantModel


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
    if len(log) < 2:
        raise ValueError(f"{log.path}: a replay needs at least two rows")
    dt = np.diff(log.time_s)
    period = float(np.median(dt))
    if np.max(np.abs(dt - period)) > 0.01 * period:
        raise ValueError(f"{log.path}: rows are not evenly spaced in time (control period {period:.6f} s)")
    models = [PlantModel.build(params, effects) for effects in variants]
    plant = BatchPlant(PlantModel.stack(models), period)
    q1, q2, v1, v2 = initial_state(log)
    p0 = log.measured_pressures_mpa
    first_p = p0[0] if p0 is not None and np.all(np.isfinite(p0[0])) else None
    sim = plant.replay(log.commands_mpa, q1, q2, v1, v2, pressure_mpa=first_p)
    keep = log.time_s >= log.time_s[0] + settle_s
    e_hip = sim.hip_sensor_rad[:, keep] - log["hip_rad"][keep]
    e_knee = sim.knee_sensor_rad[:, keep] - log["knee_rad"][keep]
    rmse = np.stack([np.sqrt(np.mean(e_hip**2, axis=1)), np.sqrt(np.mean(e_knee**2, axis=1))], axis=1)
    return ReplayResult(sim, rmse, settle_s)
