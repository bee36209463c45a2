"""The hardware adapter and the emulator over real UDP sockets on loopback.

Sessions run through the same ``run_session`` as on the simulator, with ``device=`` the adapter;
the emulator runs in its own process (``airgait emulator``) where the test kills it, in a thread
where the test needs to look inside it. Thresholds come from the protocol's rules (100 ms device
watchdog, 50 ms host link timeout) and from what real-time delay explains, never from a run.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from controller.devices import make_device
from controller.devices.device_params import load_device_params
from controller.devices.emulator import Emulator, parse_emulator_fault
from controller.interface import protocol as proto
from controller.interface.device import DeviceError, DeviceFault, LinkLost
from controller.model.facts import MUSCLE_NAMES as MUSCLES, PAPER_SINE_RAD
from controller.model.params import default_params
from controller.runtime.logs import read_log
from controller.runtime.session import DEFAULT_REST_WAIT_S, REST_SPREAD_RAD, SessionConfig, TrajectorySpec, run_session

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 200.0
CLI = "import sys; from app.cli import main; sys.exit(main(sys.argv[1:]))"
DP = load_device_params()
LIMIT_MPA = min(default_params().pneumatics.pressure_max_mpa, DP.regulators.pressure_limit_mpa)


def _config(name: str, duration_s: float = 3.0, frequency_hz: float = 0.2, **kw) -> SessionConfig:
    # feedback + lag compensation: it approaches from the hanging leg (knee at its range-of-motion
    # limit, 0 rad) with the least undershoot. (Every controller starts cleanly from the rig's
    # vented regulators since the pre-load: tests/test_preload.py.)
    return SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=frequency_hz), controller="feedback",
                         lag_compensation=True, duration_s=duration_s, device=kw.pop("device", "hardware"),
                         name=name, realtime_priority=10, **kw)  # granted where the system allows it


def _adapter(address: str):
    return make_device("hardware", default_params(), 1.0 / RATE_HZ, address=address)


@contextmanager
def emulator_process(*extra: str):
    """``airgait emulator --port 0 ...`` in its own process; yields (process, address)."""
    # --realtime: the scheduling a rig's I/O module has (on this shared computer a normal process
    # can be kept off the CPU for longer than the 50 ms link timeout)
    proc = subprocess.Popen([sys.executable, "-c", CLI, "emulator", "--port", "0", "--realtime", *extra], cwd=str(ROOT),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        m = re.search(r"listening on (127\.0\.0\.1:\d+)", line)
        assert m, f"emulator did not start: {line!r} {proc.stderr.read() if proc.poll() is not None else ''}"
        yield proc, m.group(1)
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
        proc.stdout.close()
        proc.stderr.close()


@contextmanager
def emulator_thread(**kw):
    """The emulator in a thread of this process, for tests that look inside it. It shares the
    interpreter with the test's loop: the interpreter hands over every 1 ms rather than 5 ms, so
    that neither waits long for the other (a rig's I/O module waits on nobody)."""
    switch = sys.getswitchinterval()
    sys.setswitchinterval(0.001)
    emu = Emulator(default_params(), DP, port=0, **kw).start()
    try:
        yield emu
    finally:
        emu.stop()
        sys.setswitchinterval(switch)


def _rmse_bound(rmse_sim: float, delay_s: float, amplitude_rad: float, frequency_hz: float) -> float:
    """What an extra delay explains: a sine A sin(wt) followed delta late differs from itself by
    A w delta |cos| (RMS A w delta / sqrt 2); plus 1 mrad for noise and the ADC."""
    return rmse_sim + amplitude_rad * 2 * math.pi * frequency_hz * delay_s / math.sqrt(2) + 0.001


def _rig_try(run_once, tries: int = 3):
    """``run_once(k)`` runs try k of a rig session (its own emulator, its own session name) and
    returns its result, or (result, ...). A try that ended because this host itself was paused
    past the adapter's or the device's limit (its reason says so: link_lost, or the device's
    watchdog venting; a freeze of the whole machine, the emulator's process with it, measured at
    0.4 s on this shared VM) tells nothing about the code under test: another try is made. Every
    other ending is the try's verdict."""
    for k in range(tries):
        out = run_once(k)
        result = out[0] if isinstance(out, tuple) else out
        if not (result.loop.fault in ("link_lost", "device_reported")
                and "this host was paused" in (result.loop.reason or "")):
            break
    return out


# ------------------------------------------------------------------ sessions
def test_session_through_adapter_and_emulator_tracks_like_the_simulator(tmp_path):
    params = default_params()
    sim = run_session(_config("sim", device="simulator"), tmp_path,
                      device=make_device("simulator", params, 1.0 / RATE_HZ))  # batch, from rest, same approach
    assert sim.loop.ended == "completed"
    def once(k):
        with emulator_process() as (proc, address):
            return run_session(_config(f"hw{k or ''}"), tmp_path, device=_adapter(address))

    hw = _rig_try(once)
    assert hw.loop.ended == "completed", hw.loop.reason
    assert hw.meta["device"]["kind"] == "hardware" and hw.meta["plan"]["approach_s"] > 0
    link = hw.meta["device"]["link"]
    pacer = hw.meta["pacer"]
    # the extra delay the rig has: the measurement's age (up to a state period, plus the
    # one-way trip) and the loop's lateness. Bounded by the longest lateness, as if every period
    # had been that late (on this shared computer a burst of late periods happens).
    delay = DP.link.state_period_s + link["rtt_ms"]["p50"] / 1000 + pacer["max_lateness_s"]
    for j in ("hip", "knee"):
        r_sim = getattr(sim.metrics, f"rmse_{j}_rad")
        r_hw = getattr(hw.metrics, f"rmse_{j}_rad")
        bound = _rmse_bound(r_sim, delay, PAPER_SINE_RAD[f"{j}_amplitude_rad"], 0.2)
        assert r_hw <= bound, (j, r_hw, r_sim, bound, link, pacer)
        assert r_hw >= 0.5 * r_sim  # same plant, same noise level: not better than the model's own
    assert link["rtt_ms"]["samples"] > 100 and link["rtt_ms"]["p50"] < 10.0  # loopback
    assert link["bad_datagrams"] == 0 and link["commands_rejected_by_device"] == 0
    log = read_log(hw.folder / "log.csv")
    assert len(log) == hw.loop.periods


def test_five_percent_datagram_loss_completes_and_is_reported(tmp_path):
    def once(k):
        with emulator_process("--loss", "0.05", "--seed", "3") as (proc, address):
            return run_session(_config(f"lossy{k or ''}", duration_s=2.5), tmp_path, device=_adapter(address))

    hw = _rig_try(once)
    assert hw.loop.ended == "completed", hw.loop.reason
    link = hw.meta["device"]["link"]
    # binomial: ~1700 states, ~700 commands at p = 0.05; 4 sigma either side
    n_states = link["states_received"] + link["states_lost"]
    sigma_s = math.sqrt(0.05 * 0.95 / n_states)
    assert abs(link["state_loss"] - 0.05) < 4 * sigma_s, link
    sigma_c = math.sqrt(0.05 * 0.95 / link["commands_sent"])
    assert abs(link["command_loss"] - 0.05) < 4 * sigma_c, link
    for key in ("p50_lateness_s", "p99_lateness_s", "max_lateness_s", "overruns"):
        assert key in hw.meta["pacer"]


@pytest.mark.parametrize("how", ["kill", "silence"])
def test_emulator_gone_mid_session_aborts_within_100_ms_with_the_log_intact(tmp_path, how):
    extra = ("--fault", "silence@2.0") if how == "silence" else ()
    times: list[tuple[float, float]] = []  # (session time, monotonic) of each sample
    with emulator_process(*extra) as (proc, address):
        device = _adapter(address)
        box = {}
        runner = threading.Thread(target=lambda: box.update(r=run_session(
            _config(how, duration_s=6.0), tmp_path, device=device,
            observer=lambda s: times.append((s.time_s, time.monotonic())))))
        runner.start()
        if how == "kill":
            while (not times or times[-1][0] < 2.0) and runner.is_alive():
                time.sleep(0.005)
            proc.send_signal(signal.SIGKILL)
            gone = time.monotonic()
        runner.join(timeout=20)
    result = box["r"]
    assert result.loop.ended == "aborted" and result.loop.fault == "link_lost", result.loop.reason
    assert "link_lost" in result.meta["reason"] and result.meta["ended"] == "aborted"
    if how == "silence":  # the device's last state: the last one the adapter took
        gone = device.last_state_time
    assert device.fault_time - gone <= 0.100, device.fault_time - gone
    log = read_log(result.folder / "log.csv")
    assert len(log) == result.loop.periods == len(times)
    assert times[-1][1] <= device.fault_time  # every sample before the fault is in the log
    assert device.link_state()["stopped"]

    # the process that ran it is fine: a new session on a new emulator completes
    def once(k):
        with emulator_process() as (proc, address):
            return run_session(_config(f"{how}-again{k or ''}", duration_s=0.5), tmp_path, device=_adapter(address))

    again = _rig_try(once)
    assert again.loop.ended == "completed", again.loop.reason


def test_host_killed_mid_session_the_emulator_vents_within_100_ms_and_stays_vented(tmp_path):
    record = tmp_path / "emulator.csv"
    with emulator_thread(record=record) as emu:
        host = subprocess.Popen([sys.executable, "-c", CLI, "simulate", "--device", "hardware", "--device-address",
                                 emu.address, "--controller", "feedback", "--lag-compensation", "--frequency",
                                 "0.2", "--duration", "20", "--realtime-priority", "10", "--out", str(tmp_path)], cwd=str(ROOT),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 20
            while emu.stats.commands_valid < 400 and time.monotonic() < deadline:  # 2 s of commands
                time.sleep(0.01)
            assert not emu.latched and max(emu.setpoint_mpa) > 0.0
            host.send_signal(signal.SIGKILL)
            host.wait(timeout=5)
        finally:
            if host.poll() is None:
                host.kill()
        time.sleep(0.3)
        # (a trip while the host prepared its session is possible on a loaded computer: its first
        # command resets it; the one that counts is the one after the host's last command)
        trips = [t for t, what in emu.events if what == "watchdog" and t > emu.last_valid_s]
        assert len(trips) == 1 and emu.latched and emu.setpoint_mpa == [0.0] * 6
        vent_delay = trips[0] - emu.last_valid_s
        assert 0.0 < vent_delay <= DP.link.command_timeout_s, vent_delay

        # nothing resumes by itself: commands without a reset (the dead host's session, continued
        # from another socket) are not applied
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect((emu.host, emu.port))
        session, seq = emu.session, emu.last_seq
        for k in range(1, 40):
            sock.send(proto.encode_command(proto.Command(seq + k, session, 0, (0.3,) * 6)))
            time.sleep(0.002)
        time.sleep(0.05)
        assert emu.latched and emu.setpoint_mpa == [0.0] * 6 and emu.stats.max_setpoint_mpa < 0.3
        # an explicit reset (of a new session), then a command: now it moves
        sock.send(proto.encode_command(proto.Command(1, 77, 0, (0.0,) * 6, reset=True)))
        sock.send(proto.encode_command(proto.Command(2, 77, 0, (0.3,) * 6)))
        time.sleep(0.05)
        assert not emu.latched and emu.setpoint_mpa == pytest.approx([0.3] * 6, abs=1e-3)
        reset_at = [t for t, what in emu.events if what == "reset"][-1]
        sock.close()
    with record.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    between = [r for r in rows if trips[0] + 1e-5 <= float(r["time_s"]) < reset_at - 1e-5]  # rows: 1 us
    assert len(between) > 200  # the 1 ms cycle ran on
    assert all(float(r[c]) == 0.0 for r in between for c in r if c.endswith("_setpoint_mpa"))
    assert all(r["latched"] == "1" for r in between)


@pytest.mark.parametrize("fault, kind", [
    ("stuck:hip@2.5", "stuck_sensor"),
    ("out_of_range:knee@2.5", "sensor_out_of_range"),
    ("supply@2.5", "device_reported"),
])
def test_sensor_and_device_faults_abort_the_session_with_their_kind(tmp_path, fault, kind):
    parse_emulator_fault(fault)  # what the command line will be given is a fault it knows
    def once(k):
        events_file = tmp_path / f"events{k}.jsonl"
        with emulator_process("--fault", fault, "--events", str(events_file)) as (proc, address):
            device = _adapter(address)
            # the loop's own stuck-sensor check is off: the adapter's (commands moving) must see it
            name = fault.split("@")[0].replace(":", "-") + (f"-{k}" if k else "")
            result = run_session(_config(name, duration_s=4.0, stuck_sensor_s=None), tmp_path, device=device)
            time.sleep(0.05)
        return result, events_file

    result, events_file = _rig_try(once)
    assert result.loop.ended == "aborted" and result.loop.fault == kind, result.loop.reason
    events = [json.loads(line)["event"] for line in events_file.read_text().splitlines()]
    last_reset = len(events) - 1 - events[::-1].index("reset")
    # no watchdog vent in the session (one while it prepared is possible on a loaded computer: the
    # first command resets it); the adapter's vent ends it ("vent": a vent command latched it)
    assert "watchdog" not in events[last_reset:] and events[-1] == "vent", events
    log = read_log(result.folder / "log.csv")
    # the fault comes 2.5 s after the device's reset; the loop starts after it and the wait for the
    # leg to rest (and up to half a second of preparing): the log holds the session up to the fault
    waited = result.meta["plan"]["rest_wait_s"]
    assert len(log) == result.loop.periods and log.time_s[-1] >= 2.5 - waited - 0.5, (waited, log.time_s[-1])


def test_no_state_at_open_is_a_link_lost_abort(tmp_path):
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))  # a port nobody answers on
    address = "127.0.0.1:%d" % sock.getsockname()[1]
    from controller.devices.device_params import DeviceParams

    dp = DeviceParams.model_validate({**DP.model_dump(), "link": {**DP.link.model_dump(), "open_timeout_s": 0.2}})
    device = make_device("hardware", default_params(), 1 / RATE_HZ, address=address, device_params=dp)
    result = run_session(_config("nobody"), tmp_path, device=device)
    assert result.loop.ended == "aborted" and result.loop.fault == "link_lost"
    assert "no state from the device" in result.loop.reason
    got = []
    sock.settimeout(0.05)
    try:
        while True:
            got.append(proto.decode_command(sock.recv(2048)))
    except socket.timeout:
        pass
    sock.close()
    assert got and got[-1].vent and all(max(c.pressure_mpa) == 0.0 for c in got)  # only resets, zeros and vents


def _pause_this_process(seconds: float) -> subprocess.Popen:
    """Stop this whole process (every thread, an emulator thread too) for ``seconds``: what a
    collector pass or the host's CPU steal does to a process, made on purpose."""
    return subprocess.Popen(["sh", "-c", f"kill -STOP {os.getpid()}; sleep {seconds}; kill -CONT {os.getpid()}"])


def test_a_pause_of_the_host_is_not_a_lost_link_but_real_silence_after_it_is():
    """A pause longer than the 50 ms link limit, of the host and of the device with it (an
    emulator in this process): the host keeps watching after it and goes on; it counts the pause.
    Then the device falls silent while the host watches: link lost 50 ms after its last state."""
    pause_s = 0.07  # above the host's 50 ms limit, below the device's 100 ms watchdog
    with emulator_thread() as emu:
        device = _adapter(emu.address)
        device.open()
        try:
            t_end = time.monotonic() + 1.0
            pauser = None
            reads = 0
            while time.monotonic() < t_end:
                meas = device.read()  # raises LinkLost if the pause is taken for the link's silence
                assert meas.age_s <= DP.link.state_timeout_s
                reads += 1
                device.command((0.1,) * 6)
                if pauser is None and reads == 50:
                    pauser = _pause_this_process(pause_s)
                time.sleep(1.0 / RATE_HZ)
            assert pauser is not None and pauser.wait(timeout=5) == 0
            link = device.link_state()
            assert link["host_pauses"] >= 1 and link["host_pause_max_ms"] >= 0.8 * pause_s * 1000, link
            assert link["connected"] and link["fault"] is None
            # the states that waited through the pause were taken in order (one reader of the socket)
            assert link["bad_datagrams"] == 0, link
            emu.stop()  # the device is gone; this host keeps running and watching
            with pytest.raises(LinkLost, match="no valid state"):
                while True:
                    device.read()
                    time.sleep(1.0 / RATE_HZ)
            assert device.fault_time - device.last_state_time <= 0.100
        finally:
            device.close()


def _opened_with_states(address: str):
    """An adapter opened on ``address`` that has taken the device's first state."""
    device = _adapter(address)
    device.open()
    deadline = time.monotonic() + 5.0
    while device._latest is None and time.monotonic() < deadline:
        time.sleep(0.01)
    return device


def _hold_the_interpreter(seconds: float) -> None:
    """This thread keeps the interpreter for ``seconds``: no other thread of this process runs
    (what a long collection or a long call into a C library does)."""
    switch = sys.getswitchinterval()
    sys.setswitchinterval(10.0)
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            pass
    finally:
        sys.setswitchinterval(switch)


def test_after_the_reader_held_the_interpreter_its_receiver_takes_the_states_that_waited():
    """The reading thread itself kept the receiver from running for 300 ms (beyond the adapter's
    250 ms cap) and then reads first: the states the device sent meanwhile wait in the socket,
    the receiver takes them, and the read is fresh. A receiver that stops for good is a lost link
    within the cap of the read that waits for it."""
    hold_s = 0.3
    with emulator_process() as (proc, address):
        device = _opened_with_states(address)
        try:
            device.read()
            _hold_the_interpreter(hold_s)
            meas = device.read()  # raised LinkLost when the cap counted the reader's own hold
            assert meas.age_s <= DP.link.state_timeout_s
            link = device.link_state()
            assert link["host_pauses"] >= 1 and link["host_pause_max_ms"] >= 0.8 * hold_s * 1000, link
            assert link["bad_datagrams"] == 0 and link["fault"] is None, link

            device._running = False  # the receiver ends: nobody takes the states any more
            device._thread.join(timeout=1.0)
            time.sleep(DP.link.state_timeout_s)
            t0 = time.monotonic()
            with pytest.raises(LinkLost, match="no valid state"):
                device.read()
            assert time.monotonic() - t0 <= 0.25 + 0.05
        finally:
            device.close()


def test_a_host_pause_past_the_device_watchdog_while_commanding_ends_with_the_pause_named():
    """Held 300 ms while commanding: the device's 100 ms watchdog vents (as it must), the session
    cannot go on, and the reason says why: the device vented, and this host was paused before."""
    with emulator_process() as (proc, address):
        device = _opened_with_states(address)
        try:
            for _ in range(20):
                device.read()
                device.command((0.05,) * 6)
                time.sleep(1.0 / RATE_HZ)
            _hold_the_interpreter(0.3)
            with pytest.raises(DeviceFault) as caught:
                for _ in range(40):  # the vented state arrives within a state period or two
                    device.read()
                    device.command((0.05,) * 6)
                    time.sleep(1.0 / RATE_HZ)
            assert caught.value.kind == "device_reported", caught.value.reason
            assert "watchdog" in caught.value.reason and "this host was paused" in caught.value.reason
        finally:
            device.close()


SWINGING = ("--start", "1.25", "0.6")  # released 0.32 rad from the hanging hip, knee bent: it swings for seconds


def test_a_rig_session_waits_for_a_swinging_leg_to_rest_then_runs(tmp_path):
    def once(k):
        with emulator_process(*SWINGING) as (proc, address):
            return run_session(_config(f"swinging{k or ''}", duration_s=1.5), tmp_path, device=_adapter(address))

    result = _rig_try(once)
    assert result.loop.ended == "completed", result.loop.reason
    waited = result.meta["plan"]["rest_wait_s"]
    # a lightly damped leg (0.3 / 0.1 N m s/rad, a 1.5 s swing) released 0.3 rad away swings for
    # several periods
    assert 3.0 < waited < DEFAULT_REST_WAIT_S, waited
    log = read_log(result.folder / "log.csv")
    # It started from a leg at rest. A swing left within the rest rule has an amplitude of at most
    # REST_SPREAD_RAD (a half-period window of a sine spans at least its amplitude), so it moves at
    # most A w 50 ms between the means of the log's first two 50 ms (the pre-load's forces still
    # below 1 %); the sensors' noise (2 mrad) adds 4 sigma of the difference of two 10-sample means.
    # (Released 0.3 rad away and not waited for, the leg would move up to 60 mrad.)
    n = int(0.05 * RATE_HZ)
    bound = REST_SPREAD_RAD * 2 * math.pi / 1.5 * 0.05 + 4 * 0.002 * math.sqrt(2 / n)
    for j in ("hip", "knee"):
        x = log.columns[f"{j}_rad"]
        moved = abs(float(x[n:2 * n].mean() - x[:n].mean()))
        assert moved < bound, (j, moved, bound, x[:2 * n])


def test_a_leg_that_does_not_rest_ends_the_session_before_anything_is_commanded(tmp_path):
    record = tmp_path / "true.csv"
    with emulator_process(*SWINGING, "--record", str(record)) as (proc, address):
        device = _adapter(address)
        result = run_session(_config("restless", rest_wait_s=0.5), tmp_path, device=device)
    assert result.loop.ended == "aborted" and result.loop.fault == "not_at_rest", result.loop.reason
    assert "did not come to rest within 0.5 s" in result.loop.reason
    assert result.loop.periods == 0
    assert len((result.folder / "log.csv").read_text().splitlines()) == 1  # its header: nothing ran
    with record.open() as f:
        rows = list(csv.DictReader(f))
    assert rows and all(float(r[f"{m}_setpoint_mpa"]) == 0.0 for r in rows for m in MUSCLES)
    assert device.link_state()["stopped"]  # and it vented


# ------------------------------------------------------------------ fuzzing, both directions
class FakeDevice:
    """A device socket the test drives: answers the adapter's reset with valid states."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.address = "127.0.0.1:%d" % self.sock.getsockname()[1]
        self.peer = None
        self.session = 0
        self.seq = 0
        self.commands: list[proto.Command] = []
        self.raw: list[bytes] = []

    def take(self, timeout: float = 0.5) -> None:
        self.sock.settimeout(timeout)
        try:
            while True:
                data, self.peer = self.sock.recvfrom(2048)
                self.raw.append(data)
                cmd = proto.decode_command(data)
                self.commands.append(cmd)
                if cmd.reset:
                    self.session = cmd.session
                self.sock.settimeout(0.0)
        except (BlockingIOError, socket.timeout):
            pass

    def state(self, hip: float | None = None, knee: float = 0.4, status: int = 0) -> bytes:
        self.seq += 1
        if hip is None:  # a live sensor: its reading changes
            hip = 1.57 + 1e-5 * (self.seq % 100)
        return proto.encode_state(proto.State(self.seq, self.session, 0, 0, 0, 0, 0, status, 0, hip, knee, None))

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.peer)


def _open_against(fake: FakeDevice, device) -> None:
    device.close()
    fake.commands.clear()
    fake.raw.clear()
    old_session = fake.session
    opener = threading.Thread(target=device.open)
    opener.start()
    deadline = time.monotonic() + 2.0
    while fake.session in (0, old_session) and time.monotonic() < deadline:
        fake.take(0.05)  # until the new session's reset
    fake.send(fake.state())
    opener.join(timeout=5)
    assert device.read().hip_rad == pytest.approx(1.57, abs=2e-3)


@pytest.fixture
def fake_and_adapter():
    fake = FakeDevice()
    device = _adapter(fake.address)
    _open_against(fake, device)
    yield fake, device
    device.close()
    fake.sock.close()


garbage = st.one_of(
    st.binary(max_size=120),
    st.binary(min_size=proto.STATE_SIZE, max_size=proto.STATE_SIZE),
    st.tuples(st.integers(0, proto.STATE_SIZE - 1), st.integers(1, 255)),  # one flipped byte of a valid state
    st.integers(0, 255),  # a valid state with this version, resealed
    st.just("replay"),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=st.lists(garbage, min_size=1, max_size=8),
       commands=st.lists(st.one_of(st.floats(), st.floats(-1, 2)), min_size=6, max_size=6))
def test_fuzzed_states_never_crash_the_adapter_nor_let_a_pressure_above_the_limit_out(fake_and_adapter, items,
                                                                                         commands):
    fake, device = fake_and_adapter
    if device._stopped:  # a fault ended the previous example's session: a new one
        _open_against(fake, device)
    for item in items:
        if isinstance(item, bytes):
            data = item
        elif isinstance(item, tuple):
            data = bytearray(fake.state())
            data[item[0]] ^= item[1]
            data = bytes(data)
        elif item == "replay":
            data = fake.state()
            fake.send(data)
        else:
            valid = fake.state()
            body = valid[:2] + bytes([item]) + valid[3:-4]
            data = body + zlib_crc(body)
        fake.send(data)
    fake.send(fake.state())
    time.sleep(0.004)
    try:
        device.read()
        device.command(commands)
    except (DeviceFault, DeviceError):
        pass
    fake.take(0.01)
    assert device._thread.is_alive()
    for cmd in fake.commands:
        assert all(0.0 <= p <= LIMIT_MPA + 1e-6 for p in cmd.pressure_mpa)
        assert not (cmd.vent and max(cmd.pressure_mpa) > 0)


def zlib_crc(body: bytes) -> bytes:
    import zlib

    return zlib.crc32(body).to_bytes(4, "big")


def test_a_run_of_bad_states_is_a_fault_and_nothing_is_sent_after_the_vent(fake_and_adapter):
    fake, device = fake_and_adapter
    device.command([0.2] * 6)
    for _ in range(DP.link.max_bad_datagrams):
        fake.send(b"\x00" * proto.STATE_SIZE)
    fake.send(fake.state())  # a valid one after the run does not undo the fault
    time.sleep(0.02)
    with pytest.raises(LinkLost, match="invalid or out-of-order"):
        device.read()
    with pytest.raises(DeviceError):
        device.command([0.2] * 6)
    fake.take(0.05)
    assert fake.commands[-1].vent
    n = len(fake.raw)
    with pytest.raises(DeviceError):
        device.command([0.1] * 6)
    fake.take(0.05)
    assert len(fake.raw) == n  # no command after a stop


def test_not_a_number_set_point_vents(fake_and_adapter):
    fake, device = fake_and_adapter
    device.command([0.1, 0.9, -1.0, 0.2, 0.3, 0.4])
    with pytest.raises(DeviceError):
        device.command([0.1, math.nan, 0.1, 0.1, 0.1, 0.1])
    fake.take(0.05)
    sent = [c for c in fake.commands if not c.reset]
    assert sent[0].pressure_mpa == pytest.approx((0.1, LIMIT_MPA, 0.0, 0.2, 0.3, 0.4), abs=1e-6)
    assert all(c.vent for c in sent[1:]) and len(sent) > 1


def test_fuzzed_commands_never_crash_the_emulator_nor_exceed_the_limit():
    with emulator_thread() as emu:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect((emu.host, emu.port))
        session = 4242
        sock.send(proto.encode_command(proto.Command(1, session, 0, (0.0,) * 6, reset=True)))
        sent = {"seq": 1}
        good = proto.encode_command(proto.Command(2, session, 0, (0.2,) * 6))

        def reseal(body: bytes) -> bytes:
            return body + zlib_crc(body)

        fuzz = st.one_of(
            st.binary(max_size=120),
            st.binary(min_size=proto.COMMAND_SIZE, max_size=proto.COMMAND_SIZE),
            st.tuples(st.integers(0, proto.COMMAND_SIZE - 1), st.integers(1, 255)).map(
                lambda t: bytes(b ^ t[1] if i == t[0] else b for i, b in enumerate(good))),
            st.integers(0, 255).map(lambda v: reseal(good[:2] + bytes([v]) + good[3:-4])),
            # valid CRC, any six 32-bit floats (NaN, inf, negative, above the limit), any flags
            st.tuples(st.lists(st.floats(width=32), min_size=6, max_size=6), st.integers(0, 3)).map(
                lambda t: reseal(good[:20] + t[1].to_bytes(2, "big") + b"\0\0"
                                 + b"".join(__import__("struct").pack(">f", x) for x in t[0]))),
            st.just(good),  # replayed
        )

        @settings(max_examples=150, deadline=None)
        @given(st.lists(fuzz, min_size=1, max_size=6))
        def run(items):
            for data in items:
                sock.send(data)
            sent["seq"] += 1
            sock.send(proto.encode_command(proto.Command(sent["seq"] + 10, session, 0, (0.4,) * 6)))
            assert emu._thread.is_alive()
            assert emu.stats.max_setpoint_mpa <= DP.regulators.pressure_limit_mpa
            assert max(emu.plant.state.pressure_mpa) <= DP.regulators.pressure_limit_mpa + 1e-9

        run()
        time.sleep(0.05)
        assert emu._thread.is_alive() and emu.stats.commands_rejected > 100
        assert emu.stats.max_setpoint_mpa <= DP.regulators.pressure_limit_mpa
        assert set(emu.stats.rejected_by_check) <= {"size", "magic", "version", "kind", "crc", "value",
                                                    "above_limit", "replay", "reset_with_pressure", "session"}
        sock.close()


def _stop_to_vent_s(tmp_path) -> float:
    """One try: a session on the emulator (its own process), stopped 1.5 s in; seconds from the
    stop event to the emulator latching its vent (its record is stamped on the shared monotonic
    clock). Asserts the stop's function: the session ends stopped, the emulator vents, and every
    set-point after the vent is zero."""
    record = tmp_path / "emulator.csv"
    stop = threading.Event()
    times: list[float] = []
    with emulator_process("--record", str(record)) as (proc, address):
        box = {}
        runner = threading.Thread(target=lambda: box.update(r=run_session(
            _config("stop", duration_s=5.0), tmp_path, device=_adapter(address), stop=stop,
            observer=lambda s: times.append(s.time_s))))
        runner.start()
        while (not times or times[-1] < 1.5) and runner.is_alive():
            time.sleep(0.005)
        stop.set()
        asked = time.monotonic()
        runner.join(timeout=10)
        time.sleep(0.1)
    assert box["r"].loop.ended == "stopped"
    with record.open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    vented = [float(r["monotonic_s"]) for r in rows if float(r["monotonic_s"]) >= asked - 0.005 and r["latched"] == "1"]
    assert vented, "the emulator never latched a vent"
    after = [r for r in rows if float(r["monotonic_s"]) >= vented[0]]
    assert all(float(r[c]) == 0.0 for r in after for c in r if c.endswith("_setpoint_mpa"))
    return vented[0] - asked


def test_a_stop_reaches_the_emulator_as_a_vent_within_50_ms(tmp_path):
    """The stop event (what the server's stop sets) vents the emulator within 50 ms. The figure
    is a latency on a shared virtual machine whose host can take the CPU away for tens of
    milliseconds (benchmarks/bench_link.py reports the distribution): up to three tries, each of
    which must vent within 250 ms (the watchdog's 100 ms plus margin: the stop works), and one of
    which must meet the 50 ms."""
    tries = []
    for k in range(3):
        folder = tmp_path / f"try{k}"
        folder.mkdir()
        tries.append(_stop_to_vent_s(folder))
        assert tries[-1] <= 0.250, tries
        if tries[-1] <= 0.050:
            break
    assert min(tries) <= 0.050, tries


def _hold(emu: Emulator, pressure_mpa, seconds: float) -> tuple[float, float, float]:
    """Command a constant pressure through a raw socket; (time since the reset, true hip, knee)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect((emu.host, emu.port))
    sock.send(proto.encode_command(proto.Command(1, 9, 0, (0.0,) * 6, reset=True)))
    t_end = time.monotonic() + seconds
    seq = 1
    while time.monotonic() < t_end:
        seq += 1
        sock.send(proto.encode_command(proto.Command(seq, 9, 0, tuple(pressure_mpa))))
        time.sleep(0.005)
    st = emu.plant.state
    t = emu.plant.time_s - emu.session_start_s
    sock.close()
    return t, st.hip_rad, st.knee_rad


def _batch_hip(effects, pressure_mpa, seconds: float) -> float:
    from controller.sim.plant import Plant, PlantModel

    plant = Plant(PlantModel.build(default_params(), effects), 0.001)
    plant.command(pressure_mpa)
    plant.advance_to(seconds)
    return plant.state.hip_rad


def test_with_effects_the_emulator_plays_a_rig_unlike_the_model():
    """The emulator's rig under a constant command moves as the batch plant of the same rig, and a
    heavier shank (extra_mass) moves it otherwise than the nominal one."""
    from controller.sim.effects import parse_effects

    p = (0.0, 0.0, 0.2, 0.0, 0.0, 0.0)  # the knee flexor alone: the knee folds to its stop, the hip follows
    heavy_effects = parse_effects(["extra_mass:shank=1.5"])
    with emulator_thread() as nominal, emulator_thread(effects=heavy_effects) as heavy:
        t_n, hip_n, _ = _hold(nominal, p, 0.8)
        t_h, hip_h, _ = _hold(heavy, p, 0.8)
    # the same rig in batch (a few ms of real-time jitter in where the command starts)
    assert hip_n == pytest.approx(_batch_hip((), p, t_n), abs=0.02)
    assert hip_h == pytest.approx(_batch_hip(heavy_effects, p, t_h), abs=0.02)
    assert abs(hip_h - hip_n) > 0.05, (hip_n, hip_h)


@pytest.mark.parametrize("argv, words", [
    (["emulator", "--fault", "stuck@1"], "needs a joint"),
    (["emulator", "--fault", "melt:hip@1"], "unknown kind"),
    (["emulator", "--device-params", "/nonexistent/rig.toml"], "cannot read device parameter file"),
    (["emulator", "--loss", "1.5"], "fraction"),
    (["simulate", "--device-address", "127.0.0.1:1", "--out", "x"], "need --device hardware"),
    (["simulate", "--device", "hardware", "--device-address", "127.0.0.1:port", "--out", "x"], "not a number"),
])
def test_bad_hardware_inputs_get_one_line(capsys, argv, words):
    from app.cli import main

    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse's own refusals, where they still exit
        code = exit_.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert words in err and "\n" not in err and "Traceback" not in err



# ------------------------------------------------------------------ the status query
def test_a_status_query_is_answered_and_changes_nothing():
    from controller.devices.hardware import probe_device

    # the codec: QUERY goes alone, with zero set-points
    q = proto.decode_command(proto.encode_command(proto.Command(1, 0, 0, (0.0,) * 6, query=True)))
    assert q.query and not q.vent and not q.reset
    body = bytearray(proto.encode_command(proto.Command(1, 0, 0, (0.0,) * 6, vent=True)))
    body[21] |= proto.FLAG_QUERY  # VENT | QUERY, resealed
    with pytest.raises(proto.ProtocolError, match="alone"):
        proto.decode_command(bytes(body[:-4]) + zlib_crc(bytes(body[:-4])))
    with pytest.raises(ValueError):
        proto.encode_command(proto.Command(1, 0, 0, (0.1,) + (0.0,) * 5, query=True))

    with emulator_thread() as emu:
        fresh = probe_device(emu.address, 0.5)  # power-up: vented, no session
        assert fresh["answered"] and fresh["session"] == 0 and fresh["vented"] and "power_up" in fresh["status"]
        # a host's session (a raw socket), and a query from elsewhere while it runs
        host = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host.connect((emu.host, emu.port))
        host.settimeout(0.5)
        host.send(proto.encode_command(proto.Command(1, 99, 0, (0.0,) * 6, reset=True)))
        seqs, seq = [], 1
        answer = None
        t_end = time.monotonic() + 0.4
        while time.monotonic() < t_end:
            seq += 1
            host.send(proto.encode_command(proto.Command(seq, 99, 0, (0.1,) * 6)))
            if answer is None and time.monotonic() > t_end - 0.2:
                rejected_before = emu.stats.commands_rejected
                answer = probe_device(emu.address, 0.5)
            try:
                while True:
                    host.settimeout(0.0)
                    seqs.append(proto.decode_state(host.recv(2048)).seq)
            except (BlockingIOError, socket.timeout):
                pass
            time.sleep(0.005)
        host_address = host.getsockname()
        host.close()
        assert answer["answered"] and answer["session"] == 99 and not answer["vented"], answer
        assert emu.stats.queries == 2 and emu.stats.commands_rejected == rejected_before
        assert emu.session == 99 and tuple(emu.host_addr) == tuple(host_address)  # the host stayed the host
        assert not emu.latched and emu.rx == seq  # every command of the session counted, the query not
        # the host saw its states without a gap (the answer reused the last seq)
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs
    # nobody at the address: not answered, one line why
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    gone = probe_device(f"127.0.0.1:{port}", 0.2)
    assert not gone["answered"] and gone["detail"] and "\n" not in gone["detail"]
