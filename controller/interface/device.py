"""One device contract for the simulator and the hardware (standard library only).

The control loop, the session runner and the tests talk to a :class:`Device` and cannot tell a
simulated rig from a real one. A device is opened and closed (also as a context manager); per
control period the loop calls, in order:

    device.advance_to(t_s)      # let the rig reach session time t_s (batch simulator: integrate;
                                # a real-time device: nothing, real time passes by itself)
    meas = device.read()        # latest sensor values, never blocking
    device.command(p_mpa)       # six regulator commands, already passed by the safety layer

and ``device.vent()`` at any time to drop every regulator to zero pressure; a hardware adapter
must make ``vent`` work even when the loop has failed.

What a device declares:

* ``realtime``: True when the device lives in wall-clock time (a rig, or the simulator standing
  in for one). The loop then paces itself to the wall clock; for a batch device (the simulator
  run as fast as possible) it does not wait. The pacing follows from the device, never a flag.
* ``starts_vented``: True when the regulators are vented when a session begins (a rig: the I/O
  module vents on its watchdog and stays vented until reset; a simulator built without initial
  pressures). The session then ramps the muscles' pressures up (the pre-load) before anything moves.
* ``clock``: the clock its measurements are stamped on. ``"session"``: seconds of the session,
  the loop's own time (the simulator: its plant time, driven by ``advance_to``);
  ``"monotonic"``: seconds of the host's ``time.monotonic()`` (a rig, or a device thread).
* every :class:`Measurement` carries its timestamp on that clock and its age when read.

Faults are typed (:class:`DeviceFault` and its kinds); the loop ends a session on any of them as
``aborted``, after a vent, and keeps the fault's kind and message as the reason. A measurement
older than the session's limit is a :class:`StaleMeasurement` fault, never silently reused.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import NamedTuple, Sequence

CLOCKS = ("session", "monotonic")


class Measurement(NamedTuple):
    """What a device reports at one control instant.

    ``time_s`` is when the sample was taken, on the device's clock (``Device.clock``);
    ``age_s`` is how old it was when ``read()`` returned it (same clock). A loop passes the
    controller a measurement stamped on the session's clock.
    """

    time_s: float
    hip_rad: float
    knee_rad: float
    pressure_mpa: tuple[float, ...] | None = None  # measured regulator outputs, if any
    age_s: float = 0.0


class DeviceError(RuntimeError):
    """The device cannot do what was asked (not open, disconnected, bad command)."""


class DeviceUnavailable(DeviceError):
    """A device kind that cannot be built here (not implemented yet, or absent)."""


class DeviceFault(DeviceError):
    """A fault of the rig during a session: the session ends ``aborted`` after a vent.

    ``kind`` is a stable identifier (for meta.json and the server); the message says what.
    """

    kind = "device_fault"

    def __init__(self, message: str) -> None:
        super().__init__(message)

    @property
    def reason(self) -> str:
        return f"device fault ({self.kind}): {self}"


class LinkLost(DeviceFault):
    """The connection to the rig (bus, socket, device thread) is gone."""

    kind = "link_lost"


class SensorOutOfRange(DeviceFault):
    """A sensor reads a value it cannot physically read (NaN, beyond its range)."""

    kind = "sensor_out_of_range"


class StuckSensor(DeviceFault):
    """A sensor's reading does not change while the leg is being moved."""

    kind = "stuck_sensor"


class StaleMeasurement(DeviceFault):
    """The latest measurement is older than the allowed age."""

    kind = "stale_measurement"


class DeviceReportedFault(DeviceFault):
    """The rig itself reports a fault (supply pressure lost, a regulator error, ...)."""

    kind = "device_reported"


FAULT_KINDS: tuple[str, ...] = tuple(c.kind for c in (DeviceFault, LinkLost, SensorOutOfRange, StuckSensor,
                                                      StaleMeasurement, DeviceReportedFault))


def check_measurement(meas: Measurement, max_age_s: float | None,
                      sensor_range_rad: Sequence[tuple[float, float]] | None = None) -> None:
    """Raise the typed fault a measurement shows, if any: stale, or a reading out of range.

    ``sensor_range_rad``: per joint (hip, knee), what the sensor can read; a reading outside it
    (or not a finite number) is a sensor fault, not a posture.
    """
    age = meas.age_s
    if not (isinstance(age, (int, float)) and math.isfinite(age)):
        raise StaleMeasurement(f"measurement age is {age!r}, not a number of seconds")
    if max_age_s is not None and age > max_age_s:
        raise StaleMeasurement(f"latest measurement is {age * 1000:.1f} ms old (limit {max_age_s * 1000:.1f} ms)")
    for name, value, lim in zip(("hip", "knee"), (meas.hip_rad, meas.knee_rad),
                                sensor_range_rad or ((-math.inf, math.inf),) * 2):
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise SensorOutOfRange(f"{name} sensor reads {value!r}")
        if not lim[0] <= value <= lim[1]:
            raise SensorOutOfRange(f"{name} sensor reads {value:.3f} rad, outside what it can read "
                                   f"[{lim[0]:.3f}, {lim[1]:.3f}] rad")


class Device(ABC):
    kind: str = "device"
    realtime: bool = False
    starts_vented: bool = False
    clock: str = "session"

    def __enter__(self) -> "Device":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.vent()
        finally:
            self.close()

    @abstractmethod
    def open(self) -> None:
        """Connect and make ready; regulators vented (or, for a simulator, as it was built)."""

    @abstractmethod
    def close(self) -> None:
        """Vent and release the device."""

    @abstractmethod
    def advance_to(self, time_s: float) -> None:
        """Let the device reach ``time_s`` of the session (a batch simulator integrates; a
        real-time device waits for nothing: real time passes by itself)."""

    @abstractmethod
    def read(self) -> Measurement:
        """The latest sensor reading; never blocks. May raise a :class:`DeviceFault`."""

    @abstractmethod
    def command(self, pressure_mpa: Sequence[float]) -> None:
        """Send six regulator commands [MPa] (already passed by the safety layer)."""

    @abstractmethod
    def vent(self) -> None:
        """Drop every regulator command to zero now."""

    @property
    def sensor_range_rad(self) -> tuple[tuple[float, float], tuple[float, float]] | None:
        """What the angle sensors can read, per joint (None: any finite number)."""
        return None

    @property
    def rest_criterion(self) -> tuple[float, float] | None:
        """(window_s, spread_rad): before a session, the leg rests when each joint stays within
        spread_rad over the last window_s (a rig's device file says; None: the session's default)."""
        return None

    def link_summary(self) -> dict | None:
        """The link to the device, for a live display: None for a device without one (a simulator).
        A device with a link returns LINK_SUMMARY_KEYS (connected, round trip p50/p99 [ms], state
        and command loss fractions, age of the latest state [ms]); it must be cheap and never
        block: the loop thread calls it a few times a second."""
        return None

    def describe(self) -> dict:
        return {"kind": self.kind, "realtime": self.realtime, "clock": self.clock}


LINK_SUMMARY_KEYS: tuple[str, ...] = ("connected", "rtt_ms", "rtt_p99_ms", "state_loss", "command_loss",
                                      "state_age_ms")
