"""The session worker wraps its device to time the first vent at the device; the wrapper must be
the device in every other respect (what the session plans from: whether it starts vented, what
its sensors can read, its clock, its link)."""

from __future__ import annotations

import inspect

import pytest

from controller.devices import make_device
from controller.interface.device import Device
from controller.model.params import default_params
from controller.runtime.worker import _vent_probe

CONTRACT = [name for name, _ in inspect.getmembers(Device) if not name.startswith("_")
            and not inspect.isfunction(getattr(Device, name))]  # kind, realtime, clock, starts_vented, sensor_range_rad


@pytest.mark.parametrize("kind", ["simulator", "hardware"])
def test_the_worker_s_device_wrapper_is_the_device_but_for_timing_its_vent(kind):
    device = make_device(kind, default_params(), 0.005, **({"address": "127.0.0.1:9"} if kind == "hardware" else {}))
    vents = []
    probe = _vent_probe(device, lambda: vents.append(1))
    assert {"kind", "realtime", "clock", "starts_vented", "sensor_range_rad"} <= set(CONTRACT)
    for name in CONTRACT:
        assert getattr(probe, name) == getattr(device, name), name
    assert probe.describe() == device.describe()
    assert probe.link_summary() == device.link_summary() or kind == "hardware"  # a rig's ages move
    if kind == "hardware":
        assert probe.starts_vented and probe.sensor_range_rad is not None
        assert probe.link_state()["address"] == "127.0.0.1:9"  # the rig's own reporting passes through
    probe.vent()
    assert vents == [1]
