"""Control loop, pacing, device interface and session runner (controller/runtime/loop.py, device.py, session.py).

The plant is the real simulator behind the real SimulatedDevice; controllers are the real ones.
Nothing here asserts on wall-clock time: pacing is checked with an injected fake clock.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from controller.control.controllers import ControlOutput, make_controller
from controller.devices.simulated import SimulatedDevice
from controller.interface.device import DeviceError
from controller.runtime.logs import LOG_COLUMNS, LogWriter, read_log
from controller.runtime.loop import ControlLoop, FastPacer, RealTimePacer
from controller.model.orthosis import OrthosisModel
from controller.model.facts import MUSCLE_NAMES
from controller.control.safety import SafetyLayer
from controller.runtime.session import SessionConfig, SessionError, TrajectorySpec, run_session, session_device
from controller.control.trajectories import SineTrajectory

ZEROS = (0.0,) * 6
HIP_ROM = (math.pi / 2 - 0.6, math.pi / 2 + 0.6)  # REFERENCE.md software limits
KNEE_ROM = (0.0, 1.25)
P_CMD = [f"p_cmd_{m}_mpa" for m in MUSCLE_NAMES]
POLL_TIMEOUT_S = 60.0  # generous time-outs for functional checks, never timing assertions


@pytest.fixture(scope="module")
def model(params):
    return OrthosisModel.from_params(params)


class RecordingDevice(SimulatedDevice):
    """The real simulator, recording every command and vent it receives."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.commands: list[tuple[float, ...]] = []
        self.vents = 0

    def command(self, pressure_mpa) -> None:
        self.commands.append(tuple(pressure_mpa))
        super().command(pressure_mpa)

    def vent(self) -> None:
        self.vents += 1
        super().vent()


class FailingDevice(RecordingDevice):
    """Loses its connection at a given session time."""

    def __init__(self, *args, fail_at_s: float, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fail_at_s = fail_at_s

    def advance_to(self, time_s: float) -> None:
        if time_s >= self.fail_at_s:
            raise DeviceError("regulator bus disconnected")
        super().advance_to(time_s)


def _device(params, traj, rate_hz, cls=RecordingDevice, seed=0, **kwargs):
    r0 = traj.sample(0.0)
    return cls(params, 1.0 / rate_hz, seed=seed,
               initial_state=(r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s), **kwargs)


def _run(params, model, traj, rate_hz=200.0, duration_s=1.0, controller=None, device=None, log=None,
         observer=None, stop=None, pacer=None):
    controller = controller or make_controller("paper", model, traj)
    device = device or _device(params, traj, rate_hz)
    samples = []

    def observe(sample):
        samples.append(sample)
        if observer is not None:
            observer(sample)

    loop = ControlLoop(device, controller, traj, SafetyLayer(params), rate_hz, duration_s,
                       pacer=pacer, log=log, observer=observe, stop=stop)
    with device:
        result = loop.run()
    return result, samples, device


def _regulators_vented(device: SimulatedDevice) -> bool:
    return list(device.plant._command) == [0.0] * 6


def _pressures_after(device: SimulatedDevice, seconds: float) -> list[float]:
    """Let the (closed) rig's regulators settle for a while, reading the plant directly."""
    plant = device.plant
    plant.advance_to(plant.time_s + seconds)
    return list(plant.state.pressure_mpa)


SINE = SineTrajectory(0.5)


# ------------------------------------------------------------------ running to the end
@pytest.mark.parametrize("rate_hz,duration_s", [(200.0, 1.0), (500.0, 0.5), (1000.0, 0.25), (200.0, 0.123)])
def test_a_loop_runs_rate_times_duration_plus_one_periods_and_completes(params, model, tmp_path, rate_hz, duration_s):
    log = LogWriter(tmp_path / "log.csv")
    result, samples, device = _run(params, model, SINE, rate_hz, duration_s, log=log)
    log.close()
    n = int(math.floor(rate_hz * duration_s + 1e-9)) + 1
    assert result.ended == "completed" and result.reason is None
    assert result.periods == n == len(samples)
    np.testing.assert_allclose([s.time_s for s in samples], np.arange(n) / rate_hz, rtol=0, atol=1e-12)
    assert len(read_log(tmp_path / "log.csv")) == n
    # Every command sent was a safe one, and the rig is vented at the end.
    assert all(len(c) == 6 and all(0.0 <= p <= 0.5 for p in c) for c in device.commands)
    assert device.commands[-1] == ZEROS and _regulators_vented(device)
    assert max(_pressures_after(device, 1.0)) < 1e-6


def test_the_sample_sent_is_what_the_safety_layer_passed(params, model):
    result, samples, device = _run(params, model, SINE, 200.0, 0.5)
    sent = device.commands[: len(samples)]
    assert [s.pressure_mpa for s in samples] == sent
    # The paper's sine needs no clipping, so the controller's own output went to the muscles.
    assert result.safety_clips == 0
    assert all(s.pressure_mpa == tuple(s.output.pressure_mpa) for s in samples)


def test_the_paper_sine_touching_the_knee_limit_completes(params, tmp_path):
    # Knee 0.4 +- 0.4 rad reaches 0 rad; sensor noise and tracking error take the reading below.
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=1.0), duration_s=2.0)
    result = run_session(config, tmp_path)
    assert result.loop.ended == "completed"
    knee = read_log(result.folder)["knee_rad"]
    assert knee.min() < KNEE_ROM[0]
    assert knee.min() > KNEE_ROM[0] - params.safety.rom_tolerance_rad


# ------------------------------------------------------------------ stopping
@pytest.mark.parametrize("k", [0, 1, 37, 199])
def test_a_stop_set_at_sample_k_ends_stopped_after_k_plus_1_samples_and_vents(params, model, tmp_path, k):
    stop = threading.Event()

    def observer(sample):
        if len(seen) == k:
            stop.set()
        seen.append(sample)

    seen: list = []
    log = LogWriter(tmp_path / "log.csv")
    result, samples, device = _run(params, model, SINE, 200.0, 2.0, log=log, observer=observer, stop=stop)
    log.close()
    assert result.ended == "stopped"
    assert result.periods == k + 1 == len(samples)
    assert len(read_log(tmp_path / "log.csv")) == k + 1
    assert device.commands[-1] == ZEROS and device.vents >= 1
    assert _regulators_vented(device)
    assert max(_pressures_after(device, 1.0)) < 1e-6


def test_a_stop_set_before_the_run_sends_no_pressure(params, model):
    stop = threading.Event()
    stop.set()
    result, samples, device = _run(params, model, SINE, stop=stop)
    assert result.ended == "stopped" and result.periods == 0 and samples == []
    assert all(c == ZEROS for c in device.commands)
    assert _regulators_vented(device)


# ------------------------------------------------------------------ aborting
class _PaperThatFails:
    """The real paper controller, failing in a chosen way from sample ``at``."""

    def __init__(self, model, traj, at, how):
        self.inner = make_controller("paper", model, traj)
        self.at, self.how, self.calls = at, how, 0

    def reset(self):
        self.inner.reset()
        self.calls = 0

    def step(self, ref, meas):
        out = self.inner.step(ref, meas)
        k, self.calls = self.calls, self.calls + 1
        if k < self.at:
            return out
        if self.how == "raise":
            raise RuntimeError(f"solver diverged at sample {k}")
        p = list(out.pressure_mpa)
        p[MUSCLE_NAMES.index("bi_flexor")] = math.nan
        return ControlOutput(tuple(p), out.force_n, out.flags, out.tau_ref_nm)


@pytest.mark.parametrize("at", [0, 25])
def test_a_controller_that_raises_aborts_naming_the_exception_and_vents(params, model, at):
    ctrl = _PaperThatFails(model, SINE, at, "raise")
    result, samples, device = _run(params, model, SINE, controller=ctrl)
    assert result.ended == "aborted"
    assert "RuntimeError" in result.reason and "solver diverged" in result.reason
    assert len(samples) == at == result.periods  # the failed period produced no sample
    assert device.commands[-1] == ZEROS and _regulators_vented(device)
    assert max(_pressures_after(device, 1.0)) < 1e-6


@pytest.mark.parametrize("at", [0, 25])
def test_a_controller_returning_nan_is_aborted_by_safety_and_the_device_never_sees_nan(params, model, tmp_path, at):
    ctrl = _PaperThatFails(model, SINE, at, "nan")
    log = LogWriter(tmp_path / "log.csv")
    result, samples, device = _run(params, model, SINE, controller=ctrl, log=log)
    log.close()
    assert result.ended == "aborted"
    assert "bi_flexor" in result.reason
    assert result.periods == at + 1 == len(samples)
    for c in device.commands:
        assert len(c) == 6 and all(math.isfinite(p) and 0.0 <= p <= 0.5 for p in c)
    # From the bad sample on, only zeros were sent.
    assert device.commands[at] == ZEROS
    assert all(c == ZEROS for c in device.commands[at:])
    assert _regulators_vented(device)
    logged = read_log(tmp_path / "log.csv")
    assert len(logged) == at + 1
    assert np.all(np.isfinite(logged.commands_mpa)) and np.all(logged.commands_mpa[-1] == 0.0)


def test_a_trajectory_leaving_the_range_of_motion_aborts_with_the_safety_reason(params, model):
    # Hip pi/2 +- 0.68 rad: beyond the software limit + tolerance, inside the hard end stops.
    traj = SineTrajectory(0.25, hip_amplitude_rad=0.68)
    result, samples, device = _run(params, model, traj, 200.0, 4.0)
    assert result.ended == "aborted"
    assert result.reason.startswith("hip")
    last = samples[-1].meas.hip_rad
    tol = params.safety.rom_tolerance_rad
    assert last > HIP_ROM[1] + tol or last < HIP_ROM[0] - tol
    assert f"{last:.3f}" in result.reason
    # Every sample before the last was within the tolerance band; the last one was vented.
    assert all(HIP_ROM[0] - tol <= s.meas.hip_rad <= HIP_ROM[1] + tol for s in samples[:-1])
    assert samples[-1].pressure_mpa == ZEROS and device.commands[-1] == ZEROS
    assert _regulators_vented(device)


def test_a_session_whose_reference_leaves_the_range_of_motion_is_refused_before_it_starts(tmp_path):
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.25, hip_amplitude_rad=0.68),
                           duration_s=4.0)
    with pytest.raises(SessionError) as info:
        run_session(config, tmp_path)
    assert "hip" in str(info.value) and "\n" not in str(info.value)


def test_a_device_failure_in_a_session_ends_aborted_in_meta_with_a_readable_log(params, tmp_path):
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=1.0, name="fail")
    device = _device(params, SINE, 200.0, cls=FailingDevice, fail_at_s=0.25)
    result = run_session(config, tmp_path, device=device)
    meta = json.loads((tmp_path / "fail" / "meta.json").read_text())
    assert meta["ended"] == "aborted"
    assert "DeviceError" in meta["reason"] and "disconnected" in meta["reason"]
    log = read_log(tmp_path / "fail")
    assert len(log) == 50 == meta["periods"]  # samples at 0 .. 0.245 s
    assert device.commands[-1] == ZEROS and _regulators_vented(device)
    assert result.loop.ended == "aborted"


# ------------------------------------------------------------------ the device interface
def test_a_simulated_device_opens_vented_and_vents_when_its_context_ends(params):
    device = SimulatedDevice(params, 0.005)
    with pytest.raises(DeviceError):
        device.read()
    with device as dev:
        meas = dev.read()
        assert meas.pressure_mpa == ZEROS and _regulators_vented(dev)
        assert meas.time_s == 0.0
        dev.command([0.3] * 6)
        dev.advance_to(0.5)
        assert min(dev.read().pressure_mpa) > 0.25
        assert dev.read().time_s == pytest.approx(0.5)
    assert _regulators_vented(device)
    with pytest.raises(DeviceError):
        device.command([0.1] * 6)
    assert max(_pressures_after(device, 1.0)) < 1e-6


def test_a_device_context_vents_even_when_the_body_raises(params):
    device = SimulatedDevice(params, 0.005)
    with pytest.raises(ZeroDivisionError):
        with device:
            device.command([0.4] * 6)
            raise ZeroDivisionError("the body of the with-block fails")
    assert _regulators_vented(device)


# ------------------------------------------------------------------ logged rates
@pytest.mark.parametrize("rate_hz", [200.0, 500.0, 1000.0])
def test_a_session_log_has_one_row_per_period_at_1_over_rate_spacing(tmp_path, rate_hz):
    duration = 0.5
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=duration,
                           rate_hz=rate_hz)
    result = run_session(config, tmp_path)
    log = read_log(result.folder)
    n = int(round(rate_hz * duration)) + 1
    assert result.loop.ended == "completed"
    assert len(log) == n == result.meta["periods"]
    assert log.time_s[0] == 0.0
    # Times are written to the microsecond.
    np.testing.assert_allclose(np.diff(log.time_s), 1.0 / rate_hz, rtol=0, atol=1.01e-6)
    np.testing.assert_allclose(log.time_s, np.arange(n) / rate_hz, rtol=0, atol=5.01e-7)
    assert result.meta["rate_hz"] == rate_hz


# ------------------------------------------------------------------ pacing (fake clock)
class FakeTime:
    """A clock that moves only when slept on (and by a microsecond per reading, so a busy-wait ends)."""

    def __init__(self, start: float = 1000.0, tick: float = 1e-6) -> None:
        self.now = start
        self.tick = tick
        self.sleeps: list[float] = []

    def clock(self) -> float:
        self.now += self.tick
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0.0
        self.sleeps.append(seconds)
        self.now += seconds


def test_the_pacer_sleeps_to_each_deadline(tmp_path):
    fake = FakeTime()
    period = 0.01
    pacer = RealTimePacer(period, clock=fake.clock, sleep=fake.sleep)
    pacer.start()
    t0 = fake.now
    woke = []
    for k in range(50):
        pacer.wait_until(k * period)
        woke.append(fake.now - t0)
    deadlines = np.arange(50) * period
    assert np.all(np.asarray(woke) >= deadlines)
    np.testing.assert_allclose(woke, deadlines, rtol=0, atol=1e-5)
    assert len(fake.sleeps) == 49  # the first deadline is now: nothing to sleep
    assert pacer.stats.periods == 50 and pacer.stats.late_periods == 0
    assert pacer.stats.max_lateness_s < 1e-5


@pytest.mark.parametrize("jump_periods,late", [(0.5, 0), (1.5, 0), (2.5, 1), (3.5, 2)])
def test_the_pacer_counts_periods_started_more_than_a_period_late(jump_periods, late):
    fake = FakeTime()
    period = 0.005
    pacer = RealTimePacer(period, clock=fake.clock, sleep=fake.sleep)
    pacer.start()
    for k in range(20):
        pacer.wait_until(k * period)
        if k == 5:
            fake.now += jump_periods * period  # this period's work overran
    assert pacer.stats.periods == 20
    assert pacer.stats.late_periods == late
    assert pacer.stats.max_lateness_s == pytest.approx(max(jump_periods - 1.0, 0.0) * period, abs=1e-5)


def test_a_loop_paced_by_a_fake_clock_completes_with_no_late_period(params, model):
    fake = FakeTime()
    pacer = RealTimePacer(1 / 200, clock=fake.clock, sleep=fake.sleep)
    result, samples, _ = _run(params, model, SINE, 200.0, 0.5, pacer=pacer)
    assert result.ended == "completed" and result.periods == 101
    assert result.pacer["periods"] == 101 and result.pacer["late_periods"] == 0
    assert len(fake.sleeps) >= 100


def test_the_fast_pacer_counts_periods_without_waiting(params, model):
    result, _, _ = _run(params, model, SINE, 200.0, 0.5, pacer=FastPacer())
    assert result.pacer["periods"] == 101


# ------------------------------------------------------------------ paced and in another process
def test_a_paced_session_completes_with_the_threaded_writer_and_logs_every_row(tmp_path):
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=0.5, name="paced")
    result = run_session(config, tmp_path, device=session_device(config, realtime=True, start="reference"))
    assert result.loop.ended == "completed"
    log = read_log(tmp_path / "paced")
    assert len(log) == 101 == result.meta["periods"]
    np.testing.assert_allclose(log.time_s, np.arange(101) / 200.0, atol=5.01e-7)
    assert log.meta["ended"] == "completed"
    assert result.meta["pacer"]["periods"] == 101


def _data_rows(path: Path) -> int:
    try:
        with open(path, encoding="utf-8") as handle:
            return max(handle.read().count("\n") - 1, 0)
    except FileNotFoundError:
        return 0


def _run_paced_child(config, out, stop):
    # As the session server does: the device built by the factory, real time, in the child.
    run_session(config, out, stop=stop, device=session_device(config, realtime=True))


def test_a_session_in_its_own_process_stops_on_a_multiprocessing_event(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=120.0, name="child")
    proc = ctx.Process(target=_run_paced_child, args=(config, str(tmp_path), stop))
    proc.start()
    try:
        log_path = tmp_path / "child" / "log.csv"
        deadline = time.monotonic() + POLL_TIMEOUT_S
        while _data_rows(log_path) < 20:
            assert proc.is_alive(), f"child ended early with exit code {proc.exitcode}"
            assert time.monotonic() < deadline, "the child session never logged 20 rows"
            time.sleep(0.05)
        stop.set()
        proc.join(POLL_TIMEOUT_S)
        assert not proc.is_alive()
        assert proc.exitcode == 0
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join()
    meta = json.loads((tmp_path / "child" / "meta.json").read_text(encoding="utf-8"))
    assert meta["ended"] == "stopped"
    log = read_log(tmp_path / "child")
    assert 20 <= len(log) == meta["periods"] < 120 * 200
    assert list(log.columns) == list(LOG_COLUMNS)


# ------------------------------------------------------------------ determinism
def _log_bytes(config: SessionConfig, out: Path) -> bytes:
    result = run_session(config, out)
    return (result.folder / "log.csv").read_bytes()


def test_the_same_config_and_seed_give_the_same_log_and_another_seed_another(tmp_path):
    spec = TrajectorySpec(kind="square", frequency_hz=0.5)
    a = _log_bytes(SessionConfig(trajectory=spec, duration_s=1.0, seed=11), tmp_path / "a")
    b = _log_bytes(SessionConfig(trajectory=spec, duration_s=1.0, seed=11), tmp_path / "b")
    c = _log_bytes(SessionConfig(trajectory=spec, duration_s=1.0, seed=12), tmp_path / "c")
    assert a == b
    assert a != c
    # Only the sensor noise differs: the same rows, the same references.
    la, lc = read_log(next((tmp_path / "a").iterdir())), read_log(next((tmp_path / "c").iterdir()))
    assert len(la) == len(lc) == 201
    np.testing.assert_array_equal(la["hip_ref_rad"], lc["hip_ref_rad"])
    assert not np.array_equal(la["hip_rad"], lc["hip_rad"])
