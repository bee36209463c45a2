"""Devices behind the contract of controller/interface/device.py, built by :func:`make_device`."""

from __future__ import annotations

from typing import Iterable, Literal, Sequence

from controller.interface.device import Device, DeviceUnavailable
from controller.model.params import OrthosisParams

DEVICE_KINDS: tuple[str, ...] = ("simulator", "hardware")
DeviceKind = Literal["simulator", "hardware"]


def make_device(
    kind: str,
    params: OrthosisParams,
    control_period_s: float,
    *,
    effects: Iterable = (),
    seed: int = 0,
    realtime: bool = False,
    initial_state: Sequence[float] | None = None,
    initial_pressure_mpa: Sequence[float] | None = None,
) -> Device:
    """The device a session request names.

    ``simulator``: :class:`~controller.devices.simulated.SimulatedDevice`, batch or real time,
    starting at ``initial_state`` (default: hanging at rest, vented). ``hardware``: not
    available yet (raises :class:`DeviceUnavailable` with one line).
    """
    if kind == "simulator":
        from controller.devices.simulated import SimulatedDevice

        return SimulatedDevice(params, control_period_s, effects, seed, initial_state=initial_state,
                               initial_pressure_mpa=initial_pressure_mpa, realtime=realtime)
    if kind == "hardware":
        raise DeviceUnavailable("device 'hardware' is not available yet (its adapter is the next issue); "
                                "use device 'simulator'")
    raise DeviceUnavailable(f"unknown device '{kind}'; choose one of {', '.join(DEVICE_KINDS)}")
