"""The device emulator: the simulator's plant in real time, behind the rig's UDP protocol.

It plays the real-time I/O module of docs/protocol.md: every millisecond it takes the commands
that arrived, applies the device-side rules, integrates the plant (controller/sim/plant.py, with
any effects: a rig that differs from the model) to the wall clock, and every state period sends
the sensors to the host. The rules, as a real controller must implement them:

* invalid datagrams (size, magic, version, kind, CRC, flags, set-points not finite, negative or
  above the pressure limit) are rejected whole and counted;
* a reset (all set-points zero) starts a command session and clears a latched vent; the device
  starts latched (power-up) and nothing moves before a reset;
* within a session, only a command newer than the last one is valid (replays, duplicates and
  late datagrams are rejected);
* a vent flag, or no valid command for ``command_timeout_s`` (100 ms), vents all six regulators
  and latches: later commands are acknowledged but not applied until a reset.

Calibration comes from the device parameter file: a set-point becomes a DAC voltage (volts per
MPa, offset, quantization) and back; an angle becomes a potentiometer voltage, is quantized by
the ADC and converted back. Injected faults (``EmulatorFault``: a stuck or out-of-range sensor,
silence, a supply fault) and random datagram loss let tests play a misbehaving rig. It can record
its true state, one row per cycle, to a CSV file (``time_s`` on its own clock, ``monotonic_s`` on
the computer's ``time.monotonic()``, which other processes share), and its events (resets, vents,
watchdog trips) as they happen to a JSON-lines file (``events=``, ``--events FILE``), stamped on
the same clock: what a test times a stop against. A status query (FLAG_QUERY) is answered with
one state to its sender and changes nothing.
"""

from __future__ import annotations

import csv
import json
import math
import random
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, NamedTuple, Sequence

from controller.devices.device_params import DeviceParams, load_device_params
from controller.interface import protocol as proto
from controller.model.facts import HANGING_POSTURE_RAD, MUSCLE_NAMES
from controller.model.params import OrthosisParams
from controller.sim.effects import Effect
from controller.sim.plant import Plant, PlantModel

TICK_S = 0.001  # the I/O cycle
WATCHDOG_MARGIN_S = 0.010  # trip this much before the timeout: the outputs at zero by it despite OS jitter
SPIN_S = 0.0015  # busy-wait this last part before a watchdog deadline
EMULATOR_FAULT_KINDS = ("stuck", "out_of_range", "silence", "supply")
RECORD_COLUMNS = ("time_s", "monotonic_s", "session", "last_seq", "latched", "watchdog",
                  *(f"{m}_setpoint_mpa" for m in MUSCLE_NAMES), *(f"{m}_pressure_mpa" for m in MUSCLE_NAMES),
                  "hip_rad", "knee_rad", "hip_rad_s", "knee_rad_s", "hip_sensor_rad", "knee_sensor_rad")


class EmulatorFault(NamedTuple):
    """A fault the emulator plays, ``at_s`` seconds after the first reset it accepts."""

    kind: str  # stuck | out_of_range | silence | supply
    joint: str | None
    at_s: float

    def spec(self) -> str:
        return f"{self.kind}{':' + self.joint if self.joint else ''}@{self.at_s:g}"


def parse_emulator_fault(text: str) -> EmulatorFault:
    """``kind[:joint]@seconds``: stuck:hip@1.5, out_of_range:knee@2, silence@1, supply@3."""
    head, sep, at = text.partition("@")
    kind, _, joint = head.partition(":")
    kind, joint = kind.strip(), joint.strip() or None
    if kind not in EMULATOR_FAULT_KINDS:
        raise ValueError(f"fault '{text}': unknown kind '{kind}'; known: {', '.join(EMULATOR_FAULT_KINDS)}")
    if kind in ("stuck", "out_of_range") and joint not in ("hip", "knee"):
        raise ValueError(f"fault '{text}': {kind} needs a joint, hip or knee ({kind}:hip@1.5)")
    if kind in ("silence", "supply") and joint is not None:
        raise ValueError(f"fault '{text}': {kind} takes no joint")
    try:
        at_s = float(at) if sep else 0.0
    except ValueError:
        raise ValueError(f"fault '{text}': time '{at}' is not a number") from None
    if not (math.isfinite(at_s) and at_s >= 0.0):
        raise ValueError(f"fault '{text}': time must be >= 0 s")
    return EmulatorFault(kind, joint, at_s)


@dataclass
class EmulatorStats:
    datagrams: int = 0
    commands_valid: int = 0
    commands_rejected: int = 0
    rejected_by_check: dict = field(default_factory=dict)
    dropped_in: int = 0  # injected loss
    dropped_out: int = 0
    states_sent: int = 0
    resets: int = 0
    watchdog_trips: int = 0
    vent_requests: int = 0
    queries: int = 0  # status queries answered
    max_setpoint_mpa: float = 0.0  # the highest set-point the regulators were ever given
    max_cycle_s: float = 0.0  # the longest gap between two cycles (real-time jitter)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class Emulator:
    """The rig behind the protocol. ``start()`` runs it in a thread; ``run()`` blocks."""

    def __init__(
        self,
        params: OrthosisParams,
        device_params: DeviceParams | None = None,
        effects: Iterable[Effect] = (),
        seed: int = 0,
        host: str = "127.0.0.1",
        port: int | None = None,
        record: str | Path | None = None,
        loss: float = 0.0,
        faults: Sequence[EmulatorFault] = (),
        initial_state: Sequence[float] | None = None,
        events: str | Path | None = None,
    ) -> None:
        self.dp = device_params if device_params is not None else load_device_params()
        if not 0.0 <= loss < 1.0:
            raise ValueError(f"loss must be a fraction in [0, 1), got {loss}")
        self.loss = float(loss)
        self.effects = tuple(effects)
        self.faults = tuple(faults)
        self.limit_mpa = self.dp.regulators.pressure_limit_mpa
        self.timeout_s = self.dp.link.command_timeout_s
        self.state_period_s = self.dp.link.state_period_s
        self.model = PlantModel.build(params, self.effects)
        self.plant = Plant(self.model, TICK_S, seed=seed)
        state = tuple(initial_state) if initial_state is not None else (*HANGING_POSTURE_RAD, 0.0, 0.0)
        self.plant.reset(*state)
        self._rng = random.Random(seed ^ 0x5EED)
        if port is None:
            port = self.dp.link.host_port[1]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, int(port)))
        self.sock.setblocking(False)
        self.host, self.port = self.sock.getsockname()[:2]
        self.stats = EmulatorStats()
        self.events: list[tuple[float, str]] = []  # (time_s, what): resets, vents, watchdog trips
        # device-side state
        self.latched = True
        self.latch_status = proto.STATUS_POWER_UP
        self.session = 0
        self.last_seq = 0
        self.last_valid_s: float | None = None
        self.echo_seq = 0
        self.echo_at_s = 0.0
        self.rx = 0
        self.host_addr = None
        self.setpoint_mpa = [0.0] * 6
        self.state_seq = 0
        self.session_start_s: float | None = None
        self.silenced = False
        self._stuck: dict[str, float] = {}
        self._record_path = Path(record) if record is not None else None
        self._events_file = Path(events).open("a", encoding="utf-8") if events is not None else None
        self._record_file = None
        self._writer = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0

    # ------------------------------------------------------------------ control
    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def start(self) -> "Emulator":
        self._thread = threading.Thread(target=self.run, name="airgait-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close()

    def silence(self, on: bool = True) -> None:
        """Stop (or resume) answering: no state datagrams go out; commands are still taken."""
        self.silenced = bool(on)

    def _close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
        if self._record_file is not None:
            self._record_file.close()
            self._record_file = None
        if self._events_file is not None:
            self._events_file.close()
            self._events_file = None

    def _event(self, now: float, what: str) -> None:
        """An event: kept (``events``) and, with ``events=``, written and flushed at once (a line
        of JSON: the shared monotonic clock, this device's clock, the event, the session)."""
        self.events.append((now, what))
        if self._events_file is not None:
            self._events_file.write(json.dumps({"monotonic_s": round(now + self._t0, 6), "time_s": round(now, 6),
                                                "event": what, "session": self.session}) + "\n")
            self._events_file.flush()

    # ------------------------------------------------------------------ the cycle
    def run(self, duration_s: float | None = None) -> None:
        """The device's I/O cycle, until ``stop()`` (or ``duration_s``)."""
        if self._record_path is not None:
            self._record_file = self._record_path.open("w", newline="", encoding="utf-8")
            self._writer = csv.writer(self._record_file)
            self._writer.writerow(RECORD_COLUMNS)
        self._t0 = time.monotonic()
        next_state = 0.0
        last = 0.0
        rows = 0
        try:
            while not self._stop.is_set():
                now = self.now_s()
                if duration_s is not None and now >= duration_s:
                    break
                if now - last > self.stats.max_cycle_s:
                    self.stats.max_cycle_s = now - last
                last = now
                self._receive(now)
                self._play_faults(now)
                self._watchdog(now)
                self.plant.command(self.setpoint_mpa)
                self.plant.advance_to(now)
                if now >= next_state:
                    self._send_state(now)
                    next_state += self.state_period_s
                    if next_state < now:
                        next_state = now + self.state_period_s
                if self._writer is not None:
                    self._record(now)
                    rows += 1
                    if rows % 50 == 0:
                        self._record_file.flush()
                # sleep to the next cycle, or to the watchdog's deadline if that comes first (the
                # last 1.5 ms before a deadline spinning: a sleep can oversleep by a millisecond)
                wake = now + TICK_S
                deadline = None
                if not self.latched and self.last_valid_s is not None:
                    deadline = self.last_valid_s + self.timeout_s - WATCHDOG_MARGIN_S
                if deadline is not None and deadline <= wake:
                    delay = deadline - self.now_s() - SPIN_S
                    if delay > 0:
                        time.sleep(delay)
                    while self.now_s() < deadline:
                        pass
                else:
                    delay = wake - self.now_s()
                    if delay > 0:
                        time.sleep(delay)
        finally:
            self.setpoint_mpa = [0.0] * 6
            if self._record_file is not None:
                self._record_file.flush()

    def _receive(self, now: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.stats.datagrams += 1
            if self.loss and self._rng.random() < self.loss:
                self.stats.dropped_in += 1
                continue
            try:
                why = self._handle(data, addr, now)
            except Exception as error:  # never let a datagram stop the device
                why = f"internal: {type(error).__name__}"
            if why is not None:
                self.stats.commands_rejected += 1
                self.stats.rejected_by_check[why] = self.stats.rejected_by_check.get(why, 0) + 1

    def _handle(self, data: bytes, addr, now: float) -> str | None:
        """Apply one datagram; returns why it was rejected (None: valid)."""
        try:
            cmd = proto.decode_command(data)
        except proto.ProtocolError as error:
            return error.check
        if cmd.query:  # not a command: one state back to whoever asks; nothing else changes
            self.stats.queries += 1
            if not self.silenced:
                self._send_state(now, to=addr)
            return None
        if any(p > self.limit_mpa + 1e-6 for p in cmd.pressure_mpa):
            return "above_limit"
        if cmd.reset:
            if any(p != 0.0 for p in cmd.pressure_mpa):
                return "reset_with_pressure"
            if cmd.session == self.session and not proto.seq_newer(cmd.seq, self.last_seq):
                return "replay"
            if cmd.session != self.session:
                self.rx = 0
            self.session, self.last_seq, self.host_addr = cmd.session, cmd.seq, addr
            self.latched, self.latch_status = False, 0
            self.stats.resets += 1
            self._event(now, "reset")
            if self.session_start_s is None:
                self.session_start_s = now
        else:
            if self.session == 0 or cmd.session != self.session:
                return "session"
            if addr != self.host_addr:
                return "address"
            if not proto.seq_newer(cmd.seq, self.last_seq):
                return "replay"
            self.last_seq = cmd.seq
        self.rx += 1
        self.stats.commands_valid += 1
        self.last_valid_s = now
        self.echo_seq, self.echo_at_s = cmd.seq, now
        if cmd.vent:
            if not self.latched:
                self._event(now, "vent")
            self.stats.vent_requests += 1
            self._latch(proto.STATUS_VENT_REQUESTED)
        elif not self.latched:
            reg = self.dp.regulators
            sp = [min(max(reg.mpa(reg.volts(p)), 0.0), self.limit_mpa) for p in cmd.pressure_mpa]
            self.setpoint_mpa = sp
            top = max(sp)
            if top > self.stats.max_setpoint_mpa:
                self.stats.max_setpoint_mpa = top
        return None

    def _latch(self, why: int) -> None:
        if not self.latched:
            self.latch_status = why
        self.latched = True
        self.setpoint_mpa = [0.0] * 6

    def _watchdog(self, now: float) -> None:
        if self.latched or self.last_valid_s is None:
            return
        if now - self.last_valid_s >= self.timeout_s - WATCHDOG_MARGIN_S:
            self._latch(proto.STATUS_WATCHDOG)
            self.stats.watchdog_trips += 1
            self._event(now, "watchdog")

    def _play_faults(self, now: float) -> None:
        if self.session_start_s is None:
            return
        t = now - self.session_start_s
        for f in self.faults:
            if t < f.at_s:
                continue
            if f.kind == "silence":
                self.silenced = True
            elif f.kind == "stuck" and f.joint not in self._stuck:
                self._stuck[f.joint] = math.nan  # frozen at the next sample

    def _active(self, kind: str, joint: str | None = None) -> bool:
        if self.session_start_s is None:
            return False
        t = self.now_s() - self.session_start_s
        return any(f.kind == kind and f.joint == joint and t >= f.at_s for f in self.faults)

    def _sense(self) -> tuple[float, float, int]:
        hip, knee = self.plant.sense()
        faults = 0
        out = []
        for name, value in (("hip", hip), ("knee", knee)):
            if self._active("out_of_range", name):
                lo, hi = getattr(self.dp.potentiometers, name).calibrated_range_rad
                value = hi + 0.3
            value, ok = self.dp.potentiometers.sample(name, value)
            if not ok:
                faults |= proto.FAULT_SENSOR
            if name in self._stuck:
                if math.isnan(self._stuck[name]):
                    self._stuck[name] = value
                value = self._stuck[name]
            out.append(value)
        if self._active("supply"):
            faults |= proto.FAULT_SUPPLY
        return out[0], out[1], faults

    def _send_state(self, now: float, to=None) -> None:
        """A state to the host, every state period; ``to``: the answer to a query (its sender; the
        sequence number is the last one sent, not a new one: the host sees no gap)."""
        if (self.host_addr is None and to is None) or self.silenced:
            return
        hip, knee, faults = self._sense()
        status = self.latch_status | (proto.STATUS_VENTED if self.latched else 0)
        if to is None:
            self.state_seq = (self.state_seq + 1) % proto.SEQ_MODULUS
        st = proto.State(
            seq=self.state_seq, session=self.session, time_us=int(now * 1e6), echo_seq=self.echo_seq,
            echo_hold_us=int((now - self.echo_at_s) * 1e6) if self.echo_seq else 0,
            commands_received=self.rx, commands_rejected=self.stats.commands_rejected, status=status, faults=faults,
            hip_rad=hip, knee_rad=knee,
            pressure_mpa=tuple(self.plant.state.pressure_mpa) if self.dp.regulators.measures_pressure else None,
        )
        if to is None and self.loss and self._rng.random() < self.loss:
            self.stats.dropped_out += 1
            return
        try:
            self.sock.sendto(proto.encode_state(st), to or self.host_addr)
            self.stats.states_sent += 0 if to else 1
        except OSError:
            pass

    def _record(self, now: float) -> None:
        st = self.plant.state
        o1, o2 = self.model.sensor_offset_rad
        self._writer.writerow((
            f"{now:.6f}", f"{now + self._t0:.6f}", self.session, self.last_seq, int(self.latched),
            int(bool(self.latch_status & proto.STATUS_WATCHDOG)),
            *(f"{p:.6f}" for p in self.setpoint_mpa), *(f"{p:.6f}" for p in st.pressure_mpa),
            f"{st.hip_rad:.6f}", f"{st.knee_rad:.6f}", f"{st.hip_rad_s:.6f}", f"{st.knee_rad_s:.6f}",
            f"{st.hip_rad + o1:.6f}", f"{st.knee_rad + o2:.6f}",
        ))

    def describe(self) -> dict:
        return {
            "address": self.address, "effects": [e.spec() for e in self.effects],
            "faults": [f.spec() for f in self.faults], "loss": self.loss, "latched": self.latched,
            "stats": self.stats.as_dict(),
        }
