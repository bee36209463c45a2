"""A session from a validated request: trajectory, controller, device, phases, loop, log, metrics.

:class:`SessionConfig` is everything needed to run one session, as data (pydantic): the CLI builds
it from flags, the session server from a request body, and it pickles, so a real-time session can
run in its own process. :func:`run_session` runs it on a device (built by
controller.devices.make_device or :func:`session_device`; default: the command line's batch
simulator started at the reference) and writes ``<out>/<session_id>/log.csv`` and ``meta.json``
(docs/formats.md, docs/runtime.md). Metrics are computed as the run goes: memory does not grow
with the session's length.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from controller import __version__
from controller.control.controllers import Controller, make_controller
from controller.model.facts import CONTROLLER_NAMES, DEFAULT_FREQUENCY_HZ, HANGING_POSTURE_RAD, PAPER_SINE_RAD
from controller.devices import DEVICE_KINDS, make_device
from controller.interface.device import Device, DeviceError, DeviceFault, Measurement
from controller.sim.effects import Effect, EffectError, parse_effects
from controller.control.feasibility import FeasibilityReport, check_trajectory, scale_to_fit
from controller.runtime.logs import LogError, LogWriter, write_meta
from controller.runtime.loop import (ControlLoop, LoopResult, LoopSample, Preload, StopSignal, Supervision,
                                    realtime_scheduling)
from controller.runtime.meta import SessionMeta
from controller.runtime.phases import (
    DEFAULT_APPROACH_MIN_S, DEFAULT_APPROACH_SPEED_RAD_S, DEFAULT_PRELOAD_S, MAX_RETREAT_S, SessionReference,
    plan_approach,
)
from controller.control.metrics import DEFAULT_SETTLE_S, StreamingMetrics, StreamingTimeToReach, TrackingMetrics
from controller.model.orthosis import OrthosisModel
from controller.model.params import OrthosisParams, params_hash
from controller.runtime.files import load_params, recorded_trajectory_from_file
from controller.control.safety import SafetyLayer
from controller.control.trajectories import SineTrajectory, SquareTrajectory, Trajectory, TrajectoryError


# Before a rig's session (vented, nothing commanded): the leg rests when each joint has moved at
# most REST_SPREAD_RAD over the last REST_WINDOW_S (the defaults; a rig's device file has its
# own, [supervision]). The window is half the hanging leg's swing period (about 1.5 s for the
# model), so that a swing is not taken for rest at its turning point; what may remain swings
# then by at most ~0.015 rad, half the range-of-motion tolerance.
DEFAULT_REST_WAIT_S = 20.0  # the model's lightly damped leg, released 0.3 rad away, rests after 9-11 s
REST_WINDOW_S = 0.75
REST_SPREAD_RAD = 0.02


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
    duration_s: float = Field(default=20.0, gt=0.0, le=24 * 3600.0, description="of the run phase")
    seed: int = Field(default=0, ge=0, le=2**32 - 1)
    effects: list[str] = Field(default_factory=list, description="cause[:where]=value, as on the command line")
    params_file: str | None = None
    scale_to_fit: bool = False
    settle_s: float = Field(default=DEFAULT_SETTLE_S, ge=0.0)
    name: str | None = Field(default=None, max_length=100, description="session folder name; default: time and kind")
    device: Literal[DEVICE_KINDS] = Field(default="simulator", description="the rig the session runs on")
    approach: bool | None = Field(
        default=None, description="approach the trajectory's first state from where the leg is, before the run; "
        "None: when the leg is farther than approach_tolerance_rad from it")
    approach_tolerance_rad: float = Field(default=0.05, gt=0.0, le=0.5)
    approach_min_s: float = Field(default=DEFAULT_APPROACH_MIN_S, ge=1.0, le=60.0)
    approach_speed_rad_s: float = Field(default=DEFAULT_APPROACH_SPEED_RAD_S, gt=0.0, le=3.0)
    rest_wait_s: float = Field(default=DEFAULT_REST_WAIT_S, ge=0.0, le=120.0,
                               description="a rig that starts vented: first wait up to this long for the leg to "
                               "come to rest (it swings for seconds after a vent); 0: start at once")
    preload_s: float = Field(default=DEFAULT_PRELOAD_S, ge=0.0, le=10.0,
                             description="from vented regulators (a rig): ramp the pressures up over this long, "
                             "the leg held at rest, before the approach moves it; 0: no ramp")
    retreat: bool = Field(default=False, description="retreat to rest after the run (a soft stop always does)")
    retreat_s: float = Field(default=MAX_RETREAT_S, gt=0.0, le=MAX_RETREAT_S)
    tracking_error_limit_rad: float | None = Field(default=0.5, gt=0.0, le=3.2,
                                                   description="abort when a joint is farther than this ...")
    tracking_error_limit_s: float = Field(default=0.5, ge=0.0, le=60.0, description="... for longer than this")
    max_measurement_age_s: float | None = Field(default=0.05, gt=0.0, le=10.0,
                                                description="an older measurement is a device fault")
    stuck_sensor_s: float | None = Field(default=0.5, gt=0.0, le=60.0,
                                         description="a reading unchanged this long while its reference moves")
    realtime_priority: int | None = Field(default=None, ge=1, le=99,
                                          description="real-time devices: ask for SCHED_FIFO at this priority")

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
    controller_for: Callable[[Trajectory], Controller]


def prepare(config: SessionConfig, params: OrthosisParams | None = None, nominal_run: bool = True) -> Prepared:
    """Build and check a session; raises SessionError with one line on anything wrong.

    ``nominal_run=False``: skip the nominal dry run (feasibility check 4), for a caller whose own
    session is that run (controller.control.feasibility.check_trajectory says when that holds)."""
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
                                      config.seed, nominal_run=nominal_run)
    except (TrajectoryError, ValueError) as error:
        raise SessionError(str(error)) from None
    if not report.ok:
        first, terms = report.problems[0], ""
        if first.joint in ("hip", "knee") and hasattr(trajectory, "in_file_terms"):  # a recorded walk: its units
            terms = f" [{trajectory.in_file_terms(first.joint, first.time_s, params.joints.rom_rad[first.joint == 'knee'])}]"
        raise SessionError(f"trajectory refused: {report.first_message()}{terms} (ask to scale it to fit, or change it)")
    return Prepared(config, params, model, trajectory, controller_for(trajectory), effects, rate, report, controller_for)


@dataclass
class SessionResult:
    session_id: str
    folder: Path
    loop: LoopResult
    metrics: TrackingMetrics | None
    extra_metrics: dict
    meta: dict  # what meta.json holds
    meta_model: SessionMeta


def _session_id(config: SessionConfig, start: _dt.datetime) -> str:
    if config.name:
        return config.name
    tag = f"{config.trajectory.kind}-{config.controller}{'-lag' if config.lag_compensation else ''}"
    return f"{start:%Y%m%dT%H%M%S}Z-{tag}-{secrets.token_hex(2)}"


def reference_start(prep: Prepared) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    """The command line's start policy for the simulator: the leg at the reference's first state
    (angles and velocities), the regulators settled at the controller's first command (passed by
    the safety layer). Returns (initial_state, initial_pressure_mpa)."""
    r0 = prep.trajectory.sample(0.0)
    first = prep.controller.settled_pressure_mpa(r0, Measurement(0.0, r0.hip_rad, r0.knee_rad))
    safe0 = SafetyLayer(prep.params).filter(0.0, (r0.hip_rad, r0.knee_rad), first)
    prep.controller.reset()
    return (r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s), safe0.pressure_mpa


def rest_start(prep: Prepared) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    """The simulator hanging at rest, its regulators settled at the controller's command for
    holding that posture (the co-contraction). From vented regulators instead (a rig), the
    session first ramps the forces up (the pre-load, :class:`~controller.runtime.loop.Preload`):
    without it the inflation transient pulls the knee 0.033 rad below its 0 rad limit (the paper
    controller), beyond the safety layer's 0.03 rad tolerance. Returns (initial_state,
    initial_pressure_mpa)."""
    from controller.control.trajectories import RefSample

    hip, knee = HANGING_POSTURE_RAD
    rest = RefSample(hip, knee, 0.0, 0.0, 0.0, 0.0)
    held = prep.controller.settled_pressure_mpa(rest, Measurement(0.0, hip, knee))
    safe = SafetyLayer(prep.params).filter(0.0, (hip, knee), held)
    prep.controller.reset()
    return (hip, knee, 0.0, 0.0), safe.pressure_mpa


def session_device(config: SessionConfig, *, realtime: bool = True,
                   start: Literal["rest", "vented", "reference"] = "rest",
                   params: OrthosisParams | None = None, prepared: "Prepared | None" = None) -> Device:
    """The device a session request names, built by the factory (controller.devices.make_device).

    ``start`` (simulator only): ``rest``, hanging at rest, the regulators holding it (the session
    then approaches the trajectory; :func:`rest_start`); ``vented``, hanging at rest with the
    regulators vented; ``reference``, at the reference's first state with the regulators settled
    (the command line's policy). Raises SessionError (one line)
    for a request that cannot be built (an unknown kind, a bad device address). ``prepared``: the
    session already prepared (:func:`prepare`), to build and check it once.
    """
    prep = prepared if prepared is not None else prepare(config, params)
    state = pressure = None
    if start == "reference":
        state, pressure = reference_start(prep)
    elif start == "rest":
        state, pressure = rest_start(prep)
    elif start != "vented":
        raise SessionError(f"start must be 'rest', 'vented' or 'reference', got {start!r}")
    try:
        return make_device(config.device, prep.params, 1.0 / prep.rate_hz, effects=prep.effects, seed=config.seed,
                           realtime=realtime, initial_state=state, initial_pressure_mpa=pressure)
    except DeviceError as error:
        raise SessionError(str(error)) from None


class _Recorder:
    """What the metrics need, taken from the run phase's samples as the loop goes (bounded:
    streaming metrics, no copy of the log)."""

    def __init__(self, prep: Prepared, approach_s: float) -> None:
        traj, rate, config = prep.trajectory, prep.rate_hz, prep.config
        self.approach_s = approach_s
        self.metrics = StreamingMetrics(prep.params.links, 1.0 / rate, max_lag_s=0.5 * traj.period_s,
                                        settle_s=config.settle_s, period_samples=int(round(traj.period_s * rate)))
        self.reach = None
        if isinstance(traj, SquareTrajectory):
            self.reach = StreamingTimeToReach(traj.transition_times_s(config.duration_s), traj.transition_s,
                                              0.5 * traj.period_s - traj.transition_s, 1.0 / rate, config.settle_s)
        self.run_samples = 0

    def __call__(self, s: LoopSample) -> None:
        if s.phase != "run":
            return
        t = s.time_s - self.approach_s if self.approach_s else s.time_s
        self.run_samples += 1
        self.metrics.append(t, s.ref.hip_rad, s.ref.knee_rad, s.meas.hip_rad, s.meas.knee_rad, s.saturation_mask)
        if self.reach is not None:
            self.reach.append(t, s.ref.hip_rad, s.ref.knee_rad, s.meas.hip_rad, s.meas.knee_rad)

    def results(self) -> tuple[TrackingMetrics | None, dict]:
        metrics = self.metrics.result() if self.run_samples >= 4 else None
        extra: dict = {}
        if metrics is not None and self.reach is not None:
            reach = self.reach.finish()
            values = [v for j in reach for v in reach[j] if not math.isnan(v)]
            extra["time_to_reach_s"] = {
                "mean": float(np.mean(values)) if values else math.nan,
                "hip": reach["hip"],
                "knee": reach["knee"],
                "unreached": sum(1 for j in reach for v in reach[j] if math.isnan(v)),
            }
        return metrics, extra


def wait_for_rest(device: Device, period_s: float, max_s: float, stop: StopSignal | None = None,
                  soft_stop: StopSignal | None = None) -> tuple[LoopResult | None, float]:
    """Read a real-time device until the leg rests: each joint within the spread over the last
    window (``device.rest_criterion``, from a rig's device file; else REST_WINDOW_S and
    REST_SPREAD_RAD). Returns (None, seconds waited) when it rests; else (the early end, seconds
    waited): ``stopped`` on a stop, ``aborted`` (``not_at_rest``) when it still moves after
    ``max_s``. Nothing is commanded meanwhile. A device fault propagates."""
    window_s, spread_rad = getattr(device, "rest_criterion", None) or (REST_WINDOW_S, REST_SPREAD_RAD)
    t0 = time.monotonic()
    window: list[tuple[float, float, float]] = []
    while True:
        now = time.monotonic()
        waited = now - t0
        if (stop is not None and stop.is_set()) or (soft_stop is not None and soft_stop.is_set()):
            return LoopResult("stopped", "stopped before the start (waiting for the leg to rest)", 0, 0.0), waited
        m = device.read()
        window.append((now, m.hip_rad, m.knee_rad))
        while window and window[0][0] < now - window_s:
            window.pop(0)
        if window and now - window[0][0] >= window_s - 1.5 * period_s:
            spread = [max(w[j] for w in window) - min(w[j] for w in window) for j in (1, 2)]
            if max(spread) <= spread_rad:
                return None, waited
            if waited >= max_s:
                return LoopResult("aborted", f"the leg did not come to rest within {max_s:g} s (over the last "
                                  f"{window_s:g} s the hip moved {spread[0]:.3f} rad, the knee {spread[1]:.3f} rad; "
                                  f"at rest: within {spread_rad:g} rad); nothing was commanded: start again when it "
                                  "hangs still", 0, 0.0, fault="not_at_rest"), waited
        time.sleep(period_s)


def run_session(
    config: SessionConfig,
    out_dir: str | Path,
    stop: StopSignal | None = None,
    soft_stop: StopSignal | None = None,
    observer: Callable[[LoopSample], None] | None = None,
    device: Device | None = None,
    params: OrthosisParams | None = None,
    overwrite: bool = False,
    prepared: Prepared | None = None,
    adjust=None,
) -> SessionResult:
    """Prepare, run and log one session; returns when it has ended (vented) and its files are
    written: ``<out_dir>/<session_id>/log.csv`` and ``meta.json``.

    ``device``: the rig (controller.devices.make_device, or :func:`session_device`); its kind
    must be the one the request names. None: the command line's simulator, batch, started at
    the reference's first state. The loop paces itself to the wall clock when the device is a
    real-time one. ``stop``: vent at once; ``soft_stop``: retreat to rest, then vent (anything
    with ``is_set()``). ``observer(sample)``: every sample (with its phase), must not block.
    A session folder that already holds a log is refused unless ``overwrite``: nothing is lost.
    ``prepared``: this config already prepared (:func:`prepare`: built and checked), not redone.
    ``adjust``: live adjustments (controller/runtime/adjust.py: a LoopAdjuster or ScriptedAdjuster):
    the run phase's reference becomes an AdjustableTrajectory, the controller's base force and
    guidance follow it, and meta.json gets ``adjustments`` (docs/runtime.md).
    """
    prep = prepared if prepared is not None else prepare(config, params)
    rate, traj = prep.rate_hz, prep.trajectory
    period = 1.0 / rate
    at_reference = device is None
    if device is None and config.device != "simulator":
        raise SessionError(f"a session on device '{config.device}' needs the device: pass device= "
                           f"(controller.devices.make_device('{config.device}', ..., address=...), or session_device)")
    if device is None:
        state, pressure = reference_start(prep)
        device = make_device("simulator", prep.params, period, effects=prep.effects, seed=config.seed,
                             initial_state=state, initial_pressure_mpa=pressure)
    elif getattr(device, "kind", None) != config.device:
        raise SessionError(f"the session asks for device '{config.device}' but was given a '{device.kind}' device")
    start = _dt.datetime.now(_dt.timezone.utc)
    session_id = _session_id(config, start)
    folder = Path(out_dir) / session_id
    if (folder / "log.csv").exists() and not overwrite:
        raise SessionError(f"session folder {folder} already holds a log; choose another name")
    folder.mkdir(parents=True, exist_ok=True)

    device.open()
    approach = None
    early: LoopResult | None = None
    rest_wait = 0.0
    if getattr(device, "realtime", False) and getattr(device, "starts_vented", False) and config.rest_wait_s > 0.0:
        # Nothing is commanded yet (the regulators are vented): the leg may still swing from a
        # stop just before; the pre-load and the approach start from a leg at rest.
        try:
            early, rest_wait = wait_for_rest(device, period, config.rest_wait_s, stop, soft_stop)
        except DeviceFault as error:
            early = LoopResult("aborted", error.reason, 0, 0.0, fault=error.kind)
    # From vented regulators (a rig) the pressures ramp up first, the leg held where it is: an
    # approach is then always planned, its hold being the pre-load (ControlLoop preload_s).
    preload_s = config.preload_s if getattr(device, "starts_vented", False) else 0.0
    if early is None and (preload_s > 0.0 or (config.approach is not False and not at_reference)):
        try:
            m0 = device.read()
            r0 = traj.sample(0.0)
            far = max(abs(m0.hip_rad - r0.hip_rad), abs(m0.knee_rad - r0.knee_rad)) > config.approach_tolerance_rad
            if config.approach or far or preload_s > 0.0:
                approach = plan_approach((m0.hip_rad, m0.knee_rad), r0, period, config.approach_min_s,
                                         config.approach_speed_rad_s, prep.params.joints.rom_rad,
                                         prep.params.safety.rom_tolerance_rad)
                if preload_s > 0.0:
                    preload_s = round(preload_s * rate) / rate  # whole periods
                    approach = approach.held(preload_s)
        except DeviceFault as error:
            early = LoopResult("aborted", error.reason, 0, 0.0, fault=error.kind)
        except TrajectoryError as error:
            device.vent()
            device.close()
            raise SessionError(str(error)) from None
    adjustable = None
    if adjust is not None:
        from controller.control.adjust import AdjustableTrajectory, AdjustedController, guidance_of

        adjustable = AdjustableTrajectory(traj, prep.controller.base_force_n, guidance_of(prep.controller) is not None)
    reference = SessionReference(adjustable or traj, approach)
    controller = prep.controller_for(reference) if approach is not None or config.lag_compensation else prep.controller
    if adjustable is not None:
        controller = AdjustedController(controller, adjustable, shift_s=-reference.approach_s)
        adjust.bind(adjustable, reference, config.duration_s)
    meta = SessionMeta(
        session_id=session_id,
        software={"name": "airgait", "version": __version__},
        start_time=start.isoformat(),
        end_time=None,
        ended="running",
        reason=None,
        trajectory=traj.describe(),
        controller=controller.describe(),
        device=device.describe(),
        rate_hz=rate,
        duration_s=config.duration_s,
        seed=config.seed,
        effects=[e.spec() for e in prep.effects],
        model={
            "file": config.params_file or "built-in defaults",
            "hash": params_hash(prep.params),
            "parameters": prep.params.model_dump(mode="json"),
        },
        request=config.model_dump(mode="json"),
        feasibility={"worst_capacity_margin": prep.feasibility.worst_capacity_margin},
        plan={"rest_wait_s": round(rest_wait, 3), "approach_s": reference.approach_s, "preload_s": preload_s,
              "retreat": config.retreat, "retreat_s": config.retreat_s},
        **({"adjustments": adjustable.summary(reference.approach_s)} if adjustable is not None else {}),
    )
    write_meta(folder / "meta.json", meta.to_json_dict())
    log = LogWriter(folder / "log.csv", threaded=bool(getattr(device, "realtime", False)), phase=True)
    recorder = _Recorder(prep, reference.approach_s)

    def observe(sample: LoopSample) -> None:
        recorder(sample)
        if observer is not None:
            observer(sample)

    supervision = Supervision(max_measurement_age_s=config.max_measurement_age_s,
                              tracking_error_rad=config.tracking_error_limit_rad,
                              tracking_error_s=config.tracking_error_limit_s, stuck_s=config.stuck_sensor_s)
    loop = ControlLoop(device, controller, reference, SafetyLayer(prep.params), rate, config.duration_s,
                       log=log, observer=observe, stop=stop, soft_stop=soft_stop, retreat=config.retreat,
                       retreat_s=config.retreat_s, supervision=supervision, rom_rad=prep.params.joints.rom_rad,
                       preload=Preload.from_params(preload_s, prep.params) if preload_s > 0.0 else None,
                       adjust=adjust)
    realtime = bool(getattr(device, "realtime", False))
    scheduling, restore = realtime_scheduling(config.realtime_priority if realtime else None)
    try:
        if early is None:
            result = loop.run()
        else:
            device.vent()
            result = early
    finally:
        restore()
        device.close()
        log_failure = _close_log(log)
    if log_failure:  # a full disk: the run failed; meta.json says so (and why it stopped before)
        before = f"; the run itself ended {result.ended}" + (f": {result.reason}" if result.reason else "")
        result = dataclasses.replace(result, ended="failed", reason=log_failure + before)
    metrics, extra = recorder.results()
    adjusted = {}
    if adjustable is not None:
        adjusted["adjustments"] = adjustable.summary(reference.approach_s, until_s=result.duration_s)
        if adjusted["adjustments"]["count"] and "time_to_reach_s" in extra and any(
                "period_s" in c["fields"] for c in adjusted["adjustments"]["changes"]):
            # Its transitions were timed at the set speed: they moved with the speed.
            extra.pop("time_to_reach_s")
    updates = dict(
        **adjusted,
        end_time=_dt.datetime.now(_dt.timezone.utc).isoformat(),
        ended=result.ended,
        reason=result.reason,
        fault=result.fault,
        periods=result.periods,
        session_time_s=result.duration_s,
        pacer=result.pacer,
        safety_clips=result.safety_clips,
        phases=result.phases,
        gc=result.gc,
        scheduling=scheduling,
        metrics=metrics.as_dict() if metrics else None,
        device=device.describe(),  # at the end: what the link did (round trips, loss) for a rig
        **({"extra_metrics": extra} if extra else {}),
    )
    meta = SessionMeta.model_validate({**meta.model_dump(exclude_unset=True), **updates})
    meta_dict = meta.to_json_dict()
    try:
        write_meta(folder / "meta.json", meta_dict)
    except OSError as error:
        raise SessionRecordError(
            f"the session ended {result.ended}" + (f" ({result.reason})" if result.reason else "")
            + f", but {folder / 'meta.json'} could not be updated ({error.strerror or error}): it still says running"
        ) from None
    return SessionResult(session_id, folder, result, metrics, extra, meta_dict, meta)
