"""The one safety layer between any controller and the muscles.

Every command a controller produces passes :meth:`SafetyLayer.filter` before it reaches a device:

* a NaN or infinite pressure (or a command of the wrong size) vents every muscle and stops the
  run: a controller that produces one is broken;
* pressures are clipped to the commanded range [pressure_min_mpa, pressure_max_mpa] (0..0.5 MPa);
* a NaN or infinite measured angle (a sensor fault) stops the run and vents;
* a measured angle beyond the software range of motion by more than ``rom_tolerance_rad`` for
  longer than ``rom_debounce_s`` (default 0: at once) stops the run and vents. The tolerance
  band exists because references may touch a limit (the paper's knee sine reaches 0 rad):
  potentiometer noise (2 mrad) and a small tracking error there must not stop a session, while a
  leg that really leaves the range does. Keep limit + tolerance inside the hard end stops.

Once stopped, the layer stays stopped: every later call returns vented pressures. Defaults fail
safe: a new layer vents until it has seen a valid measurement and command.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

from controller.model.facts import JOINT_NAMES, MUSCLE_NAMES, N_MUSCLES
from controller.model.params import OrthosisParams

VENTED: tuple[float, ...] = (0.0,) * N_MUSCLES


def _float_or_nan(value) -> float:
    """A reading as a float; NaN (a fault) when it is not a number at all."""
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan


class SafetyVerdict(NamedTuple):
    pressure_mpa: tuple[float, ...]  # what may be sent
    stop: bool  # the run must end now (pressures are vented)
    reason: str | None  # why it stopped, for the log and the operator
    clipped: bool  # a command was outside the pressure range and was clipped


class SafetyLayer:
    def __init__(self, params: OrthosisParams) -> None:
        self.pressure_min_mpa = params.pneumatics.pressure_min_mpa
        self.pressure_max_mpa = params.pneumatics.pressure_max_mpa
        self.rom_rad = params.joints.rom_rad
        self.tolerance_rad = params.safety.rom_tolerance_rad
        self.debounce_s = params.safety.rom_debounce_s
        self.reset()

    def reset(self) -> None:
        self.stopped = False
        self.reason: str | None = None
        self._outside_since: list[float | None] = [None, None]
        self.clip_count = 0

    def _stop(self, reason: str) -> SafetyVerdict:
        if not self.stopped:
            self.stopped, self.reason = True, reason
        return SafetyVerdict(VENTED, True, self.reason, False)

    def vent(self, reason: str = "stop requested") -> SafetyVerdict:
        """Stop now and vent (the operator's stop, a fault elsewhere, the end of a session)."""
        return self._stop(reason)

    def check_measurement(self, time_s: float, angles_rad: Sequence[float]) -> str | None:
        """The reason to stop for a measurement, or None. Updates the debounce timers."""
        time_s = _float_or_nan(time_s)
        try:
            readings = list(angles_rad)
        except TypeError:
            return f"sensor fault: measurement {angles_rad!r} is not a list of joint angles"
        if len(readings) != len(self.rom_rad):
            return f"sensor fault: {len(readings)} joint angles measured, expected {len(self.rom_rad)}"
        for j, (reading, (lo, hi)) in enumerate(zip(readings, self.rom_rad)):
            name = JOINT_NAMES[j]
            angle = _float_or_nan(reading)
            if not math.isfinite(angle):
                return f"{name} sensor fault: reading is {reading!r}"
            excess = lo - angle if angle < lo else angle - hi
            if excess <= self.tolerance_rad:
                self._outside_since[j] = None
                continue
            since = self._outside_since[j]
            if since is None:
                self._outside_since[j] = since = time_s
            if not time_s - since < self.debounce_s:  # a NaN time cannot prove a short excursion
                return (f"{name} angle {angle:.3f} rad outside the range of motion [{lo:.3f}, {hi:.3f}] rad "
                        f"by {excess:.3f} rad (tolerance {self.tolerance_rad} rad) at t = {time_s:.3f} s")
        return None

    def filter(self, time_s: float, angles_rad: Sequence[float], pressure_mpa: Sequence[float]) -> SafetyVerdict:
        """Make a controller's command safe to send, given the measurement it was made from."""
        if self.stopped:
            return SafetyVerdict(VENTED, True, self.reason, False)
        time_s = _float_or_nan(time_s)
        reason = self.check_measurement(time_s, angles_rad)
        if reason is not None:
            return self._stop(reason)
        try:
            values = [float(p) for p in pressure_mpa]
        except (TypeError, ValueError, OverflowError):
            return self._stop(f"controller produced a non-numeric command at t = {time_s:.3f} s")
        if len(values) != N_MUSCLES:
            return self._stop(f"controller produced {len(values)} pressures, expected {N_MUSCLES}")
        lo, hi = self.pressure_min_mpa, self.pressure_max_mpa
        out = []
        clipped = False
        for i, p in enumerate(values):
            if not math.isfinite(p):
                return self._stop(f"controller produced {p} MPa for {MUSCLE_NAMES[i]} at t = {time_s:.3f} s")
            if p < lo:
                p, clipped = lo, True
            elif p > hi:
                p, clipped = hi, True
            out.append(p)
        if clipped:
            self.clip_count += 1
        return SafetyVerdict(tuple(out), False, None, clipped)
