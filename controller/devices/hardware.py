"""The hardware adapter: the rig's real-time I/O module over UDP, behind the device contract.

A session on the rig is the same code path as one on the simulator: the loop calls
``advance_to`` (nothing to do: real time passes), ``read`` (the latest valid state, never
blocking) and ``command`` (six set-points), and ``vent`` whenever it must. The protocol and its
rules are docs/protocol.md (codec: controller/interface/protocol.py); link, calibration and
limits come from the device parameter file (controller/devices/device_params.py).

A receiver thread keeps the latest valid state and the link statistics (round-trip time from the
echoed command sequence, loss both ways, bad datagrams). The adapter

* never sends a NaN, a set-point outside 0 .. limit (clamped again here, after the safety layer;
  anything not a number vents), or any command after a stop (``vent``);
* keeps the device's watchdog fed with zero set-points between ``open`` and the first command
  (the session prepares; nothing moves), and never after: if the loop stops commanding, the
  device vents by itself within 100 ms;
* raises the contract's typed faults, after sending a vent: :class:`LinkLost` (no valid state for
  ``state_timeout_s``, no state at open, or a run of ``max_bad_datagrams`` invalid or
  out-of-order states), :class:`SensorOutOfRange` (an angle outside its calibrated range),
  :class:`StuckSensor` (a reading unchanged for ``stuck_sensor_s`` while the commands moved by more
  than ``stuck_command_mpa``) and :class:`DeviceReportedFault` (fault bits, or a vent the host did
  not ask for, e.g. the device's watchdog).

``link_state()`` is cheap and thread-safe: what a server polls for the dashboard.
"""

from __future__ import annotations

import math
import secrets
import socket
import threading
import time
from collections import deque
from pathlib import Path
from typing import Sequence

from controller.devices.device_params import DeviceParams, load_device_params, parse_address
from controller.interface import protocol as proto
from controller.interface.device import (
    Device, DeviceError, DeviceFault, DeviceReportedFault, LinkLost, Measurement, SensorOutOfRange, StuckSensor,
)
from controller.model.params import OrthosisParams

KEEPALIVE_S = 0.01  # zero set-points this often between open and the first command
VENT_REPEATS = 3  # a vent goes out this many times (datagrams get lost)
RTT_WINDOW = 2000  # round trips kept for the quantiles
LIVE_RTT_WINDOW = 200  # the latest round trips, for the live display (about a second at 200 Hz)
SEND_RING = 4096  # send times kept for matching echoes
# The receiver wakes at least every 2 ms (its socket timeout). A longer gap between its wakes is a
# pause of this process or of the machine (a collector pass, CPU steal, a long computation holding
# the interpreter), not of the link: silence the host did not watch is not counted towards the
# link-loss limit; a receiver kept from running for UNWATCHED_MAX_S is a lost link.
RX_PAUSE_S = 0.01
UNWATCHED_MAX_S = 0.25


def _quantile(values: list[float], q: float) -> float:
    if not values:
        return math.nan
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


class HardwareDevice(Device):
    kind = "hardware"
    realtime = True
    starts_vented = True  # the I/O module is vented until reset (docs/protocol.md)
    clock = "monotonic"

    def __init__(self, params: OrthosisParams, control_period_s: float,
                 device_params: DeviceParams | str | Path | None = None, address: str | None = None) -> None:
        if isinstance(device_params, DeviceParams):
            self.dp, self.params_file = device_params, "given"
        else:
            self.dp = load_device_params(device_params)
            self.params_file = str(device_params) if device_params is not None else "built-in device defaults"
        self.address = parse_address(address or self.dp.link.address)
        self.control_period_s = float(control_period_s)
        self.limit_mpa = min(params.pneumatics.pressure_max_mpa, self.dp.regulators.pressure_limit_mpa)
        link = self.dp.link
        self.state_timeout_s = link.state_timeout_s
        self.max_bad = link.max_bad_datagrams
        self.stuck_s = self.dp.supervision.stuck_sensor_s
        self.stuck_mpa = self.dp.supervision.stuck_command_mpa
        self._range = self.dp.sensor_range_rad
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()  # sending
        self._running = False
        self._thread: threading.Thread | None = None
        self._reset_state()

    def _reset_state(self) -> None:
        self.session = 0
        self._seq = 0
        self._reset_seq = 0  # the last reset sent: a vent the device reports before it is its past
        self._send_t = [(-1, 0.0)] * SEND_RING
        self._last_send = 0.0
        self._armed = False  # the loop has commanded: no more keep-alives
        self._stopped = False  # vented: no command goes out any more
        self._acked = False  # the device serves our session
        self._latest: tuple[proto.State, float] | None = None
        self._state_seq: int | None = None
        self._fault: DeviceFault | None = None
        self.fault_time: float | None = None
        self.opened_at: float | None = None
        self.states_received = 0
        self.states_lost = 0
        self.bad_total = 0
        self.bad_run = 0
        self.last_bad: str | None = None
        self.commands_sent = 0
        self.send_errors = 0
        self.refused_after_stop = 0
        self._rtt: deque = deque(maxlen=RTT_WINDOW)
        self._rtt_recent: deque = deque(maxlen=LIVE_RTT_WINDOW)
        self._last_echo = 0
        self._stuck: list[list | None] = [None, None]  # [value, since, min6, max6]
        self._last_cmd: tuple[float, ...] = (0.0,) * 6
        self._rx_wake = time.monotonic()  # the receiver's latest wake
        self._unwatched_s = 0.0  # time since the latest valid state that the receiver did not run
        self.host_pauses = 0  # pauses of this host longer than RX_PAUSE_S, seen by the receiver
        self.host_pause_max_s = 0.0
        self._last_pause = (-math.inf, 0.0)  # (end, length) of the receiver's latest pause

    # ------------------------------------------------------------------ contract
    @property
    def sensor_range_rad(self):
        return self._range

    @property
    def rest_criterion(self) -> tuple[float, float]:
        return (self.dp.supervision.rest_window_s, self.dp.supervision.rest_spread_rad)

    def open(self) -> None:
        if self._running:
            return
        self._reset_state()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.connect(self.address)  # datagrams from anywhere else are filtered by the kernel
        sock.settimeout(0.002)
        self._sock = sock
        self.session = secrets.randbelow(proto.U32_MAX) + 1
        self.opened_at = time.monotonic()
        self._running = True
        self._send(proto.Command(0, self.session, 0, (0.0,) * 6, reset=True))
        self._thread = threading.Thread(target=self._receive_loop, name="airgait-hardware-rx", daemon=True)
        self._thread.start()
        deadline = self.opened_at + self.dp.link.open_timeout_s
        while time.monotonic() < deadline and not (self._acked and self._latest is not None):
            time.sleep(0.002)
        # Not there yet: read() says link lost, and the session ends aborted with that reason.

    def close(self) -> None:
        if self._sock is not None:
            self.vent()
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def advance_to(self, time_s: float) -> None:
        if self._sock is None:
            raise DeviceError("hardware device is not open")

    def read(self) -> Measurement:
        if self._fault is not None:  # found by the receiver thread (a run of bad datagrams)
            self.vent()
            raise self._fault
        if self._sock is None:
            raise DeviceError("hardware device is not open")
        latest = self._latest
        now = time.monotonic()
        host, port = self.address
        if latest is None:
            waited = now - (self.opened_at or now)
            self._raise(LinkLost(f"no state from the device at {host}:{port} ({waited:.2f} s since open"
                                 f"{'; last datagram: ' + self.last_bad if self.last_bad else ''})"), now)
        st, recv_t = latest
        age = now - recv_t
        if age > self.state_timeout_s:
            st, recv_t, now, age = self._check_silence(latest, now)
        if st.faults:
            self._raise(DeviceReportedFault(f"the device reports: {', '.join(proto.fault_names(st.faults))}"), now)
        # A vent the host did not ask for, once it has commanded (before, the first command resets;
        # a state sampled before our last reset is the past).
        if st.vented and self._armed and not self._stopped and not proto.seq_newer(self._reset_seq, st.echo_seq):
            why = ("its watchdog saw no valid command for "
                   f"{self.dp.link.command_timeout_s * 1000:.0f} ms" if st.status & proto.STATUS_WATCHDOG
                   else "a vent request" if st.status & proto.STATUS_VENT_REQUESTED else "no reset since power-up")
            pause_end, pause_s = self._last_pause
            if st.status & proto.STATUS_WATCHDOG and pause_s > 0.5 * self.dp.link.command_timeout_s \
                    and now - pause_end < 1.0:  # the likely cause, said with it
                why += (f"; this host was paused for {pause_s * 1000:.0f} ms just before, "
                        "and sent no command meanwhile")
            self._raise(DeviceReportedFault(f"the device vented on its own ({why}); it stays vented until a reset"),
                        now)
        for j, (name, value) in enumerate((("hip", st.hip_rad), ("knee", st.knee_rad))):
            lo, hi = self._range[j]
            if not (math.isfinite(value) and lo <= value <= hi):
                self._raise(SensorOutOfRange(f"{name} potentiometer reads {value:.3f} rad, outside its calibrated "
                                             f"range [{lo:.3f}, {hi:.3f}] rad"), now)
            self._check_stuck(j, name, value, now)
        return Measurement(recv_t, st.hip_rad, st.knee_rad, st.pressure_mpa, age_s=age)

    def command(self, pressure_mpa: Sequence[float]) -> None:
        if self._stopped:
            self.refused_after_stop += 1
            raise DeviceError("hardware device is vented (stopped): no command is sent after a stop")
        if self._sock is None:
            raise DeviceError("hardware device is not open")
        p, bad = proto.clamp_setpoints(pressure_mpa, self.limit_mpa)
        if bad:
            self.vent()
            raise DeviceError(f"set-points {tuple(pressure_mpa)!r} are not six numbers: vented")
        if not self._armed:
            # The first command of the session: reset first (zeros), in case the device's watchdog
            # tripped while the session was preparing (a long pause of this process, e.g. the
            # collection before the loop). Nothing has been commanded yet, so this resumes nothing.
            for _ in range(2):
                self._send(proto.Command(0, self.session, 0, (0.0,) * 6, reset=True))
            self._armed = True
        self._last_cmd = p
        for st in self._stuck:
            if st is not None:
                lo, hi = st[2], st[3]
                for i, x in enumerate(p):
                    if x < lo[i]:
                        lo[i] = x
                    elif x > hi[i]:
                        hi[i] = x
        self._send(proto.Command(0, self.session, 0, p))

    def vent(self) -> None:
        """Vent now (any thread, whatever the loop is doing); nothing but vents after it."""
        self._stopped = True
        if self._sock is None:
            return
        for _ in range(VENT_REPEATS):
            self._send(proto.Command(0, self.session, 0, (0.0,) * 6, vent=True))

    # ------------------------------------------------------------------ internals
    def _unwatched(self, now: float) -> float:
        """Time since the latest valid state during which the receiver did not run."""
        pending = now - self._rx_wake
        return self._unwatched_s + (pending if pending > RX_PAUSE_S else 0.0)

    def _check_silence(self, latest: tuple[proto.State, float], now: float):
        """The latest state is older than the limit: is the link silent, or was this host paused?

        Silence counts only while the host was watching: after a pause of its own (the device, or
        an emulator in this process, may have been paused with it), the host keeps watching until
        the silence it saw reaches the limit, or a fresh state arrives. Only the receiver thread
        reads the socket (two readers would take states out of order): waiting here lets it run,
        and states waiting in the socket's buffer then prove the device alive (this process was
        late, not the link; the lateness is the pacer's to report). A receiver that does not run
        while this thread waits for it for UNWATCHED_MAX_S is a lost link whatever stops it. (The
        reader's own pause does not count towards that: after a pause of the whole process, e.g. a
        collection holding the interpreter, this thread may run before the receiver does.)
        """
        host, port = self.address
        st, recv_t = latest
        age = now - recv_t
        # how long this thread has run (in steps shorter than a pause) since the receiver's latest wake
        rx_seen, waited, before = self._rx_wake, 0.0, now
        while age > self.state_timeout_s:
            unwatched = self._unwatched(now)
            silence = age - unwatched
            if self._rx_wake != rx_seen:
                rx_seen, waited = self._rx_wake, 0.0
            elif now - before < RX_PAUSE_S:
                waited += now - before
            before = now
            # (one that runs again takes the states that waited for it before this loop looks again)
            if silence > self.state_timeout_s or waited > UNWATCHED_MAX_S:
                paused = f"; this host was paused for {unwatched * 1000:.0f} ms of it" if unwatched > 0.0005 else ""
                self._raise(LinkLost(f"no valid state from {host}:{port} for {age * 1000:.0f} ms "
                                     f"(limit {self.state_timeout_s * 1000:.0f} ms{paused})"), now)
            time.sleep(0.0005)
            st, recv_t = self._latest
            now = time.monotonic()
            age = now - recv_t
        return st, recv_t, now, age

    def _raise(self, fault: DeviceFault, now: float):
        if self._fault is None:
            self._fault = fault
            self.fault_time = now
        self.vent()
        raise self._fault

    def _send(self, cmd: proto.Command) -> None:
        sock = self._sock
        if sock is None:
            return
        with self._lock:
            self._seq = (self._seq + 1) % proto.SEQ_MODULUS or 1
            now = time.monotonic()
            data = proto.encode_command(cmd._replace(seq=self._seq, time_us=int(now * 1e6)))
            self._send_t[self._seq % SEND_RING] = (self._seq, now)
            if cmd.reset:
                self._reset_seq = self._seq
            self._last_send = now
            try:
                sock.send(data)
                self.commands_sent += 1
            except OSError:  # e.g. nobody listening (ICMP port unreachable): the state side sees it
                self.send_errors += 1

    def _receive_loop(self) -> None:
        sock = self._sock
        self._rx_wake = time.monotonic()
        while self._running and sock is not None:
            try:
                data = sock.recv(2048)
            except socket.timeout:
                data = None
            except OSError:
                data = None
                time.sleep(0.002)
            now = time.monotonic()
            gap = now - self._rx_wake
            if gap > RX_PAUSE_S:
                self._unwatched_s += gap
                self.host_pauses += 1
                if gap > self.host_pause_max_s:
                    self.host_pause_max_s = gap
                self._last_pause = (now, gap)
            self._rx_wake = now
            if data is not None:
                try:
                    self._on_datagram(data, now)  # this thread is the socket's only reader
                except Exception as error:  # never let a datagram kill the receiver
                    self._bad(f"internal: {type(error).__name__}")
            if not self._armed and not self._stopped and now - self._last_send >= KEEPALIVE_S:
                latest = self._latest
                relatch = latest is not None and latest[0].vented
                self._send(proto.Command(0, self.session, 0, (0.0,) * 6, reset=not self._acked or relatch))

    def _bad(self, why: str) -> None:
        self.bad_total += 1
        self.bad_run += 1
        self.last_bad = why
        if self.bad_run >= self.max_bad and self._fault is None:
            self._fault = LinkLost(f"{self.bad_run} invalid or out-of-order state datagrams in a row (last: {why})")
            self.fault_time = time.monotonic()

    def _on_datagram(self, data: bytes, now: float) -> None:
        try:
            st = proto.decode_state(data)
        except proto.ProtocolError as error:
            self._bad(f"{error.check}: {error}")
            return
        if st.session != self.session:
            if self._acked:
                self._bad(f"state for session {st.session}, not ours ({self.session})")
            return  # before the device takes our reset: its states for the previous session
        if self._state_seq is not None:
            if not proto.seq_newer(st.seq, self._state_seq):
                self._bad(f"state {st.seq} not newer than {self._state_seq} (replayed or late)")
                return
            self.states_lost += proto.seq_gap(st.seq, self._state_seq)
        self._state_seq = st.seq
        self._acked = True
        self.bad_run = 0
        self.states_received += 1
        if st.echo_seq and st.echo_seq != self._last_echo:
            self._last_echo = st.echo_seq
            seq, sent = self._send_t[st.echo_seq % SEND_RING]
            if seq == st.echo_seq:
                rtt = now - sent - st.echo_hold_us * 1e-6
                if rtt >= 0.0:
                    self._rtt.append(rtt)
                    self._rtt_recent.append(rtt)
        self._unwatched_s = 0.0
        self._latest = (st, now)

    def _check_stuck(self, j: int, name: str, value: float, now: float) -> None:
        if self.stuck_s is None:
            return
        st = self._stuck[j]
        if st is None or st[0] != value:
            self._stuck[j] = [value, now, list(self._last_cmd), list(self._last_cmd)]
            return
        if now - st[1] >= self.stuck_s:
            moved = max(h - l for l, h in zip(st[2], st[3]))
            if moved > self.stuck_mpa:
                self._raise(StuckSensor(f"{name} potentiometer has read {value:.4f} rad for {now - st[1]:.2f} s "
                                        f"while its commands changed by {moved:.3f} MPa"), now)

    # ------------------------------------------------------------------ reporting
    @property
    def last_state_time(self) -> float | None:
        """When the latest valid state arrived (time.monotonic()), None before the first."""
        latest = self._latest
        return latest[1] if latest else None

    def link_summary(self) -> dict:
        """What the dashboard shows, cheap and lock-free (the loop thread calls it ~10 times a
        second): connected, the round trip's p50/p99 over the latest LIVE_RTT_WINDOW echoes [ms],
        loss both ways since open (fractions), the latest state's age [ms]."""
        latest = self._latest
        now = time.monotonic()
        recent = sorted(self._rtt_recent)  # a copy made under the GIL; at most LIVE_RTT_WINDOW
        n = len(recent)
        st = latest[0] if latest else None
        total = self.states_received + self.states_lost
        cmd_loss = None
        if st is not None and st.echo_seq:
            cmd_loss = max(0.0, 1.0 - st.commands_received / st.echo_seq)
        return {
            "connected": bool(self._acked and self._fault is None and not self._stopped and latest is not None
                              and now - latest[1] <= self.state_timeout_s),
            "rtt_ms": recent[n // 2] * 1000 if n else None,
            "rtt_p99_ms": recent[min(n - 1, int(0.99 * n))] * 1000 if n else None,
            "state_loss": self.states_lost / total if total else 0.0,
            "command_loss": cmd_loss,
            "state_age_ms": (now - latest[1]) * 1000 if latest else None,
        }

    def link_state(self) -> dict:
        """Round-trip time, loss both ways, bad datagrams, device status: for a server to poll."""
        latest = self._latest
        now = time.monotonic()
        rtts = list(self._rtt)
        st = latest[0] if latest else None
        sent_then = st.echo_seq if st else 0  # commands we had sent when the device last echoed
        cmd_loss = (1.0 - st.commands_received / sent_then) if st and sent_then else math.nan
        total = self.states_received + self.states_lost
        host, port = self.address
        return {
            "address": f"{host}:{port}",
            "connected": bool(self._acked and self._fault is None and latest is not None
                              and now - latest[1] <= self.state_timeout_s),
            "session": self.session,
            "state_age_ms": (now - latest[1]) * 1000 if latest else None,
            "rtt_ms": {
                "last": rtts[-1] * 1000 if rtts else None,
                "p50": _quantile(rtts, 0.5) * 1000 if rtts else None,
                "p99": _quantile(rtts, 0.99) * 1000 if rtts else None,
                "max": max(rtts) * 1000 if rtts else None,
                "samples": len(rtts),
            },
            "states_received": self.states_received,
            "states_lost": self.states_lost,
            "state_loss": self.states_lost / total if total else 0.0,
            "commands_sent": self.commands_sent,
            "commands_received_by_device": st.commands_received if st else 0,
            "command_loss": None if math.isnan(cmd_loss) else max(0.0, cmd_loss),
            "commands_rejected_by_device": st.commands_rejected if st else 0,
            "bad_datagrams": self.bad_total,
            "last_bad_datagram": self.last_bad,
            "send_errors": self.send_errors,
            "host_pauses": self.host_pauses,
            "host_pause_max_ms": self.host_pause_max_s * 1000,
            "device_vented": bool(st.vented) if st else None,
            "device_faults": proto.fault_names(st.faults) if st else [],
            "fault": self._fault.reason if self._fault else None,
            "stopped": self._stopped,
        }

    def describe(self) -> dict:
        host, port = self.address
        return {
            "kind": self.kind,
            "realtime": self.realtime,
            "clock": self.clock,
            "address": f"{host}:{port}",
            "protocol_version": proto.PROTOCOL_VERSION,
            "device_params": self.params_file,
            "device_params_values": self.dp.model_dump(mode="json"),
            "pressure_limit_mpa": self.limit_mpa,
            "link": self.link_state(),
        }


def probe_device(address: str | tuple[str, int], timeout_s: float = 0.1) -> dict:
    """Whether a device answers at ``address``, without disturbing it: one status query
    (FLAG_QUERY, docs/protocol.md), which the device answers with one state and which changes
    nothing (no reset, no host, no watchdog feed), so it is safe while another host runs a
    session. Blocks up to ``timeout_s``: call it off an event loop. Returns ``answered``, the
    round trip, and what the device says (the session it serves, vented, status and fault names),
    or why not (``detail``)."""
    host, port = parse_address(address) if isinstance(address, str) else address
    out: dict = {"address": f"{host}:{port}", "answered": False, "rtt_ms": None, "session": None, "vented": None,
                 "status": [], "faults": [], "detail": None}
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.connect((host, port))
        sent = time.monotonic()
        sock.send(proto.encode_command(proto.Command(1, 0, int(sent * 1e6), (0.0,) * 6, query=True)))
        deadline = sent + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                out["detail"] = f"no answer from {host}:{port} within {timeout_s * 1000:.0f} ms"
                return out
            sock.settimeout(left)
            try:
                data = sock.recv(2048)
            except socket.timeout:
                continue
            try:
                st = proto.decode_state(data)
            except proto.ProtocolError as error:
                out["detail"] = f"an invalid datagram ({error.check}): {error}"
                continue
            out.update(answered=True, rtt_ms=(time.monotonic() - sent) * 1000, session=st.session,
                       vented=st.vented, status=proto.status_names(st.status), faults=proto.fault_names(st.faults),
                       detail="answers" + (" (vented until a reset)" if st.vented else ""))
            return out
    except ConnectionRefusedError:
        out["detail"] = f"nothing listens at {host}:{port} (port unreachable)"
        return out
    except OSError as error:
        out["detail"] = f"cannot reach {host}:{port}: {error.strerror or error}"
        return out
    finally:
        sock.close()
