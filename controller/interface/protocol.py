"""The rig's UDP protocol: command and state datagrams, packed and checked (standard library only).

docs/protocol.md is the specification (layouts, byte order, the rules of both sides); this module
is its codec and holds no state: no sockets, no clocks. Both the host adapter
(controller/devices/hardware.py) and the emulator (controller/devices/emulator.py) use it, and a
real-time controller implements the same layouts from the document.

Every datagram is big-endian (network byte order), starts with the magic ``b"AG"``, a version
byte and a kind byte, and ends with a CRC-32 (zlib's, the IEEE 802.3 polynomial) of all the bytes
before it. A datagram of the wrong size, magic, version or kind, or with a bad CRC, is invalid as a
whole: :class:`ProtocolError` says which check failed (``.check``).
"""

from __future__ import annotations

import math
import struct
import zlib
from typing import NamedTuple, Sequence

MAGIC = b"AG"
PROTOCOL_VERSION = 1
KIND_COMMAND = 1
KIND_STATE = 2
N_SETPOINTS = 6
SEQ_MODULUS = 1 << 32

# Command flags.
FLAG_VENT = 0x0001  # vent all six regulators now, and stay vented until a reset
FLAG_RESET = 0x0002  # clear a latched vent (watchdog or vent flag); starts a new command session
FLAG_QUERY = 0x0004  # a status query: answered with one state to its sender, changes nothing (alone, zeros)
COMMAND_FLAGS = FLAG_VENT | FLAG_RESET | FLAG_QUERY

# State status bits.
STATUS_VENTED = 0x0001  # every regulator is commanded to zero by a latched vent
STATUS_WATCHDOG = 0x0002  # the latch was set by the command watchdog (no valid command for 100 ms)
STATUS_VENT_REQUESTED = 0x0004  # the latch was set by a command's vent flag
STATUS_POWER_UP = 0x0008  # the latch is the power-up state: no reset since the device started
STATUS_PRESSURE_MEASURED = 0x0010  # the six pressure fields hold measured regulator outputs

# State fault bits (the device's own diagnosis; any of them is a fault for the host).
FAULT_SUPPLY = 0x0001  # supply pressure lost or low
FAULT_REGULATOR = 0x0002  # a regulator reports an error
FAULT_SENSOR = 0x0004  # a potentiometer voltage outside the ADC's range (open or short circuit)
FAULT_OVERRUN = 0x0008  # the device missed its own I/O cycle
FAULT_NAMES = {FAULT_SUPPLY: "supply pressure lost", FAULT_REGULATOR: "regulator error",
               FAULT_SENSOR: "potentiometer signal out of the ADC's range", FAULT_OVERRUN: "device I/O overrun"}

_HEADER = "2sBBII"  # magic, version, kind, seq, session
_COMMAND = struct.Struct("!" + _HEADER + "QHH6f")  # + time_us, flags, reserved, set-points
_STATE = struct.Struct("!" + _HEADER + "QIIIIHH2f6f")  # + time_us, echo_seq, echo_hold_us, rx, rejected,
#                                                         status, faults, hip, knee, pressures
_CRC = struct.Struct("!I")
COMMAND_SIZE = _COMMAND.size + _CRC.size  # 52 bytes
STATE_SIZE = _STATE.size + _CRC.size  # 76 bytes
U32_MAX = SEQ_MODULUS - 1


class ProtocolError(ValueError):
    """An invalid datagram; ``check`` names the failed check (size, magic, version, kind, crc, value)."""

    def __init__(self, check: str, message: str) -> None:
        super().__init__(message)
        self.check = check


class Command(NamedTuple):
    """Host -> device, once per control period."""

    seq: int  # u32, +1 per datagram within a session (wraps)
    session: int  # u32, chosen by the host at each start; a reset begins it
    time_us: int  # u64, the host's monotonic clock when sent [us]
    pressure_mpa: tuple[float, ...]  # six regulator set-points (MUSCLE_NAMES order)
    vent: bool = False
    reset: bool = False
    query: bool = False  # a status query (FLAG_QUERY): not a command; valid only alone, with zero set-points


class State(NamedTuple):
    """Device -> host, at the device's own period."""

    seq: int  # u32, +1 per datagram since the device started (wraps)
    session: int  # u32, the command session the device serves (0 before any reset)
    time_us: int  # u64, the device's clock when the sensors were sampled [us]
    echo_seq: int  # seq of the last valid command received (0: none in this session)
    echo_hold_us: int  # how long that command had been held when this state was sampled [us]
    commands_received: int  # valid commands in this session
    commands_rejected: int  # invalid or out-of-order commands since the device started
    status: int  # STATUS_* bits
    faults: int  # FAULT_* bits
    hip_rad: float
    knee_rad: float
    pressure_mpa: tuple[float, ...] | None  # measured regulator outputs (None: not measured)

    @property
    def vented(self) -> bool:
        return bool(self.status & STATUS_VENTED)


def _crc(body: bytes) -> bytes:
    return _CRC.pack(zlib.crc32(body) & 0xFFFFFFFF)


def _check_frame(data: bytes, size: int, kind: int) -> None:
    if len(data) != size:
        raise ProtocolError("size", f"datagram of {len(data)} bytes, expected {size}")
    if data[:2] != MAGIC:
        raise ProtocolError("magic", f"datagram starts with {bytes(data[:2])!r}, not {MAGIC!r}")
    if data[2] != PROTOCOL_VERSION:
        raise ProtocolError("version", f"protocol version {data[2]}, this side speaks {PROTOCOL_VERSION}")
    if data[3] != kind:
        raise ProtocolError("kind", f"datagram kind {data[3]}, expected {kind}")
    if data[-4:] != _crc(data[:-4]):
        raise ProtocolError("crc", "CRC-32 does not match the datagram")


def _u32(name: str, value: int) -> int:
    if not (isinstance(value, int) and 0 <= value <= U32_MAX):
        raise ValueError(f"{name} must be an unsigned 32-bit integer, got {value!r}")
    return value


def encode_command(cmd: Command) -> bytes:
    """Pack a command. Set-points must be six finite numbers >= 0 (the host clamps before)."""
    if cmd.query and (cmd.vent or cmd.reset or any(cmd.pressure_mpa)):
        raise ValueError("a query goes alone (no vent, no reset) with zero set-points")
    p = tuple(float(x) for x in cmd.pressure_mpa)
    if len(p) != N_SETPOINTS:
        raise ValueError(f"a command holds {N_SETPOINTS} set-points, got {len(p)}")
    if not all(math.isfinite(x) and x >= 0.0 for x in p):
        raise ValueError(f"set-points must be finite and >= 0 MPa, got {p}")
    flags = (FLAG_VENT if cmd.vent else 0) | (FLAG_RESET if cmd.reset else 0) | (FLAG_QUERY if cmd.query else 0)
    body = _COMMAND.pack(MAGIC, PROTOCOL_VERSION, KIND_COMMAND, _u32("seq", cmd.seq), _u32("session", cmd.session),
                         int(cmd.time_us) & 0xFFFFFFFFFFFFFFFF, flags, 0, *p)
    return body + _crc(body)


def decode_command(data: bytes) -> Command:
    """Unpack and check a command datagram; raises ProtocolError."""
    _check_frame(data, COMMAND_SIZE, KIND_COMMAND)
    _, _, _, seq, session, time_us, flags, reserved, *p = _COMMAND.unpack(data[:-4])
    if flags & ~COMMAND_FLAGS or reserved:
        raise ProtocolError("value", f"unknown command flags 0x{flags:04x} / reserved 0x{reserved:04x}")
    if not all(math.isfinite(x) and x >= 0.0 for x in p):
        raise ProtocolError("value", f"set-points must be finite and >= 0 MPa, got {tuple(p)}")
    if flags & FLAG_QUERY and (flags != FLAG_QUERY or any(p)):
        raise ProtocolError("value", f"a query (flag 0x{FLAG_QUERY:04x}) goes alone, with zero set-points "
                                     f"(flags 0x{flags:04x})")
    return Command(seq, session, time_us, tuple(p), bool(flags & FLAG_VENT), bool(flags & FLAG_RESET),
                   bool(flags & FLAG_QUERY))


def encode_state(st: State) -> bytes:
    p = st.pressure_mpa
    status = st.status & ~STATUS_PRESSURE_MEASURED
    if p is None:
        p = (math.nan,) * N_SETPOINTS
    else:
        p = tuple(float(x) for x in p)
        if len(p) != N_SETPOINTS:
            raise ValueError(f"a state holds {N_SETPOINTS} pressures, got {len(p)}")
        status |= STATUS_PRESSURE_MEASURED
    body = _STATE.pack(MAGIC, PROTOCOL_VERSION, KIND_STATE, _u32("seq", st.seq), _u32("session", st.session),
                       int(st.time_us) & 0xFFFFFFFFFFFFFFFF, _u32("echo_seq", st.echo_seq),
                       min(int(st.echo_hold_us), U32_MAX), min(int(st.commands_received), U32_MAX),
                       min(int(st.commands_rejected), U32_MAX), status & 0xFFFF, st.faults & 0xFFFF,
                       float(st.hip_rad), float(st.knee_rad), *p)
    return body + _crc(body)


def decode_state(data: bytes) -> State:
    """Unpack and check a state datagram; raises ProtocolError. Angles are passed as read (a NaN
    or out-of-range angle is the host's sensor fault, not a framing error)."""
    _check_frame(data, STATE_SIZE, KIND_STATE)
    (_, _, _, seq, session, time_us, echo_seq, hold, rx, rejected, status, faults,
     hip, knee, *p) = _STATE.unpack(data[:-4])
    pressure = tuple(p) if status & STATUS_PRESSURE_MEASURED else None
    return State(seq, session, time_us, echo_seq, hold, rx, rejected, status, faults, hip, knee, pressure)


def seq_newer(a: int, b: int) -> bool:
    """Whether sequence number ``a`` comes after ``b`` (serial-number arithmetic, RFC 1982: the
    difference modulo 2**32 lies in 1 .. 2**31 - 1)."""
    d = (a - b) % SEQ_MODULUS
    return 0 < d < (SEQ_MODULUS >> 1)


def seq_gap(a: int, b: int) -> int:
    """How many sequence numbers lie strictly between ``b`` and a newer ``a`` (lost datagrams)."""
    return ((a - b) % SEQ_MODULUS) - 1


STATUS_NAMES = {STATUS_VENTED: "vented", STATUS_WATCHDOG: "watchdog", STATUS_VENT_REQUESTED: "vent_requested",
                STATUS_POWER_UP: "power_up", STATUS_PRESSURE_MEASURED: "pressure_measured"}


def status_names(status: int) -> list[str]:
    return [name for bit, name in STATUS_NAMES.items() if status & bit]


def fault_names(faults: int) -> list[str]:
    names = [name for bit, name in FAULT_NAMES.items() if faults & bit]
    unknown = faults & ~sum(FAULT_NAMES)
    if unknown:
        names.append(f"unknown fault bits 0x{unknown:04x}")
    return names


def clamp_setpoints(pressure_mpa: Sequence[float], limit_mpa: float) -> tuple[tuple[float, ...], bool]:
    """The host's last guard: each set-point clamped to 0 .. limit. Returns (set-points, vent):
    anything not a finite number (NaN, inf, not a number at all) or a wrong count vents."""
    try:
        p = [float(x) for x in pressure_mpa]
    except (TypeError, ValueError):
        return (0.0,) * N_SETPOINTS, True
    if len(p) != N_SETPOINTS or not all(math.isfinite(x) for x in p):
        return (0.0,) * N_SETPOINTS, True
    return tuple(0.0 if x < 0.0 else (limit_mpa if x > limit_mpa else x) for x in p), False
