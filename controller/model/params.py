"""Orthosis parameters: validated pydantic models loaded from TOML.

The built-in default is the reference orthosis of docs/conventions.md (the paper's tables plus
the project's geometry), shipped as ``controller/data/orthosis.toml``. A user's orthosis is a copy
of that file with other numbers, loaded with :func:`controller.runtime.files.load_params`; impossible values are refused
with a :class:`ParameterError` that names each offending field and the reason.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from functools import lru_cache
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from controller.data import DEFAULT_PARAMS_FILE, packaged_text
from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES, SEGMENTS, flatten_validation_error

SCHEMA_VERSION = 1

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class ParameterError(ValueError):
    """Parameters that cannot describe a real orthosis. The message names field and reason."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Links(_Strict):
    thigh_mass_kg: Positive
    shank_mass_kg: Positive
    thigh_inertia_kgm2: Positive
    shank_inertia_kgm2: Positive
    thigh_com_m: Positive
    shank_com_m: Positive
    thigh_length_m: Positive
    shank_length_m: Positive
    gravity_mps2: NonNegative = 9.81

    @model_validator(mode="after")
    def _com_on_segment(self) -> "Links":
        if self.thigh_com_m > self.thigh_length_m:
            raise ValueError(
                f"thigh_com_m: {self.thigh_com_m} m lies beyond the thigh (thigh_length_m = {self.thigh_length_m} m)"
            )
        if self.shank_com_m > self.shank_length_m:
            raise ValueError(
                f"shank_com_m: {self.shank_com_m} m lies beyond the shank (shank_length_m = {self.shank_length_m} m)"
            )
        return self


class Pam(_Strict):
    coefficients: tuple[Finite, Finite, Finite, Finite, Finite, Finite, Finite, Finite, Finite]
    characterized_pressure_max_mpa: Annotated[float, Field(gt=0.0, le=0.5)] = 0.5
    characterized_contraction_max: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.3


class Attachment(_Strict):
    segment: Literal["pelvis", "thigh", "shank"]
    point_m: tuple[Finite, Finite]


class Muscle(_Strict):
    name: str
    origin: Attachment
    insertion: Attachment
    rest_length_m: Positive

    @model_validator(mode="after")
    def _spans_a_joint(self) -> "Muscle":
        o, i = SEGMENTS.index(self.origin.segment), SEGMENTS.index(self.insertion.segment)
        if i <= o:
            raise ValueError(
                f"insertion.segment: a muscle must run from a proximal segment to a distal one "
                f"(origin on {self.origin.segment}, insertion on {self.insertion.segment})"
            )
        return self


class Pneumatics(_Strict):
    pressure_min_mpa: Annotated[float, Field(ge=0.0, le=0.5)] = 0.0
    pressure_max_mpa: Annotated[float, Field(gt=0.0, le=0.5)] = 0.5
    time_constant_s: Positive = 0.05
    dead_time_s: NonNegative = 0.0

    @model_validator(mode="after")
    def _ordered(self) -> "Pneumatics":
        if self.pressure_min_mpa >= self.pressure_max_mpa:
            raise ValueError(
                f"pressure_min_mpa: {self.pressure_min_mpa} MPa is not below pressure_max_mpa = {self.pressure_max_mpa} MPa"
            )
        return self


Interval = tuple[Finite, Finite]


def _check_interval(name: str, value: Interval) -> Interval:
    if not value[0] < value[1]:
        raise ValueError(f"{name}: lower limit {value[0]} is not below upper limit {value[1]}")
    return value


class Joints(_Strict):
    hip_damping_nms_per_rad: NonNegative = 0.3
    knee_damping_nms_per_rad: NonNegative = 0.1
    hip_end_stops_rad: Interval
    knee_end_stops_rad: Interval
    hip_rom_rad: Interval
    knee_rom_rad: Interval

    @model_validator(mode="after")
    def _limits_nested(self) -> "Joints":
        for joint in JOINT_NAMES:
            stops = _check_interval(f"{joint}_end_stops_rad", getattr(self, f"{joint}_end_stops_rad"))
            rom = _check_interval(f"{joint}_rom_rad", getattr(self, f"{joint}_rom_rad"))
            if rom[0] < stops[0] or rom[1] > stops[1]:
                raise ValueError(
                    f"{joint}_rom_rad: software range of motion {list(rom)} reaches beyond the hard end stops {list(stops)}"
                )
        if self.hip_end_stops_rad[0] <= 0.0 or self.hip_end_stops_rad[1] >= math.pi:
            raise ValueError(
                "hip_end_stops_rad: the thigh must stay below the hip (0 < hip angle < pi rad)"
            )
        return self

    @property
    def damping_nms_per_rad(self) -> tuple[float, float]:
        return (self.hip_damping_nms_per_rad, self.knee_damping_nms_per_rad)

    @property
    def rom_rad(self) -> tuple[Interval, Interval]:
        return (self.hip_rom_rad, self.knee_rom_rad)

    @property
    def end_stops_rad(self) -> tuple[Interval, Interval]:
        return (self.hip_end_stops_rad, self.knee_end_stops_rad)


class Sensors(_Strict):
    potentiometer_noise_rad: NonNegative = 0.002


class Control(_Strict):
    rate_hz: Annotated[float, Field(ge=10.0, le=5000.0)] = 200.0
    base_force_n: NonNegative = 60.0
    feedback_kp_per_s2: tuple[NonNegative, NonNegative] = (150.0, 200.0)
    feedback_kd_per_s: tuple[NonNegative, NonNegative] = (14.0, 30.0)
    velocity_filter_hz: Positive = 15.0


class Safety(_Strict):
    rom_tolerance_rad: Annotated[float, Field(ge=0.0, le=0.2)] = 0.03
    rom_debounce_s: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0


class Simulator(_Strict):
    plant_rate_hz: Annotated[float, Field(ge=1000.0, le=100000.0)] = 1000.0
    # midpoint (RK2): 2 evaluations a step, ~1e-4 rad from RK4 at 1 kHz (well under the sensor
    # noise); rk4: 4 evaluations, for reference runs.
    integrator: Literal["midpoint", "rk4"] = "midpoint"


# ---------------------------------------------------------------------------------------------
# [effects]: what a diagnosis found that the sections above do not carry (docs/diagnosis.md).
# Optional; the defaults are the nominal model. The simulator (controller/sim/plant.py) and the
# controllers' model (controller/model/orthosis.py) both use it.
SixNonNegative = tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative, NonNegative]
Factor = Annotated[float, Field(gt=0.0, le=2.0, allow_inf_nan=False)]
Offset = Annotated[float, Field(ge=-0.5, le=0.5, allow_inf_nan=False)]
Lag = Annotated[float, Field(gt=0.0, le=2.0, allow_inf_nan=False)]
DeadTime = Annotated[float, Field(ge=0.0, le=0.5, allow_inf_nan=False)]


class Effects(_Strict):
    """Model extensions per muscle (muscle order) or per joint (hip, knee)."""

    hysteresis_n: SixNonNegative = (0.0,) * 6  # force half-width, higher while lengthening
    force_factor: tuple[Factor, Factor, Factor, Factor, Factor, Factor] = (1.0,) * 6  # muscle weakness
    time_constant_s: tuple[Lag, Lag, Lag, Lag, Lag, Lag] | None = None  # per-muscle lag (else pneumatics')
    dead_time_s: tuple[DeadTime, DeadTime, DeadTime, DeadTime, DeadTime, DeadTime] | None = None
    coulomb_nm: tuple[NonNegative, NonNegative] = (0.0, 0.0)
    stiffness_nm_per_rad: tuple[NonNegative, NonNegative] = (0.0, 0.0)  # about the hanging posture
    sensor_offset_rad: tuple[Offset, Offset] = (0.0, 0.0)  # measured minus true
    thigh_extra_mass_kg: Annotated[float, Field(ge=0.0, le=20.0, allow_inf_nan=False)] = 0.0  # at the COM
    shank_extra_mass_kg: Annotated[float, Field(ge=0.0, le=20.0, allow_inf_nan=False)] = 0.0

    def muscle_time_constants_s(self, pneumatics: "Pneumatics") -> tuple[float, ...]:
        return self.time_constant_s if self.time_constant_s is not None else (pneumatics.time_constant_s,) * 6

    def muscle_dead_times_s(self, pneumatics: "Pneumatics") -> tuple[float, ...]:
        return self.dead_time_s if self.dead_time_s is not None else (pneumatics.dead_time_s,) * 6


class OrthosisParams(_Strict):
    """Everything that describes one orthosis and its default session settings."""

    schema_version: Literal[1] = 1
    name: str = "orthosis"
    links: Links
    pam: Pam
    muscles: tuple[Muscle, Muscle, Muscle, Muscle, Muscle, Muscle]
    pneumatics: Pneumatics
    joints: Joints
    sensors: Sensors = Sensors()
    control: Control = Control()
    safety: Safety = Safety()
    simulator: Simulator = Simulator()
    effects: Effects = Effects()

    @field_validator("muscles")
    @classmethod
    def _names_in_order(cls, muscles: tuple[Muscle, ...]) -> tuple[Muscle, ...]:
        names = tuple(m.name for m in muscles)
        if names != MUSCLE_NAMES:
            raise ValueError(f"muscles must be, in this order, {list(MUSCLE_NAMES)}; got {list(names)}")
        return muscles

    @model_validator(mode="after")
    def _consistent(self) -> "OrthosisParams":
        tol = self.safety.rom_tolerance_rad
        for joint, (lo, hi), (s_lo, s_hi) in zip(JOINT_NAMES, self.joints.rom_rad, self.joints.end_stops_rad):
            if lo - tol < s_lo or hi + tol > s_hi:
                raise ValueError(
                    f"safety.rom_tolerance_rad: {tol} rad beyond the {joint} range of motion reaches the hard end "
                    f"stops {[s_lo, s_hi]}: the safety stop could never trigger before the stop is hit"
                )
        if self.pneumatics.pressure_max_mpa > self.pam.characterized_pressure_max_mpa:
            raise ValueError(
                f"pneumatics.pressure_max_mpa: {self.pneumatics.pressure_max_mpa} MPa exceeds the PAM model's "
                f"characterized range (pam.characterized_pressure_max_mpa = {self.pam.characterized_pressure_max_mpa} MPa)"
            )
        # A muscle longer than its rest length would have negative contraction: outside the
        # characterized model and physically a slack or overstretched PAM.
        from controller.model.geometry import MuscleGeometry  # local: geometry depends on this module

        geometry = MuscleGeometry.from_params(self)
        longest = geometry.longest_paths_in_range(self.joints.hip_rom_rad, self.joints.knee_rom_rad)
        problems = []
        for index, (muscle, (length_m, hip_rad, knee_rad)) in enumerate(zip(self.muscles, longest)):
            if muscle.rest_length_m < length_m:
                problems.append(
                    f"muscles.{index}.rest_length_m: {muscle.name} rest length {muscle.rest_length_m} m is shorter "
                    f"than its longest path {length_m:.4f} m in the range of motion "
                    f"(at hip {hip_rad:.3f} rad, knee {knee_rad:.3f} rad)"
                )
        if problems:
            raise ValueError("; ".join(problems))
        return self



def _format_validation_error(error: ValidationError, source: str) -> str:
    return f"invalid parameters in {source}: " + "; ".join(flatten_validation_error(error))


def params_from_dict(data: dict, source: str = "<dict>") -> OrthosisParams:
    """Validate a parameter mapping; raise ParameterError naming every bad field."""
    try:
        return OrthosisParams.model_validate(data)
    except ValidationError as error:
        raise ParameterError(_format_validation_error(error, source)) from None


def default_params_text() -> str:
    """The shipped default parameter file, verbatim (comments included)."""
    return packaged_text(DEFAULT_PARAMS_FILE)


def params_from_toml(text: str, source: str = "<text>") -> OrthosisParams:
    """Parse and validate the text of a TOML parameter file (``source`` names it in errors)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ParameterError(f"parameter file {source} is not valid TOML: {error}") from None
    return params_from_dict(data, source)


def params_hash(params: OrthosisParams) -> str:
    """A stable fingerprint of the parameter values (for session metadata)."""
    return hashlib.sha256(params.model_dump_json().encode()).hexdigest()[:16]


@lru_cache(maxsize=1)
def default_params() -> OrthosisParams:
    """The reference orthosis (cached; parameter objects are immutable)."""
    return params_from_toml(default_params_text(), "built-in defaults")
