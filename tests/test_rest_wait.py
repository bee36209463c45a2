"""Before a rig's session: the wait for the leg to rest (session.wait_for_rest), on a device whose
leg the test moves (a decaying swing on the computer's clock, read as a rig is read)."""

from __future__ import annotations

import math
import threading
import time

from controller.interface.device import Device, Measurement
from controller.runtime.session import REST_SPREAD_RAD, REST_WINDOW_S, wait_for_rest

PERIOD_S = 0.005


class SwingingLeg(Device):
    """A hanging leg swinging with amplitude a0 e^(-t/tau), period 1.5 s; nothing is commanded."""

    kind = "hardware"
    realtime = True
    starts_vented = True
    clock = "monotonic"

    def __init__(self, a0_rad: float, tau_s: float) -> None:
        self.a0, self.tau, self.t0 = a0_rad, tau_s, time.monotonic()
        self.commands = 0

    def amplitude(self, t: float) -> float:
        return self.a0 * math.exp(-(t - self.t0) / self.tau) if self.tau > 0 else self.a0

    def read(self) -> Measurement:
        now = time.monotonic()
        x = self.amplitude(now) * math.sin(2 * math.pi * (now - self.t0) / 1.5)
        return Measurement(now, math.pi / 2 + x, max(0.0, x), (0.0,) * 6, age_s=0.0)

    def command(self, pressure_mpa) -> None:
        self.commands += 1

    def open(self) -> None: ...
    def close(self) -> None: ...
    def advance_to(self, time_s: float) -> None: ...
    def vent(self) -> None: ...


def test_a_still_leg_rests_after_one_window():
    early, waited = wait_for_rest(SwingingLeg(0.0, 1.0), PERIOD_S, 5.0)
    assert early is None and REST_WINDOW_S - 2 * PERIOD_S <= waited < REST_WINDOW_S + 0.5


def test_a_decaying_swing_rests_once_its_swing_is_below_the_spread():
    leg = SwingingLeg(0.2, 1.0)  # 0.2 rad, decaying with 1 s
    early, waited = wait_for_rest(leg, PERIOD_S, 10.0)
    assert early is None and leg.commands == 0
    # at rest the swing (peak to peak 2a) is within the spread, give or take the window's decay
    assert 2 * leg.amplitude(leg.t0 + waited) <= REST_SPREAD_RAD * math.exp(REST_WINDOW_S / 1.0)
    # ... and it was not taken for rest much later than that (the sampled window needs a period or so)
    t_rest = math.log(2 * 0.2 / REST_SPREAD_RAD)  # when 2 a(t) reaches the spread
    assert waited <= t_rest + 1.5 + 0.5


def test_a_leg_that_keeps_swinging_ends_it_aborted_naming_the_motion():
    early, waited = wait_for_rest(SwingingLeg(0.1, 0.0), PERIOD_S, 1.0)
    assert early.ended == "aborted" and early.fault == "not_at_rest" and early.periods == 0
    assert "did not come to rest within 1 s" in early.reason and "hip moved" in early.reason
    assert 1.0 <= waited < 2.0


def test_a_stop_while_waiting_ends_it_stopped():
    stop = threading.Event()
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    early, waited = wait_for_rest(SwingingLeg(0.1, 0.0), PERIOD_S, 10.0, stop=stop)
    assert early.ended == "stopped" and early.periods == 0
    assert time.monotonic() - t0 < 1.0  # at once, not at the end of the wait


def test_the_rest_criterion_is_the_rig_s_own_from_its_device_file():
    from controller.devices import make_device
    from controller.devices.device_params import DeviceParams, load_device_params
    from controller.model.params import default_params

    dp = load_device_params()
    assert make_device("hardware", default_params(), PERIOD_S, address="127.0.0.1:9").rest_criterion == (
        dp.supervision.rest_window_s, dp.supervision.rest_spread_rad) == (REST_WINDOW_S, REST_SPREAD_RAD)
    noisy = DeviceParams.model_validate({**dp.model_dump(), "supervision": {
        **dp.supervision.model_dump(), "rest_window_s": 0.3, "rest_spread_rad": 0.25}})
    rig = make_device("hardware", default_params(), PERIOD_S, address="127.0.0.1:9", device_params=noisy)
    assert rig.rest_criterion == (0.3, 0.25)

    class NoisyLeg(SwingingLeg):  # a swing of 0.1 rad is within this rig's 0.25 rad: at rest
        rest_criterion = (0.3, 0.25)

    early, waited = wait_for_rest(NoisyLeg(0.1, 0.0), PERIOD_S, 5.0)
    assert early is None and waited < 0.3 + 0.5
    early, _ = wait_for_rest(SwingingLeg(0.1, 0.0), PERIOD_S, 1.0)  # the default: still swinging
    assert early is not None and early.fault == "not_at_rest" and "within 0.02 rad" in early.reason
