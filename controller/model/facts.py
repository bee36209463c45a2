"""Facts of the AIRGAIT orthosis that every layer uses, stated once (shared REFERENCE.md).

Muscle order is the log order of FORMATS.md; angles are in the orthosis convention of
docs/conventions.md (th1 = pi/2 is the thigh hanging straight down).
"""

from __future__ import annotations

import math

MUSCLE_NAMES: tuple[str, ...] = (
    "hip_flexor",
    "hip_extensor",
    "knee_flexor",
    "knee_extensor",
    "bi_flexor",
    "bi_extensor",
)
N_MUSCLES = len(MUSCLE_NAMES)
JOINT_NAMES: tuple[str, ...] = ("hip", "knee")
SEGMENTS: tuple[str, ...] = ("pelvis", "thigh", "shank")

HANGING_HIP_RAD = math.pi / 2.0
HANGING_POSTURE_RAD: tuple[float, float] = (HANGING_HIP_RAD, 0.0)  # (hip_rad, knee_rad) at rest

# The paper's sinusoidal test (section 5): hip 1.57 +- 0.4 rad, knee 0.4 +- 0.4 rad.
PAPER_SINE_RAD = {"hip_mean_rad": 1.57, "hip_amplitude_rad": 0.4, "knee_mean_rad": 0.4, "knee_amplitude_rad": 0.4}
DEFAULT_FREQUENCY_HZ = 0.1  # the paper's slow sine: the session default

# The controllers of controller/control/controllers.py, by the names requests and logs use.
CONTROLLER_NAMES: tuple[str, ...] = ("paper", "allocation", "feedback")


def flatten_validation_error(error) -> list[str]:
    """A pydantic ValidationError as 'dotted.field: reason' lines, in the order pydantic found them."""
    parts = []
    for item in error.errors():
        loc = ".".join(str(p) for p in item["loc"])
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            msg = "unknown key (not a parameter of this schema)"
        elif item["type"] == "missing":
            msg = "missing required key"
        elif "input" in item and item["type"] != "value_error" and not isinstance(item["input"], (dict, list, tuple)):
            msg += f" (got {_readable(item['input'])})"
        parts.append(f"{loc}: {msg}" if loc else msg)
    return parts


def _readable(value) -> str:
    """A value as a person typed it, short: numbers to 6 significant digits, what a
    boolean or a string is said plainly, long text cut."""
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, (int, float)):
        if isinstance(value, int) and abs(value) >= 10**16:  # may not even fit a float
            return f"an integer of {len(str(abs(value)))} digits"
        return f"{value:.6g}"
    if isinstance(value, str):
        text = value if len(value) <= 40 else value[:37] + "..."
        return f"the string {text!r}"
    return type(value).__name__
