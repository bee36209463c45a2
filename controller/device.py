"""One device interface for the simulator and the hardware.

The control loop, the session runner and the tests talk to a :class:`Device` and cannot tell a
simulated rig from a real one. A device is opened and closed (also as a context manager); per
control period the loop calls, in order:

    device.advance_to(t_s)      # let the rig reach time t_s (simulator: integrate; hardware: no-op)
    meas = device.read()        # latest sensor values, never blocking
    device.command(p_mpa)       # six regulator commands, already passed by the safety layer

and ``device.vent()`` at any time to drop every regulator to zero pressure. Time pacing is the
loop's job (controller/loop.py): a simulator driven as fast as possible runs a batch, the same
simulator paced in real time stands in for the rig. A hardware adapter (its own issue) implements
the same methods over its I/O; it must make ``vent`` work even when the loop has failed.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Iterable, Sequence

from controller.control import Measurement
from controller.effects import Effect
from controller.params import OrthosisParams
from controller.plant import Plant, PlantModel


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


class SimulatedDevice(Device):
    """The plant of controller/plant.py behind the device interface."""

    kind = "simulator"

    def __init__(
        self,
        params: OrthosisParams,
        control_period_s: float,
        effects: Iterable[Effect] = (),
        seed: int = 0,
        initial_state: Sequence[float] | None = None,
        initial_pressure_mpa: Sequence[float] | None = None,
    ) -> None:
        self.params = params
        self.effects = tuple(effects)
        self.seed = int(seed)
        self.model = PlantModel.build(params, self.effects)
        self.plant = Plant(self.model, control_period_s, seed=self.seed)
        self.initial_state = tuple(initial_state) if initial_state is not None else (math.pi / 2.0, 0.0, 0.0, 0.0)
        self.initial_pressure_mpa = tuple(initial_pressure_mpa) if initial_pressure_mpa is not None else None
        self._open = False

    def open(self) -> None:
        self.plant.reset(*self.initial_state, pressure_mpa=self.initial_pressure_mpa)
        self._open = True

    def close(self) -> None:
        if self._open:
            self.plant.vent()
        self._open = False

    def _require_open(self) -> None:
        if not self._open:
            raise DeviceError("simulated device is not open")

    def advance_to(self, time_s: float) -> None:
        self._require_open()
        self.plant.advance_to(time_s)

    def read(self) -> Measurement:
        self._require_open()
        hip, knee = self.plant.sense()
        return Measurement(self.plant.time_s, hip, knee, tuple(self.plant.state.pressure_mpa))

    def command(self, pressure_mpa: Sequence[float]) -> None:
        self._require_open()
        self.plant.command(pressure_mpa)

    def vent(self) -> None:
        if self._open:
            self.plant.vent()

    def describe(self) -> dict:
        return {
            "kind": self.kind,
            "seed": self.seed,
            "effects": [e.spec() for e in self.effects],
            "plant_rate_hz": 1.0 / self.plant.dt_s,
            "integrator": self.model.integrator,
        }
