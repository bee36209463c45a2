"""The control loop: reference, device, controller and safety layer, once per control period.

Per period k (session time t = k / rate_hz):

    stop?  ->  soft stop? (begin the retreat)  ->  pace to t  ->  device.advance_to(t)
    ->  meas = device.read()  ->  supervision (stale, out of range, stuck, tracking error)
    ->  a live adjustment waiting? (take it)  ->  ref = reference(t)  ->  out = controller.step(ref, meas)
    ->  verdict = safety.filter(...)  ->  device.command(...)  ->  log row  ->  observer(sample)

Phases (controller/runtime/phases.py): an optional **approach** to the trajectory's first state,
the **run** (the trajectory, ``duration_s`` long), and an optional **retreat** to rest after the
run's end or on a soft stop; every sample says its phase.

Pacing follows from the device: a real-time device (``device.realtime``) gets a
:class:`RealTimePacer` (sleeps to each deadline on the monotonic clock, busy-waits the last half
millisecond, keeps lateness statistics: p50, p99, max, overruns, longest overrun streak); a
batch device a :class:`FastPacer` (no waiting). In paced runs the garbage collector is kept off
the hot path: everything alive is frozen (``gc.freeze``) and automatic collection disabled
while the loop runs; it collects between phases and after the run.

Ways out, each venting the device and saying how it ended (:class:`LoopResult`): the end
(``completed``); ``stop`` (emergency: vent at once, ``stopped``); ``soft_stop`` (retreat to rest
within 2 s, then vent, ``stopped``); the safety layer, a device fault, a supervision limit or an
exception in the controller or device (``aborted``, with the reason and the fault's kind);
KeyboardInterrupt (``interrupted``). Stops are anything with ``is_set()`` (threading or
multiprocessing events; never a signal handler: the web server owns the main thread).

The loop never waits on the web, the 3D view or the disk: the log writer is threaded for
real-time devices, and the observer callback must not block (put into a queue or overwrite a
latest-value slot).
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Protocol

from controller.control.controllers import ControlOutput, Controller
from controller.control.safety import VENTED, SafetyLayer
from controller.control.trajectories import RefSample, Trajectory
from controller.interface.device import (
    Device, DeviceFault, Measurement, StaleMeasurement, StuckSensor, check_measurement,
)
from controller.runtime.logs import LogWriter
from controller.runtime.phases import MAX_RETREAT_S, SessionReference


class StopSignal(Protocol):
    def is_set(self) -> bool: ...


class LoopSample(NamedTuple):
    """What one period produced: for the log, the live view and the metrics."""

    time_s: float  # session time (the approach included)
    ref: RefSample
    meas: Measurement  # stamped on the session's clock
    output: ControlOutput
    pressure_mpa: tuple[float, ...]  # what was sent after the safety layer
    saturation_mask: int  # bit i: muscle i could not deliver its force (output.saturation_mask)
    phase: str = "run"  # approach | run | retreat
    lateness_s: float = 0.0  # how late this period started (0 for a batch run)


# ------------------------------------------------------------------ pacing
LATENESS_BIN_S = 1e-5  # histogram resolution of the lateness statistics (10 us)
LATENESS_BINS = 20000  # up to 0.2 s; later periods fall in the last bin (max is exact)


@dataclass
class PacerStats:
    """Lateness of the periods' starts, in bounded memory (a 10 us histogram)."""

    period_s: float = 0.0
    periods: int = 0
    late_periods: int = 0  # overruns: started more than one period after their deadline
    max_lateness_s: float = 0.0
    lateness_sum_s: float = 0.0
    streak: int = 0
    longest_overrun_streak: int = 0
    histogram: list = field(default_factory=lambda: [0] * LATENESS_BINS)

    def add(self, lateness_s: float) -> None:
        self.periods += 1
        self.lateness_sum_s += lateness_s
        if lateness_s > self.max_lateness_s:
            self.max_lateness_s = lateness_s
        i = int(lateness_s / LATENESS_BIN_S) if lateness_s > 0 else 0
        self.histogram[i if i < LATENESS_BINS else LATENESS_BINS - 1] += 1
        if lateness_s > self.period_s:
            self.late_periods += 1
            self.streak += 1
            if self.streak > self.longest_overrun_streak:
                self.longest_overrun_streak = self.streak
        else:
            self.streak = 0

    @property
    def mean_lateness_s(self) -> float:
        return self.lateness_sum_s / self.periods if self.periods else 0.0

    def quantile_s(self, q: float) -> float:
        """The q-quantile of the lateness, to the histogram's 10 us (the bin's upper edge)."""
        if not self.periods:
            return 0.0
        rank = q * self.periods
        seen = 0
        for i, count in enumerate(self.histogram):
            seen += count
            if seen >= rank and count:
                return min((i + 1) * LATENESS_BIN_S, self.max_lateness_s)
        return self.max_lateness_s

    def as_dict(self) -> dict:
        return {
            "periods": self.periods,
            "late_periods": self.late_periods,
            "overruns": self.late_periods,
            "longest_overrun_streak": self.longest_overrun_streak,
            "max_lateness_s": self.max_lateness_s,
            "mean_lateness_s": self.mean_lateness_s,
            "p50_lateness_s": self.quantile_s(0.5),
            "p99_lateness_s": self.quantile_s(0.99),
            "resolution_s": LATENESS_BIN_S,
        }


class FastPacer:
    """No waiting: the simulator runs as fast as the computer allows."""

    paced = False

    def __init__(self) -> None:
        self.stats = PacerStats()

    def start(self) -> None:
        pass

    def wait_until(self, time_s: float) -> float:
        self.stats.periods += 1
        return 0.0


class RealTimePacer:
    """Sleeps to each deadline on the monotonic clock, busy-waiting the last ``spin_s``."""

    paced = True

    def __init__(self, period_s: float, spin_s: float = 0.0005, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period_s = period_s
        self.spin_s = spin_s
        self._clock = clock
        self._sleep = sleep
        self.stats = PacerStats(period_s=period_s)
        self._t0 = 0.0

    def start(self) -> None:
        self._t0 = self._clock()

    def wait_until(self, time_s: float) -> float:
        deadline = self._t0 + time_s
        remaining = deadline - self._clock()
        if remaining > self.spin_s:
            self._sleep(remaining - self.spin_s)
        while self._clock() < deadline:
            pass
        lateness = self._clock() - deadline
        self.stats.add(lateness)
        return lateness


def pacer_for(device: Device, rate_hz: float) -> FastPacer | RealTimePacer:
    """The pacing a device needs: the wall clock for a real-time device, none for a batch one."""
    return RealTimePacer(1.0 / rate_hz) if getattr(device, "realtime", False) else FastPacer()


def realtime_scheduling(priority: int | None):
    """Ask for SCHED_FIFO at ``priority`` for the calling thread (the loop's), where the system
    permits it. Returns (what to record in meta.json, a function that restores the old policy)."""
    import os

    info = {"requested": priority is not None, "granted": False, "policy": "default", "error": None}
    if priority is None:
        return info, lambda: None
    if not hasattr(os, "sched_setscheduler"):
        info["error"] = "this system has no sched_setscheduler"
        return info, lambda: None
    try:
        old_policy, old_param = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, ValueError) as error:
        info["error"] = f"{type(error).__name__}: {error}"
        return info, lambda: None
    info.update(granted=True, policy="SCHED_FIFO", priority=int(priority))

    def restore() -> None:
        try:
            os.sched_setscheduler(0, old_policy, old_param)
        except OSError:
            pass

    return info, restore


# ------------------------------------------------------------------ supervision
@dataclass
class Supervision:
    """Limits beyond the safety layer's; each ends the session ``aborted`` after a vent.

    * ``max_measurement_age_s``: a measurement older than this is a StaleMeasurement fault;
    * ``tracking_error_rad`` for longer than ``tracking_error_s``: the leg is not following
      (a joint's |measured - reference| above the limit on every sample of that long);
    * ``stuck_s``: a joint reading exactly the same value for this long while its reference
      moved by more than ``stuck_motion_rad`` is a StuckSensor fault (None: off).
    """

    max_measurement_age_s: float | None = 0.05
    tracking_error_rad: float | None = 0.5
    tracking_error_s: float = 0.5
    stuck_s: float | None = 0.5
    stuck_motion_rad: float = 0.05


_ANY_RANGE = ((-math.inf, math.inf), (-math.inf, math.inf))


class _Supervisor:
    def __init__(self, limits: Supervision, device: Device) -> None:
        self.limits = limits
        self.range = device.sensor_range_rad
        self.session_clock = getattr(device, "clock", "session") == "session"
        (self._lo1, self._hi1), (self._lo2, self._hi2) = self.range or _ANY_RANGE
        self._limit = limits.max_measurement_age_s
        self._check_tracking = limits.tracking_error_rad is not None or limits.stuck_s is not None
        self._over_since: list[float | None] = [None, None]
        self._stuck: list[tuple[float, float, float] | None] = [None, None]  # (value, since, ref then)

    def measurement(self, t: float, meas: Measurement) -> Measurement:
        """Check a raw measurement; return it stamped on the session clock. The common case is
        a few comparisons; a bad measurement takes check_measurement's path to its typed fault."""
        age = meas.age_s
        if self.session_clock:
            behind = t - meas.time_s
            if behind > age + 1e-9:
                meas = meas._replace(age_s=behind)
                age = behind
        limit = self._limit
        try:
            fine = ((limit is None or age <= limit) and self._lo1 <= meas.hip_rad <= self._hi1
                    and self._lo2 <= meas.knee_rad <= self._hi2)
        except TypeError:
            fine = False
        if not fine:  # NaN compares false: every bad case lands here
            check_measurement(meas, limit, self.range)
        return meas if self.session_clock else meas._replace(time_s=t - age)

    def tracking(self, t: float, ref: RefSample, meas: Measurement) -> str | None:
        if not self._check_tracking:
            return None
        lim = self.limits
        for j, (r, m) in enumerate(((ref.hip_rad, meas.hip_rad), (ref.knee_rad, meas.knee_rad))):
            if lim.stuck_s is not None:
                st = self._stuck[j]
                if st is None or st[0] != m:
                    self._stuck[j] = (m, t, r)
                elif t - st[1] >= lim.stuck_s and abs(r - st[2]) > lim.stuck_motion_rad:
                    name = ("hip", "knee")[j]
                    raise StuckSensor(f"{name} sensor has read {m:.4f} rad for {t - st[1]:.2f} s while its "
                                      f"reference moved {abs(r - st[2]):.3f} rad")
            if lim.tracking_error_rad is None:
                continue
            err = abs(m - r)
            if err <= lim.tracking_error_rad:
                self._over_since[j] = None
                continue
            since = self._over_since[j]
            if since is None:
                self._over_since[j] = since = t
            if t - since >= lim.tracking_error_s:
                name = ("hip", "knee")[j]
                return (f"tracking error: {name} {err:.3f} rad from its reference, above the limit "
                        f"{lim.tracking_error_rad} rad for {t - since:.3f} s (limit {lim.tracking_error_s} s) "
                        f"at t = {t:.3f} s")
        return None


# ------------------------------------------------------------------ the loop
@dataclass
class LoopResult:
    ended: str  # completed | stopped | aborted | interrupted
    reason: str | None
    periods: int  # samples produced (log rows)
    duration_s: float  # session time reached
    pacer: dict = field(default_factory=dict)
    safety_clips: int = 0
    fault: str | None = None  # kind: a DeviceFault kind, "safety", "tracking_error", "exception"
    phases: dict = field(default_factory=dict)  # per phase: first and last sample time, samples
    gc: dict = field(default_factory=dict)


class Preload:
    """The pre-load: from vented regulators, the muscles' forces rise along a minimum-jerk ramp.

    From vented regulators a step to the co-contraction pressures fills the six muscles at
    different rates, and the unequal torques swing the leg (measured on the emulated rig with
    the paper controller: the knee 32 mrad past its 0 rad limit within 0.25 s, an abort).
    Scaling the pressures instead does not balance either: a muscle's force is not proportional
    to its pressure (the polynomial's offset), and the same ramp swung the knee 0.2 rad. So the
    ramp acts on forces: each muscle gets the pressure for g(x) times the force the controller's
    command gives at the measured posture, g = 10x^3 - 15x^4 + 6x^5, so that every torque is g
    times the commanded one as the pressures rise (a ramp of about 1 s against the regulators'
    50 ms: they keep up)."""

    def __init__(self, duration_s: float, pam, geometry) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"a pre-load lasts a positive time, got {duration_s}")
        self.duration_s = float(duration_s)
        self.pam = pam
        self.geometry = geometry

    @classmethod
    def from_params(cls, duration_s: float, params) -> "Preload":
        from controller.model.geometry import MuscleGeometry
        from controller.model.pam import PamModel

        return cls(duration_s, PamModel.from_params(params), MuscleGeometry.from_params(params))

    @staticmethod
    def ramp(x: float) -> float:
        x = 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)
        return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))

    def scaled(self, t_s: float, hip_rad: float, knee_rad: float, pressure_mpa) -> tuple[float, ...]:
        g = self.ramp(t_s / self.duration_s)
        if g >= 1.0:
            return tuple(pressure_mpa)
        contraction = self.geometry.at(hip_rad, knee_rad).contraction
        pam = self.pam
        return tuple(pam.pressure_for_force(g * pam.force_n(p, y), y)[0] if p > 0.0 else 0.0
                     for p, y in zip(pressure_mpa, contraction))


def log_row(s: LoopSample) -> tuple:
    """One log.csv row (controller.runtime.logs.LOG_COLUMNS, then the phase) for a loop sample."""
    meas_p = s.meas.pressure_mpa if s.meas.pressure_mpa is not None else (math.nan,) * 6
    return (
        s.time_s, s.ref.hip_rad, s.ref.knee_rad, s.meas.hip_rad, s.meas.knee_rad,
        *s.pressure_mpa, *meas_p, *s.output.tau_ref_nm, s.saturation_mask, s.phase,
    )


class ControlLoop:
    def __init__(
        self,
        device: Device,
        controller: Controller,
        trajectory: Trajectory,
        safety: SafetyLayer,
        rate_hz: float,
        duration_s: float,
        pacer: FastPacer | RealTimePacer | None = None,
        log: LogWriter | None = None,
        observer: Callable[[LoopSample], None] | None = None,
        stop: StopSignal | None = None,
        soft_stop: StopSignal | None = None,
        retreat: bool = False,
        retreat_s: float = MAX_RETREAT_S,
        supervision: Supervision | None = None,
        rom_rad=None,
        preload: "Preload | None" = None,
        adjust: Callable[[float], None] | None = None,
    ) -> None:
        """``trajectory``: a :class:`SessionReference` (phases) or a plain trajectory (run only).
        ``duration_s``: of the run phase. ``retreat``: retreat to rest after the run's end
        (a soft stop always retreats). ``rom_rad``: the range of motion the retreat keeps to.
        ``preload``: from vented regulators, the forces of the controller's commands ramp up
        over the session's first ``preload.duration_s`` (:class:`Preload`; the reference should
        hold still meanwhile: an approach with that hold); None: no ramp. ``adjust(t)``: called
        at the top of every period before the reference is sampled (live adjustments,
        controller/runtime/adjust.py; it must not wait)."""
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        if not (math.isfinite(retreat_s) and 0 < retreat_s <= MAX_RETREAT_S):
            raise ValueError(f"retreat_s must be within (0, {MAX_RETREAT_S}] s, got {retreat_s}")
        self.device = device
        self.controller = controller
        self.reference = trajectory if isinstance(trajectory, SessionReference) else SessionReference(trajectory)
        self.safety = safety
        self.rate_hz = float(rate_hz)
        self.duration_s = float(duration_s)
        self.pacer = pacer if pacer is not None else pacer_for(device, rate_hz)
        self.log = log
        self.observer = observer
        self.stop = stop
        self.soft_stop = soft_stop
        self.retreat = bool(retreat)
        self.retreat_s = float(retreat_s)
        self.supervision = supervision if supervision is not None else Supervision()
        self.rom_rad = rom_rad
        self.preload = preload
        self.adjust = adjust

    def run(self) -> LoopResult:
        """Run the phases to the end (or a stop); the device is vented however it ends."""
        period = 1.0 / self.rate_hz
        reference = self.reference
        n_approach = int(round(reference.approach_s * self.rate_hz))
        n_run = int(math.floor(self.duration_s * self.rate_hz + 1e-9)) + 1  # samples at 0 .. duration
        last_run = n_approach + n_run - 1
        retreat_end = -1  # index of the last retreat sample, once a retreat has begun
        device, ctrl, safety = self.device, self.controller, self.safety
        log_append = self.log.append if self.log is not None else None
        with_phase = bool(getattr(self.log, "phase", False))
        observer, stop, soft_stop, pacer = self.observer, self.stop, self.soft_stop, self.pacer
        supervisor = _Supervisor(self.supervision, device)
        ended, reason, fault, t = "completed", None, None, 0.0
        end_when_done = ("completed", None)
        done = 0  # periods that produced a sample (a log row)
        phases: dict[str, dict] = {}
        phase = "approach" if n_approach > 0 else "run"
        paced = getattr(pacer, "paced", False)
        gc_state = {"disabled": False, "collections": 0, "max_collect_s": 0.0}
        was_enabled = gc.isenabled()
        if paced:
            gc.collect()
            gc.freeze()
            gc.disable()
            gc_state["disabled"] = True

        def begin_retreat(k: int) -> int:
            path = reference.begin_retreat(k * period, period, self.retreat_s, self.rom_rad)
            return k + int(round(path.duration_s * self.rate_hz))

        k = 0
        phase_start: float | None = None  # time of the current phase's first sample
        phase_from = 0  # its sample number (1-based)
        t_sample = 0.0  # time of the last sample produced
        preload = self.preload
        preload_s = preload.duration_s if preload is not None else 0.0
        adjust = self.adjust
        try:
            ctrl.reset()
            pacer.start()
            while True:
                if stop is not None and stop.is_set():
                    ended, reason = "stopped", "stop requested"
                    break
                if retreat_end < 0:
                    if soft_stop is not None and soft_stop.is_set():
                        retreat_end = begin_retreat(k)
                        end_when_done = ("stopped", "soft stop: retreated to rest")
                    elif k > last_run:
                        if not self.retreat:
                            break
                        retreat_end = begin_retreat(last_run)
                elif k > retreat_end:
                    break
                now_phase = "retreat" if retreat_end >= 0 else ("approach" if k < n_approach else "run")
                if now_phase != phase:
                    if phase_start is not None:
                        phases[phase] = {"start_s": phase_start, "end_s": t_sample, "samples": done - phase_from + 1}
                        phase_start = None
                    if paced:
                        c0 = time.perf_counter()
                        gc.collect()
                        gc_state["collections"] += 1
                        gc_state["max_collect_s"] = max(gc_state["max_collect_s"], time.perf_counter() - c0)
                    phase = now_phase
                t = k * period
                lateness = pacer.wait_until(t)
                device.advance_to(t)
                meas = supervisor.measurement(t, device.read())
                if adjust is not None:
                    adjust(t)
                ref = reference.sample(t)
                out = ctrl.step(ref, meas)
                wanted = out.pressure_mpa
                if t < preload_s:
                    wanted = preload.scaled(t, meas.hip_rad, meas.knee_rad, wanted)
                verdict = safety.filter(t, (meas.hip_rad, meas.knee_rad), wanted)
                device.command(verdict.pressure_mpa)
                sample = LoopSample(t, ref, meas, out, verdict.pressure_mpa, out.saturation_mask, phase,
                                    lateness or 0.0)
                if log_append is not None:
                    row = log_row(sample)
                    log_append(row if with_phase else row[:-1])
                done += 1
                t_sample = t
                if phase_start is None:
                    phase_start, phase_from = t, done
                if observer is not None:
                    observer(sample)
                if verdict.stop:
                    ended, reason, fault = "aborted", verdict.reason, "safety"
                    break
                why = supervisor.tracking(t, ref, meas)
                if why is not None:
                    ended, reason, fault = "aborted", why, "tracking_error"
                    break
                k += 1
            if ended == "completed":
                ended, reason = end_when_done
        except KeyboardInterrupt:
            ended, reason = "interrupted", "interrupted by the user"
        except DeviceFault as error:
            ended, reason, fault = "aborted", error.reason, error.kind
        except Exception as error:  # a failing controller or device must vent, then report
            ended, reason, fault = "aborted", f"{type(error).__name__}: {error}", "exception"
        finally:
            if phase_start is not None:  # the phase the loop ended in
                phases[phase] = {"start_s": phase_start, "end_s": t_sample, "samples": done - phase_from + 1}
            safety.vent(reason or "session ended")
            try:
                device.command(VENTED)
            except Exception:
                pass
            device.vent()
            if paced:
                gc.unfreeze()
                if was_enabled:
                    gc.enable()
                gc.collect()
        return LoopResult(
            ended=ended,
            reason=reason,
            periods=done,
            duration_s=t,
            pacer=pacer.stats.as_dict(),
            safety_clips=safety.clip_count,
            fault=fault,
            phases=phases,
            gc=gc_state,
        )
