"""A session from a validated request: trajectory, controller, device, loop, log, metrics.

:class:`SessionConfig` is everything needed to run one session, as data (pydantic): the CLI builds
it from flags, the dashboard will build it from a browser form, and it pickles, so a paced
session can run in its own process. :func:`run_session` runs it on the simulator, as fast as
possible (batch) or paced in real time, and writes ``<out>/<session_id>/log.csv`` and
``meta.json`` (docs/formats.md).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from controller import __version__
from controller.control.controllers import Controller, make_controller
from controller.model.facts import CONTROLLER_NAMES, DEFAULT_FREQUENCY_HZ, PAPER_SINE_RAD
from controller.interface.device import Measurement
from controller.devices.simulated import SimulatedDevice
from controller.interface.device import Device
from controller.sim.effects import Effect, EffectError, parse_effects
from controller.control.feasibility import FeasibilityReport, check_trajectory, scale_to_fit
from controller.runtime.logs import LogError, LogWriter, write_meta
from controller.runtime.loop import ControlLoop, FastPacer, LoopResult, LoopSample, RealTimePacer, StopSignal
from controller.control.metrics import DEFAULT_SETTLE_S, TrackingMetrics, time_to_reach_s, tracking_metrics
from controller.model.orthosis import OrthosisModel
from controller.model.params import OrthosisParams, params_hash
from controller.runtime.files import load_params, recorded_trajectory_from_file
from controller.control.safety import SafetyLayer
from controller.control.trajectories import SineTrajectory, SquareTrajectory, Trajectory, TrajectoryError


class SessionError(ValueError):
    """A session that cannot start; the message says why (one line)."""


class SessionRecordError(RuntimeError):
    """A session that ran but whose record could not be completed (a full disk); one line."""


def _close_log(log: LogWriter) -> str | None:
    """Close the log; a failure (a full disk) is returned as a reason, not raised, so that
    meta.json can still say how the session ended."""
    try:
        log.close()
    except (OSError, LogError) as error:
        return f"writing {log.path} failed: {getattr(error, 'strerror', None) or error}"
    return None


class TrajectorySpec(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["sine", "square", "recorded"] = "sine"
    frequency_hz: float | None = Field(default=None, description="sine and square")
    hip_mean_rad: float = PAPER_SINE_RAD["hip_mean_rad"]
    hip_amplitude_rad: float = PAPER_SINE_RAD["hip_amplitude_rad"]
    knee_mean_rad: float = PAPER_SINE_RAD["knee_mean_rad"]
    knee_amplitude_rad: float = PAPER_SINE_RAD["knee_amplitude_rad"]
    transition_s: float = 0.5
    file: str | None = Field(default=None, description="recorded: a motion-lab CSV; None = the shipped walk")
    period_s: float | None = Field(default=None, description="recorded: cycle period of the replay")

    def build(self) -> Trajectory:
        from controller.control.recorded import RecordedTrajectory

        if self.kind in ("sine", "square"):
            if self.frequency_hz is None:
                raise TrajectoryError(f"a {self.kind} trajectory needs a frequency (frequency_hz)")
            if not (math.isfinite(self.frequency_hz) and self.frequency_hz > 0):
                raise TrajectoryError(f"frequency must be a positive number of Hz, got {self.frequency_hz}")
            common = dict(frequency_hz=self.frequency_hz, hip_mean_rad=self.hip_mean_rad,
                          hip_amplitude_rad=self.hip_amplitude_rad, knee_mean_rad=self.knee_mean_rad,
                          knee_amplitude_rad=self.knee_amplitude_rad)
            if self.kind == "sine":
                return SineTrajectory(**common)
            return SquareTrajectory(**common, transition_s=self.transition_s)
        if self.period_s is not None and not (math.isfinite(self.period_s) and self.period_s > 0):
            raise TrajectoryError(f"period must be a positive number of seconds, got {self.period_s}")
        if self.file is None:
            return RecordedTrajectory.default(period_s=self.period_s)
        return recorded_trajectory_from_file(self.file, period_s=self.period_s)


class SessionConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    trajectory: TrajectorySpec = TrajectorySpec(frequency_hz=DEFAULT_FREQUENCY_HZ)
    controller: Literal[CONTROLLER_NAMES] = "paper"
    lag_compensation: bool = False
    base_force_n: float | None = Field(default=None, ge=0.0, le=1000.0)
    rate_hz: float | None = Field(default=None, ge=10.0, le=5000.0)
    duration_s: float = Field(default=20.0, gt=0.0, le=24 * 3600.0)
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    effects: list[str] = Field(default_factory=list, description="cause[:where]=value, as on the command line")
    params_file: str | None = None
    scale_to_fit: bool = False
    settle_s: float = Field(default=DEFAULT_SETTLE_S, ge=0.0)
    name: str | None = Field(default=None, max_length=100, description="session folder name; default: time and kind")

    @field_validator("effects")
    @classmethod
    def _effects_parse(cls, value: list[str]) -> list[str]:
        try:
            parse_effects(value)
        except EffectError as error:
            raise ValueError(str(error)) from None
        return value

    @model_validator(mode="after")
    def _name_safe(self) -> "SessionConfig":
        if self.name is not None and (not self.name or "/" in self.name or self.name.startswith(".")):
            raise ValueError(f"session name '{self.name}' must be a plain folder name")
        return self


@dataclass
class Prepared:
    """Everything built and checked before the loop starts."""

    config: SessionConfig
    params: OrthosisParams
    model: OrthosisModel
    trajectory: Trajectory
    controller: Controller
    effects: tuple[Effect, ...]
    rate_hz: float
    feasibility: FeasibilityReport


def prepare(config: SessionConfig, params: OrthosisParams | None = None) -> Prepared:
    """Build and check a session; raises SessionError with one line on anything wrong."""
    try:
        if params is None:
            params = load_params(config.params_file)
        model = OrthosisModel.from_params(params)
        trajectory = config.trajectory.build()
        effects = parse_effects(config.effects)
    except (TrajectoryError, EffectError, ValueError) as error:
        raise SessionError(str(error)) from None
    rate = config.rate_hz or params.control.rate_hz

    def controller_for(traj: Trajectory) -> Controller:
        return make_controller(config.controller, model, traj, config.base_force_n, config.lag_compensation, rate)

    try:
        if config.scale_to_fit:
            # Each candidate gets its own controller: lag compensation looks ahead along the very
            # reference it runs.
            trajectory, report = scale_to_fit(trajectory, model, config.duration_s, rate, seed=config.seed,
                                              controller_for=controller_for)
        else:
            report = check_trajectory(trajectory, model, config.duration_s, rate, controller_for(trajectory),
                                      config.seed)
    except (TrajectoryError, ValueError) as error:
        raise SessionError(str(error)) from None
    if not report.ok:
        first, terms = report.problems[0], ""
        if first.joint in ("hip", "knee") and hasattr(trajectory, "in_file_terms"):  # a recorded walk: its units
            terms = f" [{trajectory.in_file_terms(first.joint, first.time_s, params.joints.rom_rad[first.joint == 'knee'])}]"
        raise SessionError(f"trajectory refused: {report.first_message()}{terms} (ask to scale it to fit, or change it)")
    return Prepared(config, params, model, trajectory, controller_for(trajectory), effects, rate, report)


@dataclass
class SessionResult:
    session_id: str
    folder: Path
    loop: LoopResult
    metrics: TrackingMetrics | None
    extra_metrics: dict
    meta: dict
    # In-memory copy of what was logged (the metrics are computed from it).
    arrays: dict


def _session_id(config: SessionConfig, start: _dt.datetime) -> str:
    if config.name:
        return config.name
    tag = f"{config.trajectory.kind}-{config.controller}{'-lag' if config.lag_compensation else ''}"
    return f"{start:%Y%m%dT%H%M%S}Z-{tag}-{secrets.token_hex(2)}"


class _Recorder:
    """Keeps what the metrics need, as the loop goes (lists of floats: cheap appends)."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def __call__(self, s: LoopSample) -> None:
        self.rows.append((s.time_s, s.ref.hip_rad, s.ref.knee_rad, s.meas.hip_rad, s.meas.knee_rad,
                          s.saturation_mask))

    def arrays(self) -> dict:
        a = np.asarray(self.rows, dtype=float).reshape(-1, 6)
        keys = ("time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad", "saturation_mask")
        return {k: a[:, i] for i, k in enumerate(keys)}


def run_session(
    config: SessionConfig,
    out_dir: str | Path,
    paced: bool = False,
    stop: StopSignal | None = None,
    observer: Callable[[LoopSample], None] | None = None,
    params: OrthosisParams | None = None,
    device: Device | None = None,
    overwrite: bool = False,
) -> SessionResult:
    """Prepare, run and log one session on the simulator (or a given device).

    A session folder that already holds a log is refused unless ``overwrite``: nothing is lost.
    """
    prep = prepare(config, params)
    rate, traj, controller = prep.rate_hz, prep.trajectory, prep.controller
    period = 1.0 / rate
    if device is None:
        # Start at the reference's first state, regulators settled at the first command.
        r0 = traj.sample(0.0)
        first = controller.settled_pressure_mpa(r0, Measurement(0.0, r0.hip_rad, r0.knee_rad))
        safe0 = SafetyLayer(prep.params).filter(0.0, (r0.hip_rad, r0.knee_rad), first)
        device = SimulatedDevice(prep.params, period, prep.effects, config.seed,
                                 initial_state=(r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s),
                                 initial_pressure_mpa=safe0.pressure_mpa)
        controller.reset()
    start = _dt.datetime.now(_dt.timezone.utc)
    session_id = _session_id(config, start)
    folder = Path(out_dir) / session_id
    if (folder / "log.csv").exists() and not overwrite:
        raise SessionError(f"session folder {folder} already holds a log; choose another name")
    folder.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": "airgait-session/1",
        "session_id": session_id,
        "software": {"name": "airgait", "version": __version__},
        "start_time": start.isoformat(),
        "end_time": None,
        "ended": "running",
        "reason": None,
        "trajectory": traj.describe(),
        "controller": controller.describe(),
        "device": device.describe(),
        "rate_hz": rate,
        "duration_s": config.duration_s,
        "seed": config.seed,
        "effects": [e.spec() for e in prep.effects],
        "model": {
            "file": config.params_file or "built-in defaults",
            "hash": params_hash(prep.params),
            "parameters": prep.params.model_dump(mode="json"),
        },
        "request": config.model_dump(mode="json"),
        "feasibility": {"worst_capacity_margin": prep.feasibility.worst_capacity_margin},
    }
    write_meta(folder / "meta.json", meta)
    log = LogWriter(folder / "log.csv", threaded=paced)
    recorder = _Recorder()

    def observe(sample: LoopSample) -> None:
        recorder(sample)
        if observer is not None:
            observer(sample)

    pacer = RealTimePacer(period) if paced else FastPacer()
    loop = ControlLoop(device, controller, traj, SafetyLayer(prep.params), rate, config.duration_s,
                       pacer=pacer, log=log, observer=observe, stop=stop)
    device.open()
    try:
        result = loop.run()
    finally:
        device.close()
        log_failure = _close_log(log)
    if log_failure:  # a full disk: the run failed; meta.json says so (and why it stopped before)
        before = f"; the run itself ended {result.ended}" + (f": {result.reason}" if result.reason else "")
        result = dataclasses.replace(result, ended="failed", reason=log_failure + before)
    arrays = recorder.arrays()
    metrics = None
    extra: dict = {}
    if len(arrays["time_s"]) >= 4:
        metrics = tracking_metrics(arrays["time_s"], arrays["hip_ref_rad"], arrays["knee_ref_rad"],
                                   arrays["hip_rad"], arrays["knee_rad"], prep.params.links,
                                   arrays["saturation_mask"], settle_s=config.settle_s,
                                   max_lag_s=0.5 * traj.period_s,
                                   period_samples=int(round(traj.period_s * rate)))
        if isinstance(traj, SquareTrajectory):
            starts = traj.transition_times_s(float(arrays["time_s"][-1]))
            starts = starts[starts >= config.settle_s]
            hold = 0.5 * traj.period_s - traj.transition_s
            reach = {j: time_to_reach_s(arrays["time_s"], arrays[f"{j}_ref_rad"], arrays[f"{j}_rad"], starts,
                                        traj.transition_s, hold) for j in ("hip", "knee")}
            values = [v for j in reach for v in reach[j] if not math.isnan(v)]
            extra["time_to_reach_s"] = {
                "mean": float(np.mean(values)) if values else math.nan,
                "hip": reach["hip"],
                "knee": reach["knee"],
                "unreached": sum(1 for j in reach for v in reach[j] if math.isnan(v)),
            }
    meta.update(
        end_time=_dt.datetime.now(_dt.timezone.utc).isoformat(),
        ended=result.ended,
        reason=result.reason,
        periods=result.periods,
        session_time_s=result.duration_s,
        pacer=result.pacer,
        safety_clips=result.safety_clips,
        metrics=metrics.as_dict() if metrics else None,
        **({"extra_metrics": extra} if extra else {}),
    )
    try:
        write_meta(folder / "meta.json", meta)
    except OSError as error:
        raise SessionRecordError(
            f"the session ended {result.ended}" + (f" ({result.reason})" if result.reason else "")
            + f", but {folder / 'meta.json'} could not be updated ({error.strerror or error}): it still says running"
        ) from None
    return SessionResult(session_id, folder, result, metrics, extra, meta, arrays)
