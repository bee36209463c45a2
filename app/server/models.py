"""The server's request and response models (pydantic; they make the OpenAPI schema)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, model_validator

from controller.model.facts import (CONTROLLER_NAMES, DEFAULT_FREQUENCY_HZ, MAX_CYCLE_PERIOD_S, MAX_FREQUENCY_HZ,
                                    MIN_CYCLE_PERIOD_S, MIN_FREQUENCY_HZ, MIN_TRANSITION_S, PAPER_SINE_RAD)

from .store import ID_PATTERN

MAX_DURATION_S = 4 * 3600.0  # a long therapy session
STATUSES = ("pending", "approaching", "running", "retreating", "completed", "stopped", "aborted", "interrupted")
Status = Literal[STATUSES]

# Request bodies are as strict as the parameter files: unknown fields refused, no NaN or infinity,
# and no silent coercion (strict mode: a JSON boolean is not a number, a string is not a number,
# a number is not a string; an integer is still a valid float).
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
# A [low, high] pair (a list in the schema: OpenAPI 3.1 has no tuple form FastAPI writes correctly).
Pair = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=2)]


class TrajectoryRequest(BaseModel):
    model_config = _STRICT

    kind: Literal["sine", "square", "recorded"] = "sine"
    frequency_hz: float | None = Field(default=None, ge=MIN_FREQUENCY_HZ, le=MAX_FREQUENCY_HZ,
                                       description=f"sine and square; default {DEFAULT_FREQUENCY_HZ} Hz")
    hip_mean_rad: float = Field(default=PAPER_SINE_RAD["hip_mean_rad"], ge=0.0, le=math.pi)
    hip_amplitude_rad: float = Field(default=PAPER_SINE_RAD["hip_amplitude_rad"], ge=0.0, le=math.pi)
    knee_mean_rad: float = Field(default=PAPER_SINE_RAD["knee_mean_rad"], ge=-math.pi, le=math.pi)
    knee_amplitude_rad: float = Field(default=PAPER_SINE_RAD["knee_amplitude_rad"], ge=0.0, le=math.pi)
    transition_s: float = Field(default=0.5, ge=MIN_TRANSITION_S, le=10.0, description="square: transition time")
    recording_id: str | None = Field(default=None, pattern=ID_PATTERN,
                                     description="recorded: an uploaded recording (GET /api/recordings); "
                                                 "none = the shipped walk")
    period_s: float | None = Field(default=None, ge=MIN_CYCLE_PERIOD_S, le=MAX_CYCLE_PERIOD_S,
                                   description="recorded: cycle period")

    @model_validator(mode="after")
    def _kind_fields(self) -> "TrajectoryRequest":
        if self.kind == "recorded" and self.frequency_hz is not None:
            raise ValueError("frequency_hz: a recorded trajectory takes period_s, not a frequency")
        if self.kind != "recorded" and (self.recording_id is not None or self.period_s is not None):
            raise ValueError(f"recording_id/period_s: only for a recorded trajectory, not a {self.kind}")
        return self


class SessionRequest(BaseModel):
    model_config = _STRICT

    trajectory: TrajectoryRequest = TrajectoryRequest()
    duration_s: float = Field(default=60.0, gt=0.0, le=MAX_DURATION_S)
    device: Literal["simulator", "hardware"] = "simulator"
    controller: Literal[CONTROLLER_NAMES] | None = Field(default=None, description="default: the patient's, else paper")
    lag_compensation: bool = False
    base_force_n: float | None = Field(default=None, ge=0.0, le=1000.0, description="default: the patient's")
    patient_id: str | None = Field(default=None, pattern=ID_PATTERN)
    notes: str = Field(default="", max_length=4000)


class Links(BaseModel):
    self: str
    log: str
    meta: str
    stop: str
    adjust: str | None = None
    events: str | None = None


class LinkOut(BaseModel):
    """The link to the rig (hardware device): what the dashboard shows. Null on the simulator."""

    connected: bool = Field(description="valid states arrive within the host's 50 ms limit (false once the "
                                        "session's link is closed, lost or stopped)")
    rtt_ms: float | None = Field(description="round trip, median of the latest ~200 echoed commands [ms]")
    rtt_p99_ms: float | None = Field(description="round trip, 99th percentile of the same [ms]")
    state_loss: float = Field(ge=0.0, le=1.0, description="fraction of the device's states lost, since the "
                                                          "session opened the link")
    command_loss: float | None = Field(ge=0.0, le=1.0, description="fraction of the commands the device did not "
                                                                    "get (its count against our sequence)")
    state_age_ms: float | None = Field(description="age of the latest valid state when sampled [ms]")


class SessionLive(BaseModel):
    """The latest state of a running session (the shared-memory record)."""

    model_config = ConfigDict(extra="allow")

    time_s: float | None = None
    hip_ref_rad: float | None = None
    knee_ref_rad: float | None = None
    hip_rad: float | None = None
    knee_rad: float | None = None
    lateness_s: float | None = None
    periods: float | None = None
    phase: str | None = None
    link: LinkOut | None = Field(default=None, description="the rig's link; null on the simulator")


class AdjustRequest(BaseModel):
    """A live adjustment of a running session (POST /api/sessions/{id}/adjust): the fields to
    change, each to its new value (at least one); the others stay. Strict: numbers only (a
    boolean is refused), no unknown field. Whether the orthosis can follow the session with the
    change is checked before it is applied (docs/server.md)."""

    model_config = _STRICT

    hip_amplitude_fraction: StrictFloat | None = Field(
        default=None, ge=0.0, le=2.0, description="the hip's amplitude as a fraction of the set amplitude, about the "
                                                  "set mean (1: as set, 0: hold the mean)")
    knee_amplitude_fraction: StrictFloat | None = Field(default=None, ge=0.0, le=2.0,
                                                        description="the same for the knee")
    period_s: StrictFloat | None = Field(default=None, ge=MIN_CYCLE_PERIOD_S, le=MAX_CYCLE_PERIOD_S,
                                         description="the speed, as the cycle period [s]")
    base_force_n: StrictFloat | None = Field(default=None, ge=0.0, le=1000.0,
                                             description="the controller's base (co-contraction) force [N]")
    guidance_fraction: StrictFloat | None = Field(
        default=None, ge=0.0, le=2.0, description="the controller's guidance, where it has one (feedback: its gains, "
                                                  "Kp x g, Kd x sqrt(g)); at most 1, the tuned gains")

    @model_validator(mode="after")
    def _something(self) -> "AdjustRequest":
        if all(getattr(self, name) is None for name in type(self).model_fields):
            raise ValueError("name at least one field to change: " + ", ".join(type(self).model_fields))
        return self


class AdjustSettings(BaseModel):
    """What a live adjustment sets, as it stands (the latest values asked for)."""

    hip_amplitude_fraction: float
    knee_amplitude_fraction: float
    period_s: float
    base_force_n: float
    guidance_fraction: float | None = Field(description="null: the controller has no guidance")
    guidance: str | None = Field(default=None, description="what the guidance is for this controller (null: none)")
    ramp_s: float = Field(description="how long every change ramps in")


class AdjustChange(BaseModel):
    field: str
    old: float | None
    new: float | None
    unit: str


class AdjustOut(BaseModel):
    """What was accepted: the changes, when their ramp starts and ends (session time, as log.csv)."""

    session_id: str
    accepted: bool
    request_id: int | None = Field(description="the change's number in this server's run (null: nothing to change)")
    user: str
    changes: list[AdjustChange] = Field(description="empty: the values asked for are the current ones")
    settings: AdjustSettings = Field(description="the settings from now on")
    ramp_start_s: float | None = Field(description="session time the ramp begins (the loop's own report)")
    ramp_end_s: float | None = Field(description="session time the ramp is done")
    check_s: float = Field(description="how long the feasibility check took [s] (the last, when it was tried again)")
    tries: int = Field(description="checks made: 1, or more when a check outlasted the lead the loop was given "
                                   "(the loop's reference had passed the ramp's start: checked again further ahead)")
    latency_s: float | None = Field(description="from the request's arrival to the loop computing the ramp's "
                                                "first sample [s]")
    reached_monotonic_s: float | None = Field(description="the instant (CLOCK_MONOTONIC) the loop reached the ramp")
    detail: str


class SessionEventsOut(BaseModel):
    """A session's events.jsonl (docs/formats.md): adjustments, and what else is recorded there."""

    session_id: str
    events: list[dict[str, Any]]
    skipped: list[str] = Field(description="lines not read (cut short by a crash, damaged), with why")


class SessionOut(BaseModel):
    id: str
    status: Status
    reason: str | None = None
    patient_id: str | None = None
    created: str | None = None
    ended_at: str | None = None
    trajectory_kind: str | None = None
    controller: str | None = None
    notes: str | None = None
    links: Links
    metrics: dict[str, Any] | None = Field(default=None, description="tracking metrics, when done")
    timing: dict[str, Any] | None = Field(default=None, description="loop timing statistics")
    live: SessionLive | None = Field(default=None, description="latest state, while it runs")
    settings: AdjustSettings | None = Field(default=None, description="the live-adjustable settings as they stand "
                                                                      "(null: a session without them)")
    adjustments: list[dict[str, Any]] | None = Field(default=None, description="the accepted adjustments so far "
                                                                               "(events.jsonl, kind adjust)")


class SessionList(BaseModel):
    items: list[SessionOut]
    total: int
    limit: int
    offset: int


class StopOut(BaseModel):
    stopped: bool = Field(description="a session was running and was told to stop")
    session_id: str | None = None
    status: str | None = None
    detail: str


class FeasibilityOut(BaseModel):
    ok: bool
    message: str
    field: str | None = None
    limit: str | None = None
    worst_capacity_margin: float | None = None


class PreviewOut(BaseModel):
    time_s: list[float]
    hip_ref_rad: list[float]
    knee_ref_rad: list[float]
    ankle_x_m: list[float]
    ankle_y_m: list[float]
    period_s: float
    trajectory: dict[str, Any]
    feasibility: FeasibilityOut


class PatientSettings(BaseModel):
    model_config = _STRICT

    hip_rom_rad: Pair | None = Field(default=None, description="narrower than the orthosis's")
    knee_rom_rad: Pair | None = None
    base_force_n: float | None = Field(default=None, ge=0.0, le=1000.0)
    controller: Literal[CONTROLLER_NAMES] | None = None
    params_file: str | None = Field(default=None, pattern=ID_PATTERN,
                                    description="a .toml file in the sessions folder's _params/")
    # The patient's usual session (the dashboard's set-up form starts from them; a request that
    # names its own values wins). Bounded as in TrajectoryRequest and SessionRequest.
    trajectory_kind: Literal["sine", "square", "recorded"] | None = None
    frequency_hz: float | None = Field(default=None, ge=MIN_FREQUENCY_HZ, le=MAX_FREQUENCY_HZ)
    duration_s: float | None = Field(default=None, gt=0.0, le=MAX_DURATION_S)
    hip_mean_rad: float | None = Field(default=None, ge=0.0, le=math.pi)
    hip_amplitude_rad: float | None = Field(default=None, ge=0.0, le=math.pi)
    knee_mean_rad: float | None = Field(default=None, ge=-math.pi, le=math.pi)
    knee_amplitude_rad: float | None = Field(default=None, ge=0.0, le=math.pi)


class PatientCreate(BaseModel):
    model_config = _STRICT

    id: str = Field(pattern=ID_PATTERN, description="pseudonymous id (no names here)")
    display_name: str = Field(default="", max_length=200)
    notes: str = Field(default="", max_length=4000)
    settings: PatientSettings = PatientSettings()


class PatientPatch(BaseModel):
    model_config = _STRICT

    display_name: str | None = Field(default=None, max_length=200)
    notes: str | None = Field(default=None, max_length=4000)
    settings: PatientSettings | None = None


class PatientOut(BaseModel):
    id: str
    display_name: str
    notes: str
    settings: PatientSettings
    created: str | None = None
    updated: str | None = None


class RecordingOut(BaseModel):
    id: str
    name: str
    created: str | None = None
    samples: int
    duration_s: float
    period_s: float
    bytes: int


class OrthosisOut(BaseModel):
    name: str
    muscles: list[str]
    joints: list[str]
    rom_rad: dict[str, Pair]
    end_stops_rad: dict[str, Pair]
    pressure_range_mpa: Pair
    frequency_range_hz: Pair
    max_duration_s: float
    rate_hz: float
    base_force_n: float
    controllers: list[str]
    trajectory_kinds: list[str]
    devices: list[str]
    defaults: dict[str, Any]


class ProbeOut(BaseModel):
    """A status query to the rig (docs/protocol.md, FLAG_QUERY): answered or not, and what it says."""

    answered: bool
    rtt_ms: float | None = Field(description="the query's round trip [ms]")
    session: int | None = Field(description="the command session the device serves (0: none since power-up)")
    vented: bool | None = Field(description="a vent is latched (it stays until a session's reset)")
    status: list[str] = Field(description="status bits: vented, watchdog, vent_requested, power_up, ...")
    faults: list[str] = Field(description="fault bits the device reports")
    detail: str | None = Field(description="one line: answers, or why not")
    age_s: float = Field(ge=0.0, description="how long ago the query was made (probes are reused for 1 s)")


class DeviceOut(BaseModel):
    """The server's device: kind, address, and whether it answers."""

    kind: Literal["simulator", "hardware"]
    address: str | None = Field(description="hardware: the rig's (or emulator's) UDP address")
    device_params: str | None = Field(description="hardware: the device parameter file")
    protocol_version: int | None = None
    session_id: str | None = Field(description="the session running on it, if any")
    reachable: bool | None = Field(description="hardware: in a session, its link is connected; between "
                                               "sessions, the device answered a status query; null on the "
                                               "simulator")
    link: LinkOut | None = Field(description="in a session, its live link; between sessions, the link as the "
                                             "last session left it; null on the simulator or before any session")
    probe: ProbeOut | None = Field(description="between sessions (hardware): the status query's answer")
    detail: str


class HealthOut(BaseModel):
    status: Literal["ok"]
    version: str


class LiveMessage(BaseModel):
    """One message of the websocket /api/live (JSON text). The newest state first, >= 25 Hz while
    a session runs; a slow client gets fewer messages, never older ones."""

    type: Literal["state", "idle"]
    session_id: str | None
    status: str
    phase: str | None = Field(description="approach, run or retreat")
    seq: int = Field(description="increases with every loop period written")
    time_s: float
    hip_ref_rad: float
    knee_ref_rad: float
    hip_rad: float
    knee_rad: float
    pressure_mpa: list[float] = Field(description="the six commanded pressures, in muscle order")
    lateness_s: float = Field(description="this period's lateness (observed)")
    periods: int
    link: LinkOut | None = Field(description="the rig's link (hardware), refreshed at 10 Hz; in an idle message, "
                                             "the link as the last session left it; null on the simulator")


class JointPair(BaseModel):
    """A number per joint (null when it cannot be had, e.g. a delay of a joint that did not move)."""

    hip: float | None
    knee: float | None


class JointRange(BaseModel):
    """[least, greatest] angle per joint [rad], the orthosis convention (docs/conventions.md)."""

    hip: Pair
    knee: Pair


class SessionSummary(BaseModel):
    """One session's settings, tracking errors and range of motion reached (GET
    /api/sessions/{id}/summary; one row of GET /api/patients/{id}/progress)."""

    id: str
    status: Status
    reason: str | None = None
    patient_id: str | None = None
    started: str | None = Field(default=None, description="ISO 8601 UTC (meta.json start_time)")
    ended: str | None = Field(default=None, description="ISO 8601 UTC (meta.json end_time)")
    trajectory_kind: str | None = None
    frequency_hz: float | None = Field(default=None, description="sine and square")
    period_s: float | None = Field(default=None, description="the trajectory's cycle period")
    hip_mean_rad: float | None = None
    hip_amplitude_rad: float | None = None
    knee_mean_rad: float | None = None
    knee_amplitude_rad: float | None = None
    controller: str | None = None
    base_force_n: float | None = Field(default=None, description="the controller's base (co-contraction) force")
    lag_compensation: bool | None = None
    planned_duration_s: float | None = Field(default=None, description="the run phase asked for")
    session_time_s: float | None = Field(default=None, description="the log's time span, approach and retreat included")
    run_s: float | None = Field(default=None, description="the run phase's time span in the log")
    periods: int | None = Field(default=None, description="control periods (log rows)")
    cycles: float | None = Field(default=None, description="trajectory cycles of the run phase: run_s / period_s")
    rate_hz: float | None = None
    rmse_rad: JointPair | None = Field(default=None, description="tracking RMS error of the run phase after settling")
    max_error_rad: JointPair | None = None
    delay_s: JointPair | None = None
    ankle_rmse_m: float | None = None
    ankle_path_deviation_m: float | None = None
    saturation_fraction: float | None = None
    metrics_source: Literal["meta", "log"] | None = Field(
        default=None, description="meta: meta.json metrics; log: computed from log.csv (meta.json had none)")
    rom_rad: JointRange | None = Field(default=None, description="range of motion reached: least and greatest "
                                                                 "measured angle of the run phase")
    rom_ref_rad: JointRange | None = Field(default=None, description="the same of the reference")
    log_rows: int | None = None
    run_rows: int | None = None
    problem: str | None = Field(default=None, description="why some numbers are missing (an unreadable log ...)")
    links: Links


class ProgressOut(BaseModel):
    patient_id: str
    sessions: list[SessionSummary] = Field(description="every finished session of the patient, oldest first")


class AnklePathsOut(BaseModel):
    """A session's ankle paths by forward kinematics (controller.model.kinematics.ankle_path_m)
    with the session's link lengths; x forward, y up, hip at the origin [m]."""

    session_id: str
    phase: Literal["run", "all"]
    rows_total: int = Field(description="log rows of the phase")
    row: list[int] = Field(description="the log rows returned (0-based, evenly spaced, first and last kept)")
    time_s: list[float]
    ankle_x_m: list[float]
    ankle_y_m: list[float]
    ankle_ref_x_m: list[float]
    ankle_ref_y_m: list[float]
    path_length_m: float = Field(description="measured path length over every row of the phase")
    ref_path_length_m: float
    thigh_length_m: float
    shank_length_m: float


# ----------------------------------------------------------------------------- the 3D view
XY = Annotated[list[float], Field(min_length=2, max_length=2, description="(x, y) [m], sagittal frame")]


class ViewerTicket(BaseModel):
    ticket: str = Field(description="put it in the frame's URL and its websocket URL as ?ticket=")
    valid_s: float


class ViewerShow(BaseModel):
    model_config = _STRICT

    session_id: str = Field(pattern=ID_PATTERN, max_length=96, description="a session with a log.csv")


class ViewerPose(BaseModel):
    hip_rad: float
    knee_rad: float
    hip_ref_rad: float
    knee_ref_rad: float
    knee_m: XY
    ankle_m: XY = Field(description="measured ankle (forward kinematics of hip_rad, knee_rad)")
    ankle_ref_m: XY


class ViewerMuscle(BaseModel):
    name: str
    pressure_mpa: float | None
    rgb: list[int] = Field(min_length=3, max_length=3, description="its colour on the 0..0.5 MPa scale")
    origin_m: XY
    insertion_m: XY


class ViewerPaths(BaseModel):
    points: int = Field(description="ankle path samples shown (measured and reference alike)")
    capacity: int | None = Field(description="live: the ring's size; a finished session: none")
    decimation: int = Field(description="a finished session: every k-th log row (and the last)")
    log_rows: int | None
    period_s: float | None = Field(description="the reference's period (the dashes repeat with it)")
    reference_dashes: int
    reference_gaps: int


class ViewerPoints(BaseModel):
    time_s: list[float]
    measured_m: list[XY]
    reference_m: list[XY]


class ViewerRelay(BaseModel):
    connections: int
    open: int
    to_browser_messages: int
    to_browser_bytes: int
    from_browser_messages: int


class ViewerState(BaseModel):
    """What the 3D view shows (GET /api/viewer/state): data, for tests and diagnostics."""

    enabled: bool = Field(description="false: the server runs with --no-viewer")
    host: str = Field(description="viser's bind address (always loopback)")
    port: int | None = Field(description="viser's port (reach it only through /viewer/ws)")
    mode: Literal["idle", "live", "finished", "off"]
    session_id: str | None
    time_s: float | None = Field(description="the loop time of the state shown")
    seq: int | None
    phase: str | None
    update_count: int = Field(description="states the scene took so far (live: new loop states)")
    drawn_count: int = Field(description="of them (and redraws) pushed to viser: only while a client watches")
    updates_per_s: float = Field(description="scene updates per second over the last 2 s")
    clients: int = Field(description="viser clients connected (through the relay)")
    relay: ViewerRelay
    pose: ViewerPose | None
    muscles: list[ViewerMuscle]
    paths: ViewerPaths | None
    nodes: list[str] = Field(description="scene node names")
    points: ViewerPoints | None = None
