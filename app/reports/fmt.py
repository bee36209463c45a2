"""Numbers as a report prints them: always with their unit, angles also in clinical degrees.

Orthosis angles (docs/conventions.md): ``hip_rad`` is th1, the thigh's absolute angle (pi/2 hangs
straight down, increasing = extension); ``knee_rad`` is th2 (positive = flexion). Clinical flexion
is ``pi/2 - th1`` for the hip and ``th2`` for the knee, so a hip range [a, b] in th1 is the flexion
range [90 - deg(b), 90 - deg(a)]. Every function takes ``None`` (a number the files did not hold)
and gives a dash, never "nan".
"""

from __future__ import annotations

import math
from typing import Any

from controller.model.facts import HANGING_HIP_RAD

DASH = "\u2014"
DEG = "\u00b0"


def finite(value: Any) -> float | None:
    """A finite float, or None for anything else (bools, text, NaN, missing)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def number(value: Any, unit: str = "", digits: int = 3) -> str:
    """``value`` with ``digits`` significant digits (at least the units digit) and its unit."""
    x = finite(value)
    if x is None:
        return DASH
    if x == 0:
        text = "0"
    else:
        decimals = max(0, digits - 1 - int(math.floor(math.log10(abs(x)))))
        text = f"{x:.{decimals}f}"
    return f"{text} {unit}".rstrip() if unit else text


def fixed(value: Any, decimals: int, unit: str = "") -> str:
    x = finite(value)
    if x is None:
        return DASH
    text = f"{x:.{decimals}f}"
    return f"{text} {unit}" if unit else text


def seconds(value: Any) -> str:
    return fixed(value, 2, "s")


def clinical_deg(joint: str, angle_rad: Any) -> float | None:
    """The clinical flexion angle [deg] of an orthosis angle [rad] (hip: pi/2 - th1; knee: th2)."""
    x = finite(angle_rad)
    if x is None:
        return None
    return math.degrees(HANGING_HIP_RAD - x) if joint == "hip" else math.degrees(x)


def angle(joint: str, angle_rad: Any) -> str:
    """An orthosis angle and its clinical flexion: ``1.570 rad (hip flexion 0.0°)``."""
    x = finite(angle_rad)
    if x is None:
        return DASH
    return f"{x:.3f} rad ({joint} flexion {clinical_deg(joint, x):.1f}{DEG})"


def angle_range(joint: str, pair: Any) -> str:
    """A range [lo, hi] of orthosis angles, and the clinical flexion range it is."""
    if not isinstance(pair, (list, tuple)) or len(pair) != 2 or None in (finite(pair[0]), finite(pair[1])):
        return DASH
    lo, hi = float(pair[0]), float(pair[1])
    a, b = sorted((clinical_deg(joint, lo), clinical_deg(joint, hi)))
    return f"{lo:.3f} .. {hi:.3f} rad (flexion {a:.1f} .. {b:.1f}{DEG})"


def angle_error(value_rad: Any) -> str:
    """An angle difference (an error, an amplitude): mrad and degrees, ``12.1 mrad (0.69°)``."""
    x = finite(value_rad)
    if x is None:
        return DASH
    return f"{1000 * x:.1f} mrad ({math.degrees(x):.2f}{DEG})"


def millimetres(value_m: Any) -> str:
    x = finite(value_m)
    return DASH if x is None else f"{1000 * x:.1f} mm"


def milliseconds(value_s: Any) -> str:
    x = finite(value_s)
    return DASH if x is None else f"{1000 * x:.0f} ms"


def percent(fraction: Any, decimals: int = 1) -> str:
    x = finite(fraction)
    return DASH if x is None else f"{100 * x:.{decimals}f} %"


# Quantity suffixes of the diagnosis's estimate keys and the adjustments' fields, and how each
# prints (docs/formats.md: cause ids and their estimate keys).
_SUFFIX_UNITS: tuple[tuple[str, str], ...] = (
    ("_nms_per_rad", "N\u00b7m\u00b7s/rad"), ("_nm_per_rad", "N\u00b7m/rad"), ("_nm", "N\u00b7m"), ("_kg", "kg"),
    ("_mpa", "MPa"), ("_n", "N"), ("_hz", "Hz"), ("_s", "s"), ("_m", "m"),
)


def quantity(key: str, value: Any) -> str:
    """A value named by a key with a unit suffix (``mass_kg``, ``offset_rad``, ``force_factor``)."""
    if key.endswith("_rad") and not key.endswith("_per_rad"):
        return angle_error(value)
    if key.endswith("_fraction"):
        return percent(value, 0)
    if key.endswith("_factor"):
        x = finite(value)
        return DASH if x is None else f"\u00d7 {x:.3f}"
    if key.endswith("_s") and finite(value) is not None and abs(finite(value)) < 1:
        return number(1000 * finite(value), "ms", 4)
    for suffix, unit in _SUFFIX_UNITS:
        if key.endswith(suffix):
            return number(value, unit, 4)
    return number(value, "", 4)


def quantity_name(key: str) -> str:
    """The key without its unit suffix, in words: ``time_constant_s`` -> ``time constant``."""
    for suffix in ("_nms_per_rad", "_nm_per_rad", "_fraction", "_rad", "_nm", "_kg", "_mpa", "_hz", "_n", "_s", "_m"):
        if key.endswith(suffix):
            key = key[: -len(suffix)]
            break
    return key.replace("_", " ")


def clock(iso: Any) -> str:
    """An ISO 8601 time as ``2026-12-20 10:31:05 UTC`` (text that is not a time is printed as is)."""
    if not isinstance(iso, str) or not iso:
        return DASH
    import datetime as _dt

    try:
        when = _dt.datetime.fromisoformat(iso)
    except ValueError:
        return iso
    if when.tzinfo is not None:
        when = when.astimezone(_dt.timezone.utc)
        return when.strftime("%Y-%m-%d %H:%M:%S UTC")
    return when.strftime("%Y-%m-%d %H:%M:%S")
