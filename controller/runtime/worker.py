"""The loop process: sessions run in a process of their own, apart from the web server.

Measured on this kind of machine (CPython, 2 cores): a 1 kHz loop sharing a process with a busy
thread wakes a median 3 ms late; alone in its process under full load its p99 is 2-3 ms; with
SCHED_FIFO, 34-62 us. So the server (:class:`LoopProcess`, in the server's process) spawns one
long-lived worker process (multiprocessing, ``spawn``) that asks for real-time scheduling, keeps
the garbage collector off the hot path (frozen heap, collection off during a session) and runs
one session at a time. They talk through:

* a pipe, for the slow messages: ``start`` (a validated request) to the worker; ``started``,
  ``finished``, ``failed`` back (a few per session; a reader thread in the server drains them);
* shared memory, for everything fast and never blocking either side: the stop flags (emergency,
  soft) the loop reads every period, and the latest live state (a seqlock record the loop
  overwrites every period and the server reads whenever it likes: a reader always gets the
  newest whole record, never a torn or an older one); and the live adjustments' request and
  answer records (controller/runtime/adjust.py: the loop looks at the request's sequence number
  every period and answers with the session time its ramp begins).

The worker must not outlive its server: idle, it exits when the pipe closes; in a session, the
stop check it makes every period also notices that its parent is gone (``os.getppid`` changes),
so the loop vents and the worker exits, marking the session ``interrupted``.

:func:`_start_loop` is the ONE place that calls the runtime's session API.
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import os
import struct
import threading
import time
import traceback
from array import array
from pathlib import Path
from typing import Any, Callable

# Live record: seq, then the fields below (all doubles). seq is odd while the loop writes.
LIVE_FIELDS: tuple[str, ...] = (
    "seq", "session_no", "status_code", "time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad",
    "p_hip_flexor_mpa", "p_hip_extensor_mpa", "p_knee_flexor_mpa", "p_knee_extensor_mpa",
    "p_bi_flexor_mpa", "p_bi_extensor_mpa", "lateness_s", "phase_code", "periods",
    "vented_monotonic_s", "stop_seen_monotonic_s",
    # the device's link (hardware), refreshed by the loop thread at LINK_REFRESH_HZ: link_code is
    # LINK_CODES' index; the numbers are NaN when unknown (and on the simulator, which has none)
    "link_code", "link_rtt_ms", "link_rtt_p99_ms", "link_state_loss", "link_command_loss", "link_state_age_ms",
)
_FMT = "<" + "d" * len(LIVE_FIELDS)
_DATA_FMT = "<" + "d" * (len(LIVE_FIELDS) - 1)
_SIZE = struct.calcsize(_FMT)
_IDX = {name: i for i, name in enumerate(LIVE_FIELDS)}

STATUS_CODES: tuple[str, ...] = ("idle", "pending", "approaching", "running", "completed", "stopped", "aborted",
                                 "interrupted", "retreating")
PHASES: tuple[str, ...] = ("approach", "run", "retreat")
LINK_CODES: tuple[str, ...] = ("none", "connected", "disconnected")  # none: a device without a link
LINK_REFRESH_HZ = 10.0  # the link's numbers in the live record, this often (the loop thread; ~20 us each)
_LINK_NUMBERS = (("rtt_ms", "link_rtt_ms"), ("rtt_p99_ms", "link_rtt_p99_ms"), ("state_loss", "link_state_loss"),
                 ("command_loss", "link_command_loss"), ("state_age_ms", "link_state_age_ms"))

FLAG_STOP, FLAG_SOFT = 0, 1  # indices in the flags array


class LiveState:
    """The seqlock record in shared memory: one writer (the loop), any number of readers."""

    def __init__(self, raw) -> None:
        self.raw = raw  # a multiprocessing RawArray('b', _SIZE)
        self._view = memoryview(raw).cast("B")
        self._values = [0.0] * len(LIVE_FIELDS)
        self._seq = 0.0

    # writer side (the loop's process) -------------------------------------------------------
    def write(self, **fields: float) -> None:
        for name, value in fields.items():
            self._values[_IDX[name]] = float(value)
        self.commit()

    def commit(self) -> None:
        view, values = self._view, self._values
        self._seq += 1.0
        struct.pack_into("<d", view, 0, self._seq)  # odd: writing
        struct.pack_into(_DATA_FMT, view, 8, *values[1:])
        self._seq += 1.0
        values[0] = self._seq
        struct.pack_into("<d", view, 0, self._seq)  # even: a whole record

    def set(self, name: str, value: float) -> None:
        self._values[_IDX[name]] = float(value)

    # reader side ----------------------------------------------------------------------------
    def read(self) -> dict[str, float] | None:
        """The newest whole record (None only if the writer never lets go, which it does)."""
        view = self._view
        for _ in range(1000):
            (s1,) = struct.unpack_from("<d", view, 0)
            if int(s1) % 2:
                continue
            values = struct.unpack_from(_FMT, view, 0)
            (s2,) = struct.unpack_from("<d", view, 0)
            if values[0] == s1 == s2:
                return dict(zip(LIVE_FIELDS, values))
        return None


def _try_realtime(priority: int = 20) -> dict:
    """Ask for SCHED_FIFO for the calling thread (the loop's) only; say whether it worked.

    Called from the loop thread once its session's log writer thread (and a rig's receiver)
    exists; those then get a lower real-time priority (:func:`_raise_helper_threads`), so they never
    preempt the loop and no normal process keeps them off the processor while they hold the
    interpreter lock. Memory is locked (mlockall) so a page fault cannot stall a period."""
    out: dict = {"policy": "SCHED_OTHER", "realtime": False, "error": None, "memory_locked": _MEMORY_LOCKED[0]}
    if not hasattr(os, "sched_setscheduler"):
        out["error"] = "no sched_setscheduler on this system"
        return out
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        out.update(policy="SCHED_FIFO", priority=priority, realtime=True)
    except (OSError, PermissionError) as error:
        out["error"] = f"SCHED_FIFO refused: {error.strerror or error}"
    return out


_MEMORY_LOCKED = [False]


def _raise_helper_threads(priority: int) -> list[str]:
    """SCHED_FIFO at ``priority`` for the process's other threads that exist now (the session's log
    writer, a rig adapter's receiver): the names of those raised.

    They hold the interpreter lock now and then: at normal priority, a busy computer can keep one
    off the processor while it holds it, and the real-time loop then waits for the lock for tens
    of milliseconds (a rig's 100 ms watchdog vents). Each of them blocks in a queue or a socket
    between short bursts, so at real-time priority they cost the rest of the computer nothing."""
    raised = []
    me = threading.get_native_id()
    for thread in threading.enumerate():
        tid = thread.native_id
        if tid is None or tid == me or not thread.is_alive():
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            raised.append(thread.name)
        except (OSError, AttributeError):
            pass
    return raised


def _lock_memory() -> None:
    """mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT), once at the worker's start: nothing it
    touches is paged out; new pages are locked as they are first touched (not populated ahead,
    which would slow every allocation)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        _MEMORY_LOCKED[0] = libc.mlockall(1 | 2 | 4) == 0
    except (OSError, AttributeError):
        pass


def host_steal_s() -> float | None:
    """CPU time the host took from this virtual machine (/proc/stat "steal", all CPUs), if known."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def name_process(name: str) -> None:
    """Name the calling process (its /proc/PID/comm, what ps and top show; Linux, at most 15
    bytes): the loop process is ``airgait-loop``. Nothing happens where it cannot be done."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(15, name.encode()[:15], 0, 0, 0)  # PR_SET_NAME
    except (OSError, AttributeError):
        pass


def _normal_priority() -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


class _StopWatch:
    """The loop's stop signals, read every period: ``is_set`` is the emergency stop (the emergency
    flag, or the server gone: vent at once); :attr:`soft` is the soft stop (retreat to rest, then
    vent)."""

    def __init__(self, flags, parent_pid: int, live: LiveState) -> None:
        self.flags = flags
        self.parent_pid = parent_pid
        self.live = live
        self.cause: str | None = None
        self.seen_monotonic_s = 0.0

    def is_set(self) -> bool:
        # A soft stop seen (cause "soft") is not a vent-at-once: the retreat runs, and an
        # emergency stop or the server's death during it still vents at once.
        if self.cause is not None and self.cause != "soft":
            return True
        flags = self.flags
        if flags[FLAG_STOP]:
            cause = "emergency"
        elif os.getppid() != self.parent_pid:
            cause = "server_gone"
        else:
            return False
        self.cause = cause
        self.seen_monotonic_s = time.monotonic()
        self.live.set("stop_seen_monotonic_s", self.seen_monotonic_s)
        return True

    @property
    def soft(self) -> "_SoftStop":
        return _SoftStop(self)


class _SoftStop:
    """The soft-stop flag as a stop signal (the runtime then retreats to rest and vents)."""

    def __init__(self, watch: _StopWatch) -> None:
        self.watch = watch
        self.seen = False

    def is_set(self) -> bool:
        if self.seen:
            return True
        if not self.watch.flags[FLAG_SOFT]:
            return False
        self.seen = True
        if self.watch.cause is None:
            self.watch.cause = "soft"
            self.watch.seen_monotonic_s = time.monotonic()
            self.watch.live.set("stop_seen_monotonic_s", self.watch.seen_monotonic_s)
        return True


def _vent_probe(device, on_vent: Callable[[], None]):
    """The device, with the instant of its first vent recorded (stop-to-vent is measured at the device)."""
    from controller.interface.device import Device

    class VentProbe(Device):
        """Everything the device is and does (kind, clock, whether it starts vented, what its
        sensors read, its link), but a vent is also recorded."""

        kind = device.kind
        realtime = device.realtime
        clock = device.clock
        starts_vented = getattr(device, "starts_vented", False)

        def __getattr__(self, name: str):  # link_state, fault_time, ... of the wrapped device
            return getattr(device, name)

        @property
        def sensor_range_rad(self):
            return device.sensor_range_rad

        @property
        def rest_criterion(self):
            return device.rest_criterion

        def open(self) -> None:
            device.open()

        def close(self) -> None:
            device.close()

        def advance_to(self, time_s: float) -> None:
            device.advance_to(time_s)

        def read(self):
            return device.read()

        def command(self, pressure_mpa) -> None:
            device.command(pressure_mpa)

        def vent(self) -> None:
            device.vent()
            on_vent()

        def link_summary(self):
            return device.link_summary()

        def describe(self) -> dict:
            return device.describe()

    return VentProbe()


def _write_link(values: list, summary: dict | None) -> None:
    """The link's numbers into the live record's values (committed with the next write)."""
    nan = math.nan
    if summary is None:
        values[_IDX["link_code"]] = 0.0
        for _, field in _LINK_NUMBERS:
            values[_IDX[field]] = nan
        return
    values[_IDX["link_code"]] = 1.0 if summary.get("connected") else 2.0
    for key, field in _LINK_NUMBERS:
        v = summary.get(key)
        values[_IDX[field]] = nan if v is None else float(v)


def _start_loop(config, out_dir: Path, params, stop: _StopWatch, observer, on_vent, device_options=None,
                on_device: Callable | None = None, adjust=None):
    """The one call into the runtime's session API.

    The simulator stands in for the rig in real time and starts where a rig would: hanging at
    rest (regulators holding it). The runtime approaches the trajectory's first state, runs, and
    retreats to rest at the end or on a soft stop; the emergency stop and the server's death vent
    at once. On ``hardware`` the adapter talks to the rig (or the emulator) at the address of
    ``device_options`` and the leg starts wherever it is.
    """
    from controller.runtime.session import prepare, run_session, session_device

    config = config.model_copy(update={"retreat": True})
    prep = prepare(config, params)  # built and checked once (the dry run is not free)
    if config.device == "hardware":
        from controller.devices import make_device

        from controller.interface.device import DeviceError
        from controller.runtime.session import SessionError

        options = device_options or {}
        try:
            device = make_device("hardware", prep.params, 1.0 / prep.rate_hz, address=options.get("address"),
                                 device_params=options.get("device_params"))
        except DeviceError as error:
            raise SessionError(str(error)) from None
    else:
        device = session_device(config, realtime=True, start="rest", prepared=prep)
    probe = _vent_probe(device, on_vent)
    if on_device is not None:
        on_device(probe)
    return run_session(config, out_dir, stop=stop, soft_stop=stop.soft, observer=observer, prepared=prep,
                       device=probe, adjust=adjust)


def _final_link(values: list, device, hardware: bool) -> None:
    """At a session's end: its link's last numbers, not connected any more (the adapter closed it)."""
    summary = device.link_summary() if device is not None else ({"connected": False} if hardware else None)
    if summary is not None:
        summary = dict(summary, connected=False)
    _write_link(values, summary)


def lateness_stats(lateness_s, period_s: float) -> dict:
    """p50, p99, max, overruns (periods later than one period) and the longest run of them."""
    values = sorted(lateness_s)
    n = len(values)
    if n == 0:
        return {"periods": 0}

    def q(p: float) -> float:
        return values[min(n - 1, int(math.ceil(p * n)) - 1)]

    streak = longest = overruns = 0
    for v in lateness_s:
        if v > period_s:
            overruns += 1
            streak += 1
            longest = max(longest, streak)
        else:
            streak = 0
    return {"periods": n, "p50_s": q(0.50), "p99_s": q(0.99), "max_s": values[-1], "overruns": overruns,
            "longest_overrun_streak": longest}


def _run_one(job: dict, conn, live: LiveState, flags, parent_pid: int, adjust_channel=None) -> None:
    from controller.model.params import params_from_dict
    from controller.runtime.logs import write_meta
    from controller.runtime.session import SessionConfig, SessionError

    session_no = job["session_no"]
    # A rig's link is not up until the session's device opens it (the loop's first period says);
    # a simulator has none.
    hardware = (job.get("config") or {}).get("device") == "hardware"
    _write_link(live._values, {"connected": False} if hardware else None)
    live.write(session_no=session_no, status_code=STATUS_CODES.index("pending"), periods=0, time_s=0.0,
               vented_monotonic_s=0.0, stop_seen_monotonic_s=0.0, lateness_s=0.0, phase_code=-1)  # no phase yet
    stop = _StopWatch(flags, parent_pid, live)
    try:
        config = SessionConfig.model_validate(job["config"])
        params = params_from_dict(job["params"], "the server's request")
    except Exception as error:  # the server validated it; a failure here is a bug, reported
        conn.send(("failed", session_no, f"{type(error).__name__}: {error}"))
        return
    period = 1.0 / (config.rate_hz or params.control.rate_hz)
    # Per-period wake-up as seen by the observer: perf_counter minus the period's nominal time.
    # The smallest such offset is the loop's own compute time; lateness is measured above it.
    seen = array("d")
    best = [math.inf]
    # The session's status and phase code follow the sample's phase.
    phase_status = {"approach": float(STATUS_CODES.index("approaching")), "run": float(STATUS_CODES.index("running")),
                    "retreat": float(STATUS_CODES.index("retreating"))}
    phase_codes = {name: float(i) for i, name in enumerate(PHASES)}
    set_ = live.set
    perf = time.perf_counter
    names = ("p_hip_flexor_mpa", "p_hip_extensor_mpa", "p_knee_flexor_mpa", "p_knee_extensor_mpa",
             "p_bi_flexor_mpa", "p_bi_extensor_mpa")
    values = live._values
    i_time, i_href, i_kref, i_hip, i_knee = (_IDX[n] for n in ("time_s", "hip_ref_rad", "knee_ref_rad",
                                                               "hip_rad", "knee_rad"))
    i_p = [_IDX[n] for n in names]
    i_late, i_periods, i_status, i_phase = (_IDX[n] for n in ("lateness_s", "periods", "status_code", "phase_code"))

    realtime: dict = {}
    device_box: list = [None]
    link_every = max(1, int(round(1.0 / (period * LINK_REFRESH_HZ))))  # periods between link refreshes
    link_countdown = [0]

    def observer(s) -> None:
        if not seen:
            realtime.update(_try_realtime())  # the loop thread (see _try_realtime)
            if realtime.get("realtime"):
                realtime["helper_threads"] = _raise_helper_threads(realtime["priority"] - 5)
        link_countdown[0] -= 1
        if link_countdown[0] <= 0:  # the device's own counters, no lock, no wait: a few microseconds
            link_countdown[0] = link_every
            device = device_box[0]
            _write_link(values, device.link_summary() if device is not None else None)
        off = perf() - s.time_s
        seen.append(off)
        if off < best[0]:
            best[0] = off
        values[i_time] = s.time_s
        values[i_href] = s.ref.hip_rad
        values[i_kref] = s.ref.knee_rad
        values[i_hip] = s.meas.hip_rad
        values[i_knee] = s.meas.knee_rad
        p = s.pressure_mpa
        for k in range(6):
            values[i_p[k]] = p[k]
        values[i_late] = off - best[0]
        values[i_periods] += 1.0
        values[i_status] = phase_status.get(s.phase, phase_status["run"])
        values[i_phase] = phase_codes.get(s.phase, 1.0)
        live.commit()

    def on_vent() -> None:
        if not values[_IDX["vented_monotonic_s"]]:
            set_("vented_monotonic_s", time.monotonic())
            live.commit()

    conn.send(("started", session_no, {}))
    steal0 = host_steal_s()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        adjuster = None
        if adjust_channel is not None:
            from controller.runtime.adjust import LoopAdjuster

            adjuster = LoopAdjuster(adjust_channel, session_no)
        result = _start_loop(config, Path(job["out_dir"]), params, stop, observer, on_vent,
                             job.get("device_options"), on_device=lambda d: device_box.__setitem__(0, d),
                             adjust=adjuster)
    except SessionError as error:
        gc.enable()
        _final_link(values, device_box[0], hardware)
        live.write(status_code=STATUS_CODES.index("aborted"))
        conn.send(("failed", session_no, str(error)))
        return
    except Exception as error:
        gc.enable()
        _final_link(values, device_box[0], hardware)
        live.write(status_code=STATUS_CODES.index("aborted"))
        conn.send(("failed", session_no, f"{type(error).__name__}: {error} ({traceback.format_exc(limit=3)!r})"))
        return
    finally:
        _normal_priority()
        gc.enable()
        gc.unfreeze()
    floor = min(seen) if len(seen) else 0.0
    timing = lateness_stats([v - floor for v in seen], period)
    timing["measured"] = ("observer time minus the period's nominal time, above the least such offset "
                          "(includes the loop's compute-time jitter: an upper bound on wake-up lateness)")
    steal1 = host_steal_s()
    if steal0 is not None and steal1 is not None:
        # A stall here that the loop could not prevent: the host ran something else on our CPUs.
        timing["host_steal_s"] = steal1 - steal0
    ended, reason = result.loop.ended, result.loop.reason
    if stop.cause == "server_gone":
        ended, reason = "interrupted", "the server went away (killed or crashed); the loop vented and exited"
    elif stop.cause == "emergency":
        reason = "emergency stop (POST /api/stop): every muscle vented at once"
    elif stop.cause == "soft":
        reason = "stop requested (POST /api/sessions/{id}/stop): retreated to rest, then vented"
    vented = values[_IDX["vented_monotonic_s"]]
    meta = dict(result.meta)
    meta.update(ended=ended, reason=reason, realtime=realtime, lateness=timing,
                stop={"cause": stop.cause, "requested_monotonic_s": job.get("stop_requested_monotonic_s"),
                      "seen_by_loop_monotonic_s": stop.seen_monotonic_s or None,
                      "vented_monotonic_s": vented or None})
    write_meta(result.folder / "meta.json", meta)
    _final_link(values, device_box[0], hardware)  # the link as the session left it (closed: not connected)
    live.write(status_code=STATUS_CODES.index(ended if ended in STATUS_CODES else "aborted"))
    if stop.cause != "server_gone":
        conn.send(("finished", session_no, {"ended": ended, "reason": reason, "vented_monotonic_s": vented,
                                            "stop_seen_monotonic_s": stop.seen_monotonic_s}))


def worker_main(conn, live_raw, flags, parent_pid: int, adjust_raw=None) -> None:
    """The loop process's main: one session at a time, until the pipe closes or the server dies.
    ``adjust_raw``: the live adjustments' shared buffer (controller/runtime/adjust.py), if any."""
    # The heavy imports once, before any session (and before the heap is frozen for the GC).
    import controller.runtime.session  # noqa: F401
    from controller.runtime.adjust import AdjustChannel

    _lock_memory()
    name_process("airgait-loop")

    live = LiveState(live_raw)
    channel = AdjustChannel(adjust_raw) if adjust_raw is not None else None
    while True:
        try:
            if not conn.poll(0.25):
                if os.getppid() != parent_pid:
                    break
                continue
            message = conn.recv()
        except (EOFError, OSError):
            break
        if message[0] == "quit":
            break
        if message[0] == "start":
            _run_one(message[1], conn, live, flags, parent_pid, channel)
            if os.getppid() != parent_pid:
                break


class LoopProcess:
    """The server's handle on the loop process: spawn, submit, stop, read the live state."""

    def __init__(self, on_message: Callable[[tuple], None]) -> None:
        self._ctx = mp.get_context("spawn")
        self.live_raw = self._ctx.RawArray("b", _SIZE)
        self.flags = self._ctx.RawArray("b", 2)
        self.live = LiveState(self.live_raw)
        from controller.runtime.adjust import BUFFER_BYTES, AdjustChannel

        self.adjust_raw = self._ctx.RawArray("b", BUFFER_BYTES)
        self.adjust = AdjustChannel(self.adjust_raw)  # the server's side of live adjustments
        self._on_message = on_message
        self._send_lock = threading.Lock()
        self.process = None
        self._conn = None

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    def start(self) -> None:
        if self.alive:
            return
        parent, child = self._ctx.Pipe()
        self.process = self._ctx.Process(target=worker_main, args=(child, self.live_raw, self.flags, os.getpid(),
                                                                   self.adjust_raw),
                                         name="airgait-loop", daemon=True)
        self.process.start()
        child.close()
        self._conn = parent
        threading.Thread(target=self._read, args=(parent,), name="airgait-loop-reader", daemon=True).start()

    def _read(self, conn) -> None:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                self._on_message(("exited",))
                return
            try:
                self._on_message(message)
            except Exception:  # a bug in the handler must not stop the reader
                traceback.print_exc()

    def submit(self, job: dict) -> None:
        self.start()
        with self._send_lock:
            self.flags[FLAG_STOP] = 0
            self.flags[FLAG_SOFT] = 0
            self._conn.send(("start", job))

    def emergency_stop(self) -> None:
        self.flags[FLAG_STOP] = 1

    def soft_stop(self) -> None:
        self.flags[FLAG_SOFT] = 1

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop whatever runs (vents), let the worker finish its log, then end it."""
        self.flags[FLAG_STOP] = 1
        if self.process is None or self._conn is None:
            self.process = None
            return
        try:
            with self._send_lock:
                self._conn.send(("quit",))
        except (OSError, ValueError):
            pass
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(2.0)
        try:
            self._conn.close()
        except OSError:
            pass
        self.process = None


def read_live(live: LiveState) -> dict[str, Any] | None:
    record = live.read()
    if record is None:
        return None
    code = int(record["status_code"])
    record["status"] = STATUS_CODES[code] if 0 <= code < len(STATUS_CODES) else "idle"
    phase = int(record["phase_code"])
    record["phase"] = PHASES[phase] if 0 <= phase < len(PHASES) else None  # None: pending (nothing commanded)
    record["link"] = link_out(record)
    return record


def link_out(record: dict) -> dict | None:
    """The record's link as the server shows it (LinkOut): None for a device without a link."""
    code = int(record.get("link_code", 0.0) or 0.0) if math.isfinite(record.get("link_code", 0.0)) else 0
    if not 0 < code < len(LINK_CODES):
        return None

    def num(field: str) -> float | None:
        v = record.get(field)
        return v if v is not None and math.isfinite(v) else None

    return {"connected": LINK_CODES[code] == "connected", "rtt_ms": num("link_rtt_ms"),
            "rtt_p99_ms": num("link_rtt_p99_ms"), "state_loss": num("link_state_loss") or 0.0,
            "command_loss": num("link_command_loss"), "state_age_ms": num("link_state_age_ms")}
