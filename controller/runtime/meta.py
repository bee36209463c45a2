"""``meta.json`` as pydantic models: written by the session runner, returned by the server.

The fields are those of the shared FORMATS.md (session id, trajectory, device, model parameters
or their file and hash, software version, start and end time, how it ended) plus this project's
own (controller, rate, request, metrics, loop timing, phases). Unknown keys are kept (a newer
writer's fields survive a read by an older reader). Numbers that are not finite (a delay at zero
amplitude) are written as ``null``: the file is always valid JSON.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

META_FORMAT = "airgait-session/1"
ENDINGS = ("running", "completed", "stopped", "aborted", "interrupted")


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow", ser_json_inf_nan="null")


class SoftwareInfo(_Open):
    name: str = "airgait"
    version: str


class ModelInfo(_Open):
    file: str  # the parameter file, or "built-in defaults"
    hash: str
    parameters: dict[str, Any]


class PacerInfo(_Open):
    """Lateness of the loop's period starts (all zero in a batch run, which does not wait)."""

    periods: int = 0
    late_periods: int = 0
    overruns: int = 0  # periods that started more than one period late
    longest_overrun_streak: int = 0
    max_lateness_s: float = 0.0
    mean_lateness_s: float = 0.0
    p50_lateness_s: float = 0.0
    p99_lateness_s: float = 0.0
    resolution_s: float = 1e-5


class MetricsInfo(_Open):
    rmse_hip_rad: float | None
    rmse_knee_rad: float | None
    max_error_hip_rad: float | None
    max_error_knee_rad: float | None
    delay_hip_s: float | None
    delay_knee_s: float | None
    ankle_rmse_m: float | None
    ankle_max_m: float | None
    ankle_path_deviation_m: float | None
    saturation_s: float | None
    saturation_fraction: float | None
    samples: int


class PhaseSpan(_Open):
    start_s: float
    end_s: float
    samples: int


class PhasePlan(_Open):
    rest_wait_s: float = 0.0  # a rig: how long the session waited for the leg to rest before anything was commanded
    approach_s: float = 0.0  # 0: no approach (the leg started at the reference)
    preload_s: float = 0.0  # from vented regulators: the pressure ramp at the approach's start (held at rest)
    retreat: bool = False  # retreat to rest after the run's end (a soft stop always does)
    retreat_s: float = 2.0


class RoundTripInfo(_Open):
    """Round trips of the session's commands, as their echoes came back [ms] (None: no echo yet)."""

    last: float | None = None
    p50: float | None = None
    p99: float | None = None
    max: float | None = None
    samples: int = 0


class LinkInfo(_Open):
    """The rig's link over a session (the hardware adapter's ``link_state()`` at the end)."""

    address: str
    connected: bool
    rtt_ms: RoundTripInfo
    states_received: int
    states_lost: int
    state_loss: float  # fraction of the device's states lost (gaps in their sequence)
    commands_sent: int
    command_loss: float | None  # fraction the device did not get (None: it never echoed one)
    commands_rejected_by_device: int
    bad_datagrams: int  # invalid, foreign or out-of-order states
    send_errors: int = 0
    host_pauses: int = 0  # pauses of the host (its receiver idle > 10 ms), not counted as link silence
    host_pause_max_ms: float = 0.0
    fault: str | None = None  # the link's fault, if it ended the session


class DeviceInfo(_Open):
    """The device a session ran on (``Device.describe()``); ``link`` for a rig (written at the end)."""

    kind: str
    link: LinkInfo | None = None


class AdjustmentsInfo(_Open):
    """Live adjustments of a session (controller/control/adjust.py): the settings it began with
    and ended with, and each change whose ramp began (session time; who asked: events.jsonl)."""

    count: int = 0
    ramp_s: float
    initial: dict[str, Any]
    final: dict[str, Any]
    changes: list[dict[str, Any]] = []


class SessionMeta(_Open):
    format: str = META_FORMAT
    session_id: str
    software: SoftwareInfo
    start_time: str  # ISO 8601, UTC
    end_time: str | None = None
    ended: Literal["running", "completed", "stopped", "aborted", "interrupted", "failed"] = "running"
    reason: str | None = None
    fault: str | None = None  # the fault's kind when aborted (a device fault, safety, tracking_error ...)
    trajectory: dict[str, Any]
    controller: dict[str, Any]
    device: DeviceInfo
    rate_hz: float
    duration_s: float
    seed: int
    effects: list[str]
    model: ModelInfo
    request: dict[str, Any]
    feasibility: dict[str, Any]
    plan: PhasePlan = PhasePlan()
    # Filled in when the session ends:
    periods: int | None = None
    session_time_s: float | None = None
    pacer: PacerInfo | None = None
    safety_clips: int | None = None
    phases: dict[str, PhaseSpan] | None = None
    gc: dict[str, Any] | None = None
    scheduling: dict[str, Any] | None = None  # real-time scheduling asked for, granted or why not
    metrics: MetricsInfo | None = None
    extra_metrics: dict[str, Any] | None = None
    adjustments: AdjustmentsInfo | None = None  # sessions that take live adjustments (the server's)

    def to_json_dict(self) -> dict:
        """What meta.json holds: the format tag first, then the keys set (non-finite numbers as null)."""
        data = json.loads(self.model_dump_json(exclude_unset=True))
        return {"format": self.format, **{k: v for k, v in data.items() if k != "format"}}


def read_meta(path: str | Path) -> SessionMeta:
    """A meta.json read back into the model (raises OSError, ValueError on a bad file)."""
    return SessionMeta.model_validate_json(Path(path).read_bytes())
