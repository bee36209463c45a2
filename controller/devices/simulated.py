"""The simulated orthosis behind the device contract (controller/interface/device.py).

Built as a batch device (``realtime=False``: the loop runs it as fast as the computer allows) or
as a real-time one (``realtime=True``: the loop paces itself to the wall clock and the simulator
stands in for the rig). Its clock is the session's: ``advance_to(t)`` integrates the plant to t.

It starts wherever it is told (``initial_state``: angles and velocities, regulators settled at
``initial_pressure_mpa``); by default hanging at rest with the regulators vented, as a real leg
starts. A session on the command line starts it at its reference's first state instead
(controller/runtime/session.py, ``reference_start``).
"""

from __future__ import annotations

from typing import Iterable, Sequence

from controller.interface.device import Device, DeviceError, Measurement
from controller.model.facts import HANGING_POSTURE_RAD
from controller.model.params import OrthosisParams
from controller.sim.effects import Effect
from controller.sim.plant import Plant, PlantModel

REST_STATE: tuple[float, float, float, float] = (*HANGING_POSTURE_RAD, 0.0, 0.0)


class SimulatedDevice(Device):
    """The plant of controller/sim/plant.py behind the device interface."""

    kind = "simulator"
    clock = "session"

    def __init__(
        self,
        params: OrthosisParams,
        control_period_s: float,
        effects: Iterable[Effect] = (),
        seed: int = 0,
        initial_state: Sequence[float] | None = None,
        initial_pressure_mpa: Sequence[float] | None = None,
        realtime: bool = False,
    ) -> None:
        self.params = params
        self.effects = tuple(effects)
        self.seed = int(seed)
        self.realtime = bool(realtime)
        self.model = PlantModel.build(params, self.effects)
        self.plant = Plant(self.model, control_period_s, seed=self.seed)
        self.initial_state = tuple(initial_state) if initial_state is not None else REST_STATE
        if len(self.initial_state) != 4:
            raise ValueError(f"initial_state holds hip, knee angles and velocities (4 values), got {self.initial_state}")
        self.initial_pressure_mpa = tuple(initial_pressure_mpa) if initial_pressure_mpa is not None else None
        self.starts_vented = self.initial_pressure_mpa is None or max(self.initial_pressure_mpa) <= 0.0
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
            "realtime": self.realtime,
            "clock": self.clock,
            "seed": self.seed,
            "effects": [e.spec() for e in self.effects],
            "plant_rate_hz": 1.0 / self.plant.dt_s,
            "integrator": self.model.integrator,
            "initial_state": list(self.initial_state),
        }
