"""Shared case generation for the diagnosis tests: hidden effects, trajectories, logs."""

from __future__ import annotations

import numpy as np

from controller.analysis.diagnosis import LogData, check_log
from controller.runtime.logs import read_log
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

# Trajectories with a margin to the range of motion (a rig with an effect overshoots the
# reference; the safety layer would stop a session that touches the limits).
TRAJECTORIES = {
    "sine": TrajectorySpec(kind="sine", frequency_hz=0.5, hip_amplitude_rad=0.3, knee_mean_rad=0.5,
                           knee_amplitude_rad=0.3),
    "square": TrajectorySpec(kind="square", frequency_hz=0.5, hip_amplitude_rad=0.3, knee_mean_rad=0.5,
                             knee_amplitude_rad=0.3),
    "walk": TrajectorySpec(kind="recorded", period_s=2.0),
}

# Realistic magnitudes: large enough to matter on the rig (a residual well above the 2 mrad
# sensor noise), small enough for the paper's open-loop controller to stay in the range of motion.
CAUSES = {
    "pneumatic_lag": (("all",), (0.09, 0.2)),
    "pneumatic_delay": (("all",), (0.025, 0.07)),
    "hysteresis": (("all",), (8.0, 20.0)),
    "coulomb_friction": (("hip", "knee"), (0.5, 1.5)),
    "viscous_friction": (("hip", "knee"), (1.0, 2.5)),
    "extra_mass": (("thigh", "shank"), (0.4, 1.0)),
    "passive_stiffness": (("hip", "knee"), (0.8, 2.0)),
    "sensor_offset": (("hip", "knee"), (0.02, 0.06)),
    "muscle_weakness": (("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor"), (0.78, 0.9)),
    "supply_limit": (("all",), (0.75, 0.9)),  # as a fraction of the largest command of the run
}


def draw(cause: str, seed: int) -> tuple[str, str, float]:
    """(where, trajectory name, value) for a cause, from a seeded generator."""
    rng = np.random.default_rng(seed)
    wheres, (lo, hi) = CAUSES[cause]
    where = wheres[int(rng.integers(len(wheres)))]
    traj = list(TRAJECTORIES)[int(rng.integers(len(TRAJECTORIES)))]
    value = float(rng.uniform(lo, hi))
    if cause == "sensor_offset" and where == "hip" and rng.random() < 0.5:
        value = -value
    return where, traj, value


def max_command_mpa(traj: str) -> float:
    """The largest pressure the paper's controller commands on a trajectory (nominal rig)."""
    from controller.control.controllers import make_controller
    from controller.interface.device import Measurement
    from controller.model.orthosis import OrthosisModel

    t = TRAJECTORIES[traj].build()
    ctrl = make_controller("paper", OrthosisModel.from_params(), t)
    top = 0.0
    for x in np.arange(0.0, 4.0, 0.01):
        r = t.sample(float(x))
        top = max(top, max(ctrl.compute(r, Measurement(float(x), r.hip_rad, r.knee_rad)).pressure_mpa))
    return top


def spec(cause: str, where: str, value: float) -> str:
    return f"{cause}={value!r}" if where == "all" else f"{cause}:{where}={value!r}"


def session_log(tmp_path, traj: str, effects: list[str], seed: int, duration_s: float = 16.0,
                name: str = "run", **config) -> LogData:
    result = run_session(SessionConfig(trajectory=TRAJECTORIES[traj], duration_s=duration_s, effects=effects,
                                       seed=seed, name=name, **config), tmp_path)
    assert result.loop.ended == "completed", result.loop.reason
    return log_data(read_log(result.folder))


def log_data(log) -> LogData:
    return check_log(log.time_s, np.stack([log["hip_rad"], log["knee_rad"]], 1),
                     np.stack([log["hip_ref_rad"], log["knee_ref_rad"]], 1), log.commands_mpa,
                     log.measured_pressures_mpa)


def held_out_gain(diag) -> float:
    nom = np.hypot(*diag.rmse_nominal_rad.values())
    ext = np.hypot(*diag.rmse_extended_rad.values())
    return 1.0 - ext / nom


def estimate(finding) -> float:
    return float(next(iter(finding.estimate.values())))
