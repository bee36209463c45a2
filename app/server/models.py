"""The server's request and response models (pydantic; they make the OpenAPI schema)."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from controller.model.facts import CONTROLLER_NAMES, DEFAULT_FREQUENCY_HZ, PAPER_SINE_RAD

from .store import ID_PATTERN

MAX_FREQUENCY_HZ = 10.0  # a sanity bound; the feasibility check refuses what the muscles cannot follow (~3-4 Hz)
MAX_DURATION_S = 4 * 3600.0  # a long therapy session
MAX_PERIOD_S = 20.0
STATUSES = ("pending", "approaching", "running", "retreating", "completed", "stopped", "aborted", "interrupted")
Status = Literal[STATUSES]

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
# A [low, high] pair (a list in the schema: OpenAPI 3.1 has no tuple form FastAPI writes correctly).
Pair = Annotated[list[Annotated[float, Field(allow_inf_nan=False)]], Field(min_length=2, max_length=2)]


class TrajectoryRequest(BaseModel):
    model_config = _STRICT

    kind: Literal["sine", "square", "recorded"] = "sine"
    frequency_hz: float | None = Field(default=None, gt=0.0, le=MAX_FREQUENCY_HZ,
                                       description=f"sine and square; default {DEFAULT_FREQUENCY_HZ} Hz")
    hip_mean_rad: float = Field(default=PAPER_SINE_RAD["hip_mean_rad"], ge=0.0, le=math.pi)
    hip_amplitude_rad: float = Field(default=PAPER_SINE_RAD["hip_amplitude_rad"], ge=0.0, le=math.pi)
    knee_mean_rad: float = Field(default=PAPER_SINE_RAD["knee_mean_rad"], ge=-math.pi, le=math.pi)
    knee_amplitude_rad: float = Field(default=PAPER_SINE_RAD["knee_amplitude_rad"], ge=0.0, le=math.pi)
    transition_s: float = Field(default=0.5, gt=0.0, le=10.0, description="square: transition time")
    recording_id: str | None = Field(default=None, pattern=ID_PATTERN,
                                     description="recorded: an uploaded recording (GET /api/recordings); "
                                                 "none = the shipped walk")
    period_s: float | None = Field(default=None, gt=0.0, le=MAX_PERIOD_S, description="recorded: cycle period")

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
    live: dict[str, Any] | None = Field(default=None, description="latest state, while it runs")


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
    frequency_hz: float | None = Field(default=None, gt=0.0, le=MAX_FREQUENCY_HZ)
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
