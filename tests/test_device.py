"""The device contract, the session's phases, supervision and the runtime the server stands on.

The second implementation of the contract is :class:`ThreadedPlantDevice`: the real plant run in
its own thread by the wall clock (as a rig lives in real time), stamped on the host's monotonic
clock, driven by the unchanged loop and session runner. Nothing here asserts on wall-clock time.
"""

from __future__ import annotations

import ast
import gc
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import controller.interface.device as device_module
from controller.control.controllers import make_controller
from controller.control.safety import SafetyLayer
from controller.control.trajectories import SineTrajectory, SquareTrajectory
from controller.devices import make_device
from controller.devices.simulated import SimulatedDevice
from controller.interface.device import (
    Device, DeviceFault, DeviceReportedFault, DeviceUnavailable, LinkLost, Measurement, SensorOutOfRange,
    StaleMeasurement, check_measurement,
)
from controller.model.facts import HANGING_POSTURE_RAD
from controller.model.orthosis import OrthosisModel
from controller.runtime.logs import FLUSH_INTERVAL_S, LogWriter, read_log
from controller.runtime.loop import ControlLoop, FastPacer, PacerStats, RealTimePacer, Supervision
from controller.runtime.meta import SessionMeta, read_meta
from controller.runtime.phases import JointPath, Quintic, SessionReference, plan_approach
from controller.runtime.session import (
    SessionConfig, SessionError, TrajectorySpec, prepare, rest_start, run_session, session_device,
)
from controller.sim.plant import Plant, PlantModel

ZEROS = (0.0,) * 6
SINE = TrajectorySpec(kind="sine", frequency_hz=0.5)


def _vented(device) -> bool:
    return list(device.plant._command) == [0.0] * 6


# ------------------------------------------------------------------ a second implementation
class ThreadedPlantDevice(Device):
    """The plant in another thread, stepped by the wall clock; measurements stamped on the host's
    monotonic clock with their age. ``stall_after_reads``: the thread stops sampling after that many
    reads (a hung link); ``lose_link_at_s``: reads fail from then on (device time)."""

    kind = "simulator"
    realtime = True
    clock = "monotonic"

    def __init__(self, params, control_period_s, seed=0, stall_after_reads=None, lose_link_at_s=None,
                 pressure_mpa=None):
        self.plant = Plant(PlantModel.build(params), control_period_s, seed=seed)
        self.pressure_mpa = pressure_mpa
        self.stall_after_reads, self.lose_link_at_s = stall_after_reads, lose_link_at_s
        self.reads = 0
        self._stalled = threading.Event()
        self._lock = threading.Lock()
        self._halt = threading.Event()
        self._thread = None
        self.commands = []
        self.vents = 0

    def _sample(self, now):
        hip, knee = self.plant.sense()
        self._latest = (now, hip, knee, tuple(self.plant.state.pressure_mpa))

    def _run(self):
        while not self._halt.is_set():
            now = time.monotonic() - self._t0
            if self._stalled.is_set():
                time.sleep(0.001)
                continue
            with self._lock:
                self.plant.advance_to(now)
                self._sample(now)
            time.sleep(0.001)

    def open(self):
        self.plant.reset(*HANGING_POSTURE_RAD, pressure_mpa=self.pressure_mpa)
        self._t0 = time.monotonic()
        self._sample(0.0)
        self._halt.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def close(self):
        self.vent()
        self._halt.set()
        if self._thread is not None:
            self._thread.join()

    def advance_to(self, time_s):  # real time passes by itself
        pass

    def read(self):
        now = time.monotonic() - self._t0
        if self.lose_link_at_s is not None and now >= self.lose_link_at_s:
            raise LinkLost("no answer from the device thread")
        self.reads += 1
        if self.stall_after_reads is not None and self.reads >= self.stall_after_reads:
            self._stalled.set()
        with self._lock:
            stamp, hip, knee, p = self._latest
        return Measurement(stamp, hip, knee, p, age_s=max(0.0, now - stamp))

    def command(self, pressure_mpa):
        with self._lock:
            self.commands.append(tuple(pressure_mpa))
            self.plant.command(pressure_mpa)

    def vent(self):
        self.vents += 1
        with self._lock:
            self.plant.vent()


def test_the_interface_module_imports_only_the_standard_library():
    tree = ast.parse(Path(device_module.__file__).read_text(encoding="utf-8"))
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert all(name.split(".")[0] in ("__future__", "math", "abc", "typing") for name in names), names


def test_the_threaded_device_runs_a_session_with_approach_run_and_retreat_by_the_unchanged_loop(params, tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=0.5, approach=True, retreat=True, retreat_s=1.0,
                           max_measurement_age_s=0.5, tracking_error_limit_rad=0.5, name="threaded")
    _, held = rest_start(prepare(config))  # hanging at rest, the regulators holding it
    device = ThreadedPlantDevice(params, 1 / 200, pressure_mpa=held)
    result = run_session(config, tmp_path, device=device)
    assert result.loop.ended == "completed", result.loop.reason
    log = read_log(tmp_path / "threaded")
    phases = list(log.phase)
    # approach rows, then run rows, then retreat rows, in that order
    first_run, first_retreat = phases.index("run"), phases.index("retreat")
    assert set(phases[:first_run]) == {"approach"} and set(phases[first_retreat:]) == {"retreat"}
    assert phases.count("run") == 101
    assert first_run * (1 / 200) >= 1.0 - 1e-9  # the approach lasted at least a second
    # The reference at the end of the retreat is the hanging posture, at rest.
    np.testing.assert_allclose([log["hip_ref_rad"][-1], log["knee_ref_rad"][-1]], HANGING_POSTURE_RAD, atol=1e-12)
    # The loop paced itself (the device is real time) and vented the rig at the end.
    assert result.meta["pacer"]["periods"] == len(log)
    assert result.meta["device"]["realtime"] is True and result.meta["device"]["clock"] == "monotonic"
    assert device.commands[-1] == ZEROS and _vented(device)
    assert result.metrics is not None and result.metrics.samples > 0


def test_a_stalled_device_thread_is_a_stale_measurement_fault_and_the_session_aborts_vented(params, tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=5.0, approach=False, max_measurement_age_s=0.1,
                           tracking_error_limit_rad=None, stuck_sensor_s=None, name="stale")
    device = ThreadedPlantDevice(params, 1 / 200, stall_after_reads=40)
    result = run_session(config, tmp_path, device=device)
    meta = json.loads((tmp_path / "stale" / "meta.json").read_text())
    assert meta["ended"] == "aborted" and meta["fault"] == "stale_measurement"
    assert "ms old" in meta["reason"] and "limit 100.0 ms" in meta["reason"]
    log = read_log(tmp_path / "stale")
    # Rows up to the fault: at least the periods before the stall (one read went to the
    # session's start-up), and the session did not run on with stale data.
    assert 38 <= len(log) == meta["periods"] and log.time_s[-1] < 2.0
    assert device.commands[-1] == ZEROS and _vented(device)
    assert result.loop.fault == "stale_measurement"


def test_a_lost_link_aborts_with_its_kind(params, tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=5.0, approach=False, max_measurement_age_s=0.5, name="link")
    device = ThreadedPlantDevice(params, 1 / 200, lose_link_at_s=0.2)
    result = run_session(config, tmp_path, device=device)
    assert result.loop.ended == "aborted" and result.loop.fault == "link_lost"
    assert result.loop.reason == "device fault (link_lost): no answer from the device thread"
    assert _vented(device)


# ------------------------------------------------------------------ faults of the simulated rig
def _at_reference(params, spec=SINE, rate=200.0, cls=SimulatedDevice, **kwargs):
    traj = spec.build()
    r0 = traj.sample(0.0)
    return cls(params, 1 / rate, initial_state=(r0.hip_rad, r0.knee_rad, r0.hip_rad_s, r0.knee_rad_s), **kwargs)


class FaultyDevice(SimulatedDevice):
    """The simulator with a fault from ``at_s``: the rig reports one, or a sensor reads NaN, or
    the hip sensor sticks at its last value."""

    def __init__(self, *args, at_s, how, **kwargs):
        super().__init__(*args, **kwargs)
        self.at_s, self.how, self.stuck = at_s, how, None
        self.commands = []

    def advance_to(self, time_s):
        if self.how == "reported" and time_s >= self.at_s:
            raise DeviceReportedFault("supply pressure lost")
        super().advance_to(time_s)

    def read(self):
        meas = super().read()
        if self.plant.time_s >= self.at_s - 1e-9:
            if self.how == "nan":
                return meas._replace(knee_rad=math.nan)
            if self.how == "stuck":
                self.stuck = meas.hip_rad if self.stuck is None else self.stuck
                return meas._replace(hip_rad=self.stuck)
        return meas

    def command(self, pressure_mpa):
        self.commands.append(tuple(pressure_mpa))
        super().command(pressure_mpa)


@pytest.mark.parametrize("how,kind,rows", [("reported", "device_reported", 50), ("nan", "sensor_out_of_range", 50)])
def test_a_fault_mid_session_vents_aborts_with_the_reason_and_keeps_the_rows_up_to_it(params, tmp_path, how, kind, rows):
    config = SessionConfig(trajectory=SINE, duration_s=1.0, name=how)
    device = _at_reference(params, cls=FaultyDevice, at_s=0.25, how=how)
    result = run_session(config, tmp_path, device=device)
    meta = read_meta(tmp_path / how / "meta.json")
    assert meta.ended == "aborted" and meta.fault == kind
    assert meta.reason.startswith(f"device fault ({kind})")
    assert len(read_log(tmp_path / how)) == rows == meta.periods  # rows at 0 .. 0.245 s
    assert device.commands[-1] == ZEROS and _vented(device)
    assert result.loop.fault == kind


def test_a_stuck_sensor_while_the_reference_moves_is_a_fault(params, tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=3.0, stuck_sensor_s=0.3, name="stuck")
    device = _at_reference(params, cls=FaultyDevice, at_s=0.5, how="stuck")
    result = run_session(config, tmp_path, device=device)
    assert result.loop.ended == "aborted" and result.loop.fault == "stuck_sensor"
    assert "hip sensor" in result.loop.reason
    assert 0.8 - 1e-9 <= result.loop.duration_s <= 1.5
    assert _vented(device)


def test_a_tracking_error_above_the_limit_for_longer_than_allowed_aborts(params, tmp_path):
    # The hip sensor reads 0.15 rad high: the leg seems 0.15 rad from its reference all the time.
    config = SessionConfig(trajectory=SINE, duration_s=3.0, effects=["sensor_offset:hip=0.15"],
                           tracking_error_limit_rad=0.1, tracking_error_limit_s=0.2, name="track")
    result = run_session(config, tmp_path)
    assert result.loop.ended == "aborted" and result.loop.fault == "tracking_error"
    assert result.loop.reason.startswith("tracking error: hip")
    assert 0.2 - 1e-9 <= result.loop.duration_s <= 0.3
    # Without the limit the same session completes.
    loose = config.model_copy(update={"tracking_error_limit_rad": None, "name": "loose"})
    assert run_session(loose, tmp_path).loop.ended == "completed"


def test_check_measurement_raises_the_typed_faults():
    ok = Measurement(1.0, 1.5, 0.4, age_s=0.01)
    check_measurement(ok, 0.05)
    with pytest.raises(StaleMeasurement):
        check_measurement(ok._replace(age_s=0.2), 0.05)
    with pytest.raises(SensorOutOfRange):
        check_measurement(ok._replace(hip_rad=math.inf), 0.05)
    with pytest.raises(SensorOutOfRange):
        check_measurement(ok._replace(knee_rad=3.0), 0.05, ((0, 3.2), (-0.2, 1.6)))
    for cls in (StaleMeasurement, SensorOutOfRange, LinkLost, DeviceReportedFault):
        assert issubclass(cls, DeviceFault) and cls.kind != DeviceFault.kind


# ------------------------------------------------------------------ factory and request
def test_the_factory_builds_the_simulator_batch_or_real_time_and_the_hardware_adapter(params):
    batch = make_device("simulator", params, 0.005)
    rt = make_device("simulator", params, 0.005, realtime=True)
    assert isinstance(batch, SimulatedDevice) and not batch.realtime and rt.realtime
    with batch:  # the simulator starts hanging at rest, vented
        m = batch.read()
        assert abs(m.hip_rad - HANGING_POSTURE_RAD[0]) < 0.01 and abs(m.knee_rad) < 0.01
        assert m.pressure_mpa == ZEROS
    hw = make_device("hardware", params, 0.005)  # built, not opened: no socket yet
    assert hw.kind == "hardware" and hw.realtime and hw.clock == "monotonic"
    with pytest.raises(DeviceUnavailable) as info:
        make_device("hardware", params, 0.005, address="127.0.0.1:port")
    assert "hardware" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(DeviceUnavailable) as info:
        make_device("robot", params, 0.005)
    assert "unknown device" in str(info.value)


def test_a_hardware_session_without_its_device_is_refused_with_one_line(tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=1.0, device="hardware")
    with pytest.raises(SessionError) as info:
        run_session(config, tmp_path)  # never silently on the simulator
    assert "hardware" in str(info.value) and "\n" not in str(info.value)
    assert not any(tmp_path.iterdir())  # nothing written
    assert session_device(config).kind == "hardware"  # the adapter at the device file's address


def test_a_device_of_another_kind_than_requested_is_refused(params, tmp_path):
    class Other(SimulatedDevice):
        kind = "hardware"

    with pytest.raises(SessionError):
        run_session(SessionConfig(trajectory=SINE, duration_s=1.0), tmp_path, device=Other(params, 0.005))


def test_the_pacing_follows_from_the_device(params, model=None):
    model = OrthosisModel.from_params(params)
    traj = SineTrajectory(0.5)
    for realtime, cls in ((False, FastPacer), (True, RealTimePacer)):
        loop = ControlLoop(make_device("simulator", params, 0.005, realtime=realtime), make_controller("paper", model),
                           traj, SafetyLayer(params), 200.0, 1.0)
        assert type(loop.pacer) is cls


# ------------------------------------------------------------------ phases
finite = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(p0=finite, v0=finite, a0=finite, p1=finite, v1=finite, a1=finite, T=st.floats(0.2, 10.0))
def test_a_quintic_meets_its_boundary_conditions(p0, v0, a0, p1, v1, a1, T):
    q = Quintic.between(p0, v0, a0, p1, v1, a1, T)
    for got, want in zip(q.at(0.0), (p0, v0, a0)):
        assert got == pytest.approx(want, abs=1e-9)
    for got, want in zip(q.at(T), (p1, v1, a1)):
        assert got == pytest.approx(want, abs=1e-8 * (1 + T * T))
    # Velocity and acceleration are the derivatives of the position (central differences).
    t, h = 0.37 * T, 1e-5 * T
    assert q.at(t)[1] == pytest.approx((q.at(t + h)[0] - q.at(t - h)[0]) / (2 * h), rel=1e-5, abs=1e-6)
    assert q.at(t)[2] == pytest.approx((q.at(t + h)[1] - q.at(t - h)[1]) / (2 * h), rel=1e-5, abs=1e-5)


def test_a_rest_to_rest_quintic_is_the_minimum_jerk_step():
    # The classic 10 s^3 - 15 s^4 + 6 s^5 (Flash and Hogan), the same as the square's transitions.
    q = Quintic.between(0.2, 0, 0, 1.2, 0, 0, 2.0)
    for s in np.linspace(0, 1, 11):
        assert q.at(2.0 * s)[0] == pytest.approx(0.2 + (10 * s**3 - 15 * s**4 + 6 * s**5), abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(hip=st.floats(1.0, 2.1), knee=st.floats(0.0, 1.2), f=st.sampled_from([0.05, 0.1, 0.5, 1.0]),
       kind=st.sampled_from(["sine", "square"]))
def test_the_approach_starts_at_rest_where_the_leg_is_and_ends_on_the_first_state(params, hip, knee, f, kind):
    traj = TrajectorySpec(kind=kind, frequency_hz=f, transition_s=min(0.5, 0.25 / f)).build()
    first = traj.sample(0.0)
    period = 0.005
    path = plan_approach((hip, knee), first, period, rom_rad=params.joints.rom_rad,
                         rom_margin_rad=params.safety.rom_tolerance_rad)
    assert path.duration_s >= 1.0 - 1e-12
    assert abs(path.duration_s / period - round(path.duration_s / period)) < 1e-6  # whole periods
    start = path.sample(0.0)
    assert start[:2] == pytest.approx((hip, knee), abs=1e-12) and start[2:] == pytest.approx((0,) * 4, abs=1e-12)
    end = path.sample(path.duration_s)
    assert tuple(end) == pytest.approx(tuple(first), abs=1e-7)
    assert path.leaves(params.joints.rom_rad, params.safety.rom_tolerance_rad) <= 0.0


def test_a_session_reference_without_phases_is_the_trajectory_sample_for_sample():
    traj = SineTrajectory(0.5)
    ref = SessionReference(traj)
    for t in np.linspace(0, 7, 57):
        assert ref.sample(float(t)) == traj.sample(float(t))
        assert ref.phase_at(float(t)) == "run"


def test_a_soft_stop_retreats_to_rest_within_two_seconds_then_vents(params, tmp_path):
    soft = threading.Event()
    seen = []

    def observer(sample):
        seen.append(sample.phase)
        if sample.phase == "run" and seen.count("run") == 60:
            soft.set()

    config = SessionConfig(trajectory=SINE, duration_s=20.0, approach=True, name="soft")
    device = session_device(config, realtime=False, start="rest")
    result = run_session(config, tmp_path, soft_stop=soft, observer=observer, device=device)
    assert result.loop.ended == "stopped" and "soft stop" in result.loop.reason
    log = read_log(tmp_path / "soft")
    phases = list(log.phase)
    assert phases == seen
    n_approach, n_run, n_retreat = (phases.count(p) for p in ("approach", "run", "retreat"))
    assert n_approach >= 200 and n_run == 60 and 1 <= n_retreat <= 401
    retreat = log.phase == "retreat"
    assert log.time_s[retreat][-1] - log.time_s[retreat][0] <= 2.0 + 1e-9
    np.testing.assert_allclose([log["hip_ref_rad"][-1], log["knee_ref_rad"][-1]], HANGING_POSTURE_RAD, atol=1e-12)
    assert abs(log["hip_rad"][-1] - HANGING_POSTURE_RAD[0]) < 0.05 and abs(log["knee_rad"][-1]) < 0.05
    # The reference is continuous into the retreat (no jump at the soft stop).
    i = int(np.argmax(retreat))
    assert abs(log["hip_ref_rad"][i] - log["hip_ref_rad"][i - 1]) < 0.02
    assert _vented(device)
    assert result.meta["phases"]["retreat"]["samples"] == n_retreat


def test_an_emergency_stop_during_the_approach_vents_at_once(params, tmp_path):
    stop = threading.Event()

    def observer(sample):
        if sample.phase == "approach" and sample.time_s >= 0.1:
            stop.set()

    config = SessionConfig(trajectory=SINE, duration_s=20.0, approach=True, retreat=True, name="estop")
    device = session_device(config, realtime=False)
    result = run_session(config, tmp_path, stop=stop, observer=observer, device=device)
    assert result.loop.ended == "stopped" and result.loop.reason == "stop requested"
    assert set(read_log(tmp_path / "estop").phase) == {"approach"}
    assert _vented(device)


def test_a_command_line_session_has_no_approach_or_retreat(tmp_path):
    result = run_session(SessionConfig(trajectory=SINE, duration_s=0.5), tmp_path)
    log = read_log(result.folder)
    assert set(log.phase) == {"run"} and len(log) == 101
    assert result.meta["plan"] == {"rest_wait_s": 0.0, "approach_s": 0.0, "preload_s": 0.0, "retreat": False,
                                   "retreat_s": 2.0}


def test_meta_json_is_the_models_dump_and_reads_back(tmp_path):
    result = run_session(SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5, hip_amplitude_rad=0.0,
                                                                 knee_amplitude_rad=0.0), duration_s=1.5), tmp_path)
    text = (result.folder / "meta.json").read_text()
    assert "NaN" not in text  # the delay at zero amplitude is not a number: null, valid JSON
    meta = read_meta(result.folder / "meta.json")
    assert isinstance(meta, SessionMeta) and meta.metrics.delay_hip_s is None
    assert json.loads(text) == result.meta == meta.to_json_dict()
    for key in ("session_id", "trajectory", "device", "model", "software", "start_time", "end_time", "ended"):
        assert key in result.meta


# ------------------------------------------------------------------ pacer statistics and gc
def test_pacer_statistics_quantiles_overruns_and_streaks():
    stats = PacerStats(period_s=0.005)
    lateness = [0.0001] * 90 + [0.002] * 8 + [0.006, 0.007]  # two overruns in a row at the end
    for x in lateness:
        stats.add(x)
    d = stats.as_dict()
    assert d["periods"] == 100 and d["overruns"] == 2 and d["longest_overrun_streak"] == 2
    # To the histogram's resolution (10 us), never below the true quantile.
    assert 0.0001 <= d["p50_lateness_s"] <= 0.0001 + 1e-5 + 1e-12
    assert 0.006 <= d["p99_lateness_s"] <= 0.006 + 1e-5 + 1e-12
    assert d["max_lateness_s"] == 0.007
    stats.add(0.0)
    stats.add(0.01)
    assert stats.longest_overrun_streak == 2


def test_a_paced_loop_keeps_the_collector_off_and_restores_it(params, tmp_path):
    assert gc.isenabled()
    config = SessionConfig(trajectory=SINE, duration_s=0.2, name="gc")
    result = run_session(config, tmp_path, device=session_device(config, realtime=True, start="reference"))
    assert result.meta["gc"]["disabled"] is True
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_hot_path_makes_no_cyclic_garbage(params):
    # With the collector off during paced runs, cycles made per period would pile up.
    model = OrthosisModel.from_params(params)
    counts = []
    for seconds in (1.0, 4.0):
        device = _at_reference(params)
        loop = ControlLoop(device, make_controller("feedback", model, SineTrajectory(0.5)), SineTrajectory(0.5),
                           SafetyLayer(params), 200.0, seconds)
        gc.collect()
        gc.disable()
        try:
            with device:
                loop.run()
            counts.append(gc.collect())
        finally:
            gc.enable()
    assert counts[1] <= counts[0] + 50  # not proportional to the periods run (800 more)


def test_the_threaded_writer_flushes_at_least_every_50_ms(tmp_path):
    assert FLUSH_INTERVAL_S <= 0.05
    with pytest.raises(ValueError):
        LogWriter(tmp_path / "log.csv", threaded=True, flush_interval_s=0.25)


def test_real_time_scheduling_is_asked_for_and_meta_says_whether_it_was_granted(tmp_path):
    import os

    config = SessionConfig(trajectory=SINE, duration_s=0.1, realtime_priority=10, name="fifo")
    before = os.sched_getscheduler(0)
    result = run_session(config, tmp_path, device=session_device(config, realtime=True, start="reference"))
    sched = result.meta["scheduling"]
    assert sched["requested"] is True
    assert sched["granted"] == (sched["error"] is None)
    assert os.sched_getscheduler(0) == before  # restored after the session
    batch = run_session(config.model_copy(update={"name": "batch"}), tmp_path)
    assert batch.meta["scheduling"]["requested"] is False  # a batch run asks for nothing
