"""The simulated orthosis behind the device interface (controller/interface/device.py)."""

from __future__ import annotations

import math
from typing import Iterable, Sequence

from controller.interface.device import Measurement
from controller.interface.device import Device, DeviceError
from controller.model.facts import HANGING_POSTURE_RAD
from controller.model.params import OrthosisParams
from controller.sim.effects import Effect
from controller.sim.plant import Plant, PlantModel


class SimulatedDevice(Device):
    """The plant of controller/sim/plant.py behind the device interface."""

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
        self.initial_state = tuple(initial_state) if initial_state is not None else (*HANGING_POSTURE_RAD, 0.0, 0.0)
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
