"""One device interface for the simulator and the hardware.

The control loop, the session runner and the tests talk to a :class:`Device` and cannot tell a
simulated rig from a real one. A device is opened and closed (also as a context manager); per
control period the loop calls, in order:

    device.advance_to(t_s)      # let the rig reach time t_s (simulator: integrate; hardware: no-op)
    meas = device.read()        # latest sensor values, never blocking
    device.command(p_mpa)       # six regulator commands, already passed by the safety layer

and ``device.vent()`` at any time to drop every regulator to zero pressure. Time pacing is the
loop's job (controller/runtime/loop.py): a simulator driven as fast as possible runs a batch, the same
simulator paced in real time stands in for the rig. A hardware adapter (its own issue) implements
the same methods over its I/O; it must make ``vent`` work even when the loop has failed.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Iterable, Sequence

from typing import NamedTuple


class Measurement(NamedTuple):
    """What a device reports at one control instant."""

    time_s: float
    hip_rad: float
    knee_rad: float
    pressure_mpa: tuple[float, ...] | None = None  # measured regulator outputs, if any


class DeviceError(RuntimeError):
    """The device cannot do what was asked (not open, disconnected, bad command)."""


class Device(ABC):
    kind: str = "device"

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
        """Connect and make ready; regulators vented."""

    @abstractmethod
    def close(self) -> None:
        """Vent and release the device."""

    @abstractmethod
    def advance_to(self, time_s: float) -> None:
        """Let the device reach ``time_s`` of the session (simulators integrate; hardware waits
        for nothing: real time passes by itself)."""

    @abstractmethod
    def read(self) -> Measurement:
        """The latest sensor reading; never blocks."""

    @abstractmethod
    def command(self, pressure_mpa: Sequence[float]) -> None:
        """Send six regulator commands [MPa] (already passed by the safety layer)."""

    @abstractmethod
    def vent(self) -> None:
        """Drop every regulator command to zero now."""

    def describe(self) -> dict:
        return {"kind": self.kind}
