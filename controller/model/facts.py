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

# The cycle a session may ask for: a sine's or square's frequency, a recorded walk's replay
# period. From a 100 s sweep (slower than any gait training or range-of-motion assessment) to a
# 10 Hz sanity bound (the feasibility check refuses what the muscles cannot follow, ~3-4 Hz).
# Outside it the numbers stop meaning anything: a subnormal frequency has an infinite period.
MIN_FREQUENCY_HZ = 0.01
MAX_FREQUENCY_HZ = 10.0
MIN_CYCLE_PERIOD_S = 1.0 / MAX_FREQUENCY_HZ
MAX_CYCLE_PERIOD_S = 1.0 / MIN_FREQUENCY_HZ
# What a trajectory itself accepts (the command line's research use: a 100 Hz sine is refused by
# the feasibility check, which says why): up to 1 kHz, the fastest control rate supported; beyond
# it a reference's samples mean nothing, and at ~1e300 Hz its numbers overflow.
MAX_SIGNAL_FREQUENCY_HZ = 1000.0
# A square's shaped transition: below 1 ms its acceleration (~5.8 x step / transition^2) is beyond
# any muscle (the feasibility check refuses it), and below ~1e-103 s its cube underflows to zero.
MIN_TRANSITION_S = 1e-3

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
