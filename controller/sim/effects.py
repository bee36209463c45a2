"""Effects: the ways a real rig or patient differs from the nominal model.

The simulator's plant accepts a list of effects so that it can play a rig the controller does
not know. The vocabulary is the diagnosis report's (docs/formats: ``diagnosis.json``): each
effect is a cause, where it acts, and one number under the cause's estimate key.

| cause               | where                 | value (estimate key)                          |
|---------------------|-----------------------|-----------------------------------------------|
| pneumatic_lag       | all or a muscle       | time_constant_s (replaces the nominal lag)    |
| pneumatic_delay     | all or a muscle       | delay_s (regulator dead time)                 |
| hysteresis          | all or a muscle       | force_n: half-width, force higher lengthening |
| coulomb_friction    | hip, knee or all      | torque_nm                                     |
| viscous_friction    | hip, knee or all      | damping_nms_per_rad (total, nominal included) |
| extra_mass          | thigh or shank        | mass_kg (point mass at the segment's COM)     |
| passive_stiffness   | hip, knee or all      | stiffness_nm_per_rad (about hanging posture)  |
| sensor_offset       | hip, knee or all      | offset_rad (measured minus true)              |
| muscle_weakness     | a muscle name or all  | force_factor (1 = nominal)                    |
| supply_limit        | all                   | pressure_mpa (regulators cannot exceed it)    |

On the command line an effect is written ``cause[:where]=value``, e.g. ``hysteresis=15``,
``extra_mass:shank=0.5``, ``muscle_weakness:knee_extensor=0.7``.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, model_validator

from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES, flatten_validation_error

from controller.model.effect_forms import (  # noqa: F401  (the effects' forms, re-exported)
    COULOMB_VELOCITY_RAD_S, HYSTERESIS_VELOCITY_M_S, coulomb_torque_nm, hysteresis_force_n,
)

Cause = Literal[
    "pneumatic_lag",
    "pneumatic_delay",
    "hysteresis",
    "coulomb_friction",
    "viscous_friction",
    "extra_mass",
    "passive_stiffness",
    "sensor_offset",
    "muscle_weakness",
    "supply_limit",
]

ESTIMATE_KEYS: dict[str, str] = {
    "pneumatic_lag": "time_constant_s",
    "pneumatic_delay": "delay_s",
    "hysteresis": "force_n",
    "coulomb_friction": "torque_nm",
    "viscous_friction": "damping_nms_per_rad",
    "extra_mass": "mass_kg",
    "passive_stiffness": "stiffness_nm_per_rad",
    "sensor_offset": "offset_rad",
    "muscle_weakness": "force_factor",
    "supply_limit": "pressure_mpa",
}

_MUSCLE_WHERE = ("all",) + MUSCLE_NAMES
_JOINT_WHERE = ("all",) + JOINT_NAMES
ALLOWED_WHERE: dict[str, tuple[str, ...]] = {
    "pneumatic_lag": _MUSCLE_WHERE,
    "pneumatic_delay": _MUSCLE_WHERE,
    "hysteresis": _MUSCLE_WHERE,
    "coulomb_friction": _JOINT_WHERE,
    "viscous_friction": _JOINT_WHERE,
    "extra_mass": ("thigh", "shank"),
    "passive_stiffness": _JOINT_WHERE,
    "sensor_offset": _JOINT_WHERE,
    "muscle_weakness": _MUSCLE_WHERE,
    "supply_limit": ("all",),
}

# (lowest, highest, lowest inclusive) allowed value per cause: physical bounds and, where the
# plant would stop being a plausible rig, a generous sanity bound.
_VALUE_RANGE: dict[str, tuple[float, float, bool]] = {
    "pneumatic_lag": (0.0, 2.0, False),
    "pneumatic_delay": (0.0, 0.5, True),
    "hysteresis": (0.0, 500.0, True),
    "coulomb_friction": (0.0, 20.0, True),
    "viscous_friction": (0.0, 50.0, True),
    "extra_mass": (0.0, 20.0, True),
    "passive_stiffness": (0.0, 500.0, True),
    "sensor_offset": (-0.5, 0.5, True),
    "muscle_weakness": (0.0, 2.0, False),
    "supply_limit": (0.0, 0.5, False),
}


class EffectError(ValueError):
    """An effect that cannot be applied; the message names it and the reason."""


class Effect(BaseModel):
    """One difference between the rig and the nominal model."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cause: Cause
    where: str = "all"
    value: float

    @model_validator(mode="after")
    def _check(self) -> "Effect":
        allowed = ALLOWED_WHERE[self.cause]
        if self.where not in allowed:
            raise ValueError(f"{self.cause} acts on {', '.join(allowed)}; not on '{self.where}'")
        lo, hi, lo_inclusive = _VALUE_RANGE[self.cause]
        key = ESTIMATE_KEYS[self.cause]
        ok = math.isfinite(self.value) and (self.value >= lo if lo_inclusive else self.value > lo) and self.value <= hi
        if not ok:
            bound = "[" if lo_inclusive else "("
            raise ValueError(f"{self.cause} {key} = {self.value} is outside {bound}{lo}, {hi}]")
        return self

    @property
    def estimate_key(self) -> str:
        return ESTIMATE_KEYS[self.cause]

    def spec(self) -> str:
        """The command-line form, ``cause[:where]=value``."""
        where = "" if self.where == "all" else f":{self.where}"
        value = f"{self.value:g}"
        if float(value) != self.value:  # :g keeps 6 digits; the spec must parse back to the value
            value = repr(self.value)
        return f"{self.cause}{where}={value}"


def make_effect(cause: str, where: str, value: float) -> Effect:
    from pydantic import ValidationError

    try:
        return Effect(cause=cause, where=where, value=value)
    except ValidationError as error:
        item = error.errors()[0]
        msg = flatten_validation_error(error)[0].split(": ", 1)[-1]
        if item["loc"] and item["loc"][0] == "cause":
            msg = f"unknown effect '{cause}'; known: {', '.join(ESTIMATE_KEYS)}"
        raise EffectError(msg) from None


def parse_effect(text: str) -> Effect:
    """Parse ``cause[:where]=value`` (the command-line form)."""
    head, sep, value_text = text.partition("=")
    if not sep:
        raise EffectError(f"effect '{text}' is not of the form cause[:where]=value")
    cause, _, where = head.strip().partition(":")
    try:
        value = float(value_text)
    except ValueError:
        raise EffectError(f"effect '{text}': value '{value_text}' is not a number") from None
    return make_effect(cause.strip(), where.strip() or "all", value)


def _targets(effect: Effect) -> tuple[str, ...]:
    """The muscles, joints or segments an effect sets a value for."""
    allowed = ALLOWED_WHERE[effect.cause]
    if effect.where == "all" and len(allowed) > 1:
        return allowed[1:]
    return (effect.where,)


def check_repeats(effects) -> None:
    """The one rule for repetition: a cause sets ONE value per muscle, joint or segment.

    An effect given twice for the same target, directly (``extra_mass:shank=1`` twice) or through
    ``all`` (``hysteresis=10`` and ``hysteresis:hip_flexor=5``), is refused: nothing is summed or
    silently overwritten. Give the value once (the sum, if two masses were meant)."""
    seen: dict[tuple[str, str], Effect] = {}
    for effect in effects:
        for target in _targets(effect):
            first = seen.get((effect.cause, target))
            if first is not None:
                raise EffectError(
                    f"effects {first.spec()} and {effect.spec()} both set {effect.cause} on {target}; "
                    f"give each {effect.cause} value once"
                )
            seen[(effect.cause, target)] = effect


def parse_effects(texts: list[str] | tuple[str, ...]) -> tuple[Effect, ...]:
    """Parse effects (each text may hold several, comma-separated); repeats are refused (check_repeats)."""
    out: list[Effect] = []
    for text in texts:
        for part in text.split(","):
            if part.strip():
                out.append(parse_effect(part.strip()))
    check_repeats(out)
    return tuple(out)
