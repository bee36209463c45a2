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
    address: str | None = None,
    device_params=None,
) -> Device:
    """The device a session request names.

    ``simulator``: :class:`~controller.devices.simulated.SimulatedDevice`, batch or real time,
    starting at ``initial_state`` (default: hanging at rest, vented). ``hardware``:
    :class:`~controller.devices.hardware.HardwareDevice`, the rig's I/O module over UDP at
    ``address`` (``host:port``; default: the device parameter file's), with ``device_params``
    (a DeviceParams, a file path, or None for the shipped controller/data/device.toml); it is
    always real time, and the leg starts wherever it is (effects, seed and initial state are the
    rig's business, not the host's).
    """
    if kind == "simulator":
        from controller.devices.simulated import SimulatedDevice

        return SimulatedDevice(params, control_period_s, effects, seed, initial_state=initial_state,
                               initial_pressure_mpa=initial_pressure_mpa, realtime=realtime)
    if kind == "hardware":
        from controller.devices.device_params import DeviceParamsError
        from controller.devices.hardware import HardwareDevice

        try:
            return HardwareDevice(params, control_period_s, device_params=device_params, address=address)
        except (DeviceParamsError, ValueError) as error:
            raise DeviceUnavailable(f"device 'hardware': {error}") from None
    raise DeviceUnavailable(f"unknown device '{kind}'; choose one of {', '.join(DEVICE_KINDS)}")
