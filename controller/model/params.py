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

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, field_validator, model_validator

from controller.data import DEFAULT_PARAMS_FILE, packaged_text
from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES, SEGMENTS, flatten_validation_error

SCHEMA_VERSION = 1

# Strict numbers: a TOML boolean (``true``) or string (``"1.34"``) is refused, not read as 1.0
# or 1.34 (an integer is a number: ``mass = 2`` is 2.0).
Number = Annotated[float, Strict()]
Positive = Annotated[float, Strict(), Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Strict(), Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Strict(), Field(allow_inf_nan=False)]


def Bounded(**limits) -> type:
    """A strict, finite number within the given pydantic limits (gt, ge, lt, le)."""
    return Annotated[float, Strict(), Field(allow_inf_nan=False, **limits)]


# Plausibility bounds: generous for any orthosis a person wears, yet they catch typed-wrong units
# and nonsense (a 1e10 rad sensor noise, gravity of 1e308). Each is stated where it is used.
MAX_SEGMENT_MASS_KG = 50.0  # a whole adult leg is ~17 % of body mass; an orthosis link is a few kg
MIN_SEGMENT_MASS_KG = 0.05  # lighter than 50 g (with inertia below) the leg's mass matrix is near singular
MIN_SEGMENT_INERTIA_KGM2 = 1e-5
MAX_SEGMENT_LENGTH_M = 1.5
MIN_SEGMENT_LENGTH_M = 0.05  # a child's shank is ~0.25 m
# Knee: from 20 deg of hyperextension to 160 deg of flexion (a human knee flexes to ~140 deg).
KNEE_STOP_LIMITS_RAD = (-0.35, 2.8)
MIN_TIME_CONSTANT_S = 0.001  # proportional regulators take tens of ms; below 1 ms is a unit slip
MAX_GRAVITY_MPS2 = 20.0  # 0 (a rig lying flat) up to twice the Earth's
MAX_SENSOR_NOISE_RAD = 0.1  # 5.7 deg (1 sigma): a sensor noisier than that cannot run a session
MAX_POINT_DISTANCE_M = 1.0  # an attachment point further than that from its joint is a typo
MIN_MUSCLE_LENGTH_M = 0.01  # a PAM shorter than 1 cm anywhere in the range of motion cannot exist
MIN_MOMENT_ARM_M = 0.001  # a muscle whose line passes within 1 mm of its joint's axis everywhere turns nothing
MAX_PAM_FORCE_N = 20000.0  # the largest commercial PAMs (Festo DMSP-40) pull ~6 kN at 0.6 MPa


class ParameterError(ValueError):
    """Parameters that cannot describe a real orthosis. The message names field and reason."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Links(_Strict):
    thigh_mass_kg: Bounded(ge=MIN_SEGMENT_MASS_KG, le=MAX_SEGMENT_MASS_KG)
    shank_mass_kg: Bounded(ge=MIN_SEGMENT_MASS_KG, le=MAX_SEGMENT_MASS_KG)
    thigh_inertia_kgm2: Bounded(ge=MIN_SEGMENT_INERTIA_KGM2)
    shank_inertia_kgm2: Bounded(ge=MIN_SEGMENT_INERTIA_KGM2)
    thigh_com_m: Positive
    shank_com_m: Positive
    thigh_length_m: Bounded(ge=MIN_SEGMENT_LENGTH_M, le=MAX_SEGMENT_LENGTH_M)
    shank_length_m: Bounded(ge=MIN_SEGMENT_LENGTH_M, le=MAX_SEGMENT_LENGTH_M)
    gravity_mps2: Bounded(ge=0.0, le=MAX_GRAVITY_MPS2) = 9.81

    @model_validator(mode="after")
    def _com_on_segment(self) -> "Links":
        for seg in ("thigh", "shank"):
            mass, inertia, length = (getattr(self, f"{seg}_{k}") for k in ("mass_kg", "inertia_kgm2", "length_m"))
            # About its centre of mass a segment's inertia is at most m (L/2)^2 (all the mass at
            # both ends); a uniform rod has m L^2 / 12. Above m L^2 the number is in other units.
            if inertia > mass * length**2:
                raise ValueError(
                    f"{seg}_inertia_kgm2: {inertia:.4g} kg m^2 is implausible for a {mass:.4g} kg segment "
                    f"{length:.4g} m long (at most m L^2 = {mass * length**2:.4g} kg m^2)"
                )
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
    characterized_pressure_max_mpa: Bounded(gt=0.0, le=0.5) = 0.5
    characterized_contraction_max: Bounded(gt=0.0, lt=1.0) = 0.3

    @model_validator(mode="after")
    def _pulls_and_rises_with_pressure(self) -> "Pam":
        """Over the characterized range the model must describe a muscle: at the top pressure it
        pulls (positive, finite force) and its force still rises with pressure there, at every
        characterized contraction (so the physical branch the inverse uses exists); uncontracted,
        it pulls harder inflated than vented."""
        a1, a2, a3, a4, a5, a6, a7, a8, a9 = self.coefficients
        x = self.characterized_pressure_max_mpa
        for step in range(31):
            y = self.characterized_contraction_max * step / 30
            force = a1 + a2 * x + a3 * y + a4 * x * x + a5 * x * y + a6 * y * y + a7 * x * x * y + a8 * x * y * y + a9 * y**3
            slope = a2 + 2 * a4 * x + a5 * y + 2 * a7 * x * y + a8 * y * y
            force0 = a1 + a3 * y + a6 * y * y + a9 * y**3
            where = f"at {x:g} MPa and contraction {y:.3g}"
            if not (math.isfinite(force) and math.isfinite(slope)):
                raise ValueError(f"coefficients: the force model overflows {where}")
            if force <= 0.0:
                raise ValueError(
                    f"coefficients: the force model gives {force:.4g} N {where}; a PAM pulls, so the force at the "
                    f"top of the characterized range must be positive (all-zero or sign-flipped coefficients?)"
                )
            if force > MAX_PAM_FORCE_N:
                raise ValueError(f"coefficients: the force model gives {force:.4g} N {where}, more than any PAM "
                                 f"pulls ({MAX_PAM_FORCE_N:g} N); are the units N and MPa?")
            # Rising at the top pressure everywhere (the inverse's physical branch exists); and at
            # zero contraction pulling harder at the top pressure than vented. Near a muscle's
            # largest contraction a fit of a real muscle may give a vented force above the inflated
            # one (both near zero in truth): that alone is not implausible.
            if slope <= 0.0 or (step == 0 and force <= force0):
                raise ValueError(
                    f"coefficients: the force model does not rise with pressure {where} "
                    f"(dF/dp = {slope:.4g} N/MPa; F = {force0:.4g} N at 0 MPa, {force:.4g} N at {x:g} MPa)"
                )
        return self


class Attachment(_Strict):
    segment: Literal["pelvis", "thigh", "shank"]
    point_m: tuple[Bounded(ge=-MAX_POINT_DISTANCE_M, le=MAX_POINT_DISTANCE_M),
                   Bounded(ge=-MAX_POINT_DISTANCE_M, le=MAX_POINT_DISTANCE_M)]


class Muscle(_Strict):
    name: str
    origin: Attachment
    insertion: Attachment
    rest_length_m: Bounded(ge=MIN_MUSCLE_LENGTH_M, le=2 * MAX_SEGMENT_LENGTH_M)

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
    pressure_min_mpa: Bounded(ge=0.0, le=0.5) = 0.0
    pressure_max_mpa: Bounded(gt=0.0, le=0.5) = 0.5
    time_constant_s: Bounded(ge=MIN_TIME_CONSTANT_S, le=5.0) = 0.05  # a regulator slower than 5 s cannot follow a walk
    dead_time_s: Bounded(ge=0.0, le=1.0) = 0.0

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
    hip_damping_nms_per_rad: Bounded(ge=0.0, le=100.0) = 0.3
    knee_damping_nms_per_rad: Bounded(ge=0.0, le=100.0) = 0.1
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
        lo, hi = KNEE_STOP_LIMITS_RAD
        if self.knee_end_stops_rad[0] < lo or self.knee_end_stops_rad[1] > hi:
            raise ValueError(
                f"knee_end_stops_rad: {list(self.knee_end_stops_rad)} rad reaches beyond what a knee does "
                f"({lo} to {hi} rad: 20 deg of hyperextension to 160 deg of flexion); radians, not degrees?"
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
    potentiometer_noise_rad: Bounded(ge=0.0, le=MAX_SENSOR_NOISE_RAD) = 0.002


class Control(_Strict):
    rate_hz: Bounded(ge=10.0, le=5000.0) = 200.0
    base_force_n: Bounded(ge=0.0, le=1000.0) = 60.0
    feedback_kp_per_s2: tuple[Bounded(ge=0.0, le=1e5), Bounded(ge=0.0, le=1e5)] = (150.0, 200.0)
    feedback_kd_per_s: tuple[Bounded(ge=0.0, le=1e4), Bounded(ge=0.0, le=1e4)] = (14.0, 30.0)
    velocity_filter_hz: Bounded(gt=0.0, le=1000.0) = 15.0


class Safety(_Strict):
    rom_tolerance_rad: Bounded(ge=0.0, le=0.2) = 0.03
    rom_debounce_s: Bounded(ge=0.0, le=1.0) = 0.0


class Simulator(_Strict):
    plant_rate_hz: Bounded(ge=1000.0, le=100000.0) = 1000.0
    # midpoint (RK2): 2 evaluations a step, ~1e-4 rad from RK4 at 1 kHz (well under the sensor
    # noise); rk4: 4 evaluations, for reference runs.
    integrator: Literal["midpoint", "rk4"] = "midpoint"


# ---------------------------------------------------------------------------------------------
# [effects]: what a diagnosis found that the sections above do not carry (docs/diagnosis.md).
# Optional; the defaults are the nominal model. The simulator (controller/sim/plant.py) and the
# controllers' model (controller/model/orthosis.py) both use it.
SixNonNegative = tuple[NonNegative, NonNegative, NonNegative, NonNegative, NonNegative, NonNegative]
Factor = Bounded(gt=0.0, le=2.0)
Offset = Bounded(ge=-0.5, le=0.5)
Lag = Bounded(gt=0.0, le=2.0)
DeadTime = Bounded(ge=0.0, le=0.5)
ExtraMass = Bounded(ge=0.0, le=20.0)


class Effects(_Strict):
    """Model extensions per muscle (muscle order) or per joint (hip, knee)."""

    hysteresis_n: SixNonNegative = (0.0,) * 6  # force half-width, higher while lengthening
    force_factor: tuple[Factor, Factor, Factor, Factor, Factor, Factor] = (1.0,) * 6  # muscle weakness
    time_constant_s: tuple[Lag, Lag, Lag, Lag, Lag, Lag] | None = None  # per-muscle lag (else pneumatics')
    dead_time_s: tuple[DeadTime, DeadTime, DeadTime, DeadTime, DeadTime, DeadTime] | None = None
    coulomb_nm: tuple[NonNegative, NonNegative] = (0.0, 0.0)
    stiffness_nm_per_rad: tuple[NonNegative, NonNegative] = (0.0, 0.0)  # about the hanging posture
    sensor_offset_rad: tuple[Offset, Offset] = (0.0, 0.0)  # measured minus true
    thigh_extra_mass_kg: ExtraMass = 0.0  # at the COM
    shank_extra_mass_kg: ExtraMass = 0.0

    def muscle_time_constants_s(self, pneumatics: "Pneumatics") -> tuple[float, ...]:
        return self.time_constant_s if self.time_constant_s is not None else (pneumatics.time_constant_s,) * 6

    def muscle_dead_times_s(self, pneumatics: "Pneumatics") -> tuple[float, ...]:
        return self.dead_time_s if self.dead_time_s is not None else (pneumatics.dead_time_s,) * 6


class OrthosisParams(_Strict):
    """Everything that describes one orthosis and its default session settings."""

    schema_version: Literal[1] = 1
    name: Annotated[str, Field(min_length=1, max_length=200)] = "orthosis"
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

    @field_validator("schema_version", mode="before")
    @classmethod
    def _version_is_an_integer(cls, value):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"schema_version must be the integer {SCHEMA_VERSION}, got {value!r}")
        return value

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

        import numpy as np  # local: keep the import of this module light

        geometry = MuscleGeometry.from_params(self)
        problems = _path_problems(self, geometry)
        if problems:
            raise ValueError("; ".join(problems))
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            longest = geometry.longest_paths_in_range(self.joints.hip_rom_rad, self.joints.knee_rom_rad)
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


def _path_problems(params: "OrthosisParams", geometry) -> list[str]:
    """Each muscle must be a real line over the whole range of motion (longer than
    MIN_MUSCLE_LENGTH_M everywhere: an origin on its insertion divides by zero) and must turn
    every joint it spans somewhere in that range (a moment arm above MIN_MOMENT_ARM_M)."""
    import numpy as np  # local: keep the import of this module light

    hip = np.linspace(*params.joints.hip_rom_rad, 41)
    knee = np.linspace(*params.joints.knee_rom_rad, 41)
    hh, kk = np.meshgrid(hip, knee, indexing="ij")
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = geometry.evaluate(hh, kk)
    problems = []
    for index, muscle in enumerate(params.muscles):
        length = g.length_m[..., index]
        j = np.unravel_index(int(np.nanargmin(length)) if np.any(np.isfinite(length)) else 0, length.shape)
        shortest = float(length[j])
        if not shortest >= MIN_MUSCLE_LENGTH_M:
            problems.append(
                f"muscles.{index}: {muscle.name} runs {1000 * shortest:.1f} mm from origin to insertion at hip "
                f"{hh[j]:.3f} rad, knee {kk[j]:.3f} rad (at least {1000 * MIN_MUSCLE_LENGTH_M:g} mm everywhere in "
                f"the range of motion; is the origin on the insertion?)"
            )
            continue
        spans = range(SEGMENTS.index(muscle.origin.segment), SEGMENTS.index(muscle.insertion.segment))
        for joint_index in spans:  # pelvis-thigh: hip (0); thigh-shank: knee (1)
            joint = JOINT_NAMES[joint_index]
            arm = g.moment_arm_hip_m[..., index] if joint == "hip" else g.moment_arm_knee_m[..., index]
            largest = float(np.nanmax(np.abs(arm)))
            if not largest >= MIN_MOMENT_ARM_M:
                problems.append(
                    f"muscles.{index}: {muscle.name} has a {joint} moment arm of at most {1000 * largest:.2f} mm over "
                    f"the range of motion (its line passes through the {joint} joint: it cannot turn it)"
                )
    return problems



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
