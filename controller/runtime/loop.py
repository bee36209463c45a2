"""The control loop: reference, device, controller and safety layer, once per control period.

Per period k (t = k / rate_hz):

    pace to t  ->  device.advance_to(t)  ->  meas = device.read()  ->  ref = trajectory(t)
    ->  out = controller.step(ref, meas)  ->  verdict = safety.filter(...)  ->  device.command(...)
    ->  log row  ->  observer(sample)

Pacing: :class:`RealTimePacer` sleeps to each deadline (the last stretch busy-waits) and keeps
jitter statistics, like opensourceleg's SoftRealtimeLoop; :class:`FastPacer` does not wait, for
batch runs on the simulator. The loop stops on a ``threading.Event`` or ``multiprocessing.Event``
(never a signal handler: the web server owns the main thread), on the end of the session, on a
safety stop, or on an exception in the controller or device; every way out vents the device and
says how it ended. It never waits on the web, the 3D view or the disk: the log writer is
threaded in paced runs, and the observer callback must not block (put into a queue or overwrite a
latest-value slot).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Protocol

from controller.control.controllers import ControlOutput, Controller
from controller.interface.device import Measurement
from controller.interface.device import Device
from controller.runtime.logs import LogWriter
from controller.control.safety import VENTED, SafetyLayer
from controller.control.trajectories import RefSample, Trajectory


class StopSignal(Protocol):
    def is_set(self) -> bool: ...


class LoopSample(NamedTuple):
    """What one period produced: for the log, the live view and the metrics."""

    time_s: float
    ref: RefSample
    meas: Measurement
    output: ControlOutput
    pressure_mpa: tuple[float, ...]  # what was sent after the safety layer
    saturation_mask: int  # bit i: muscle i could not deliver its force (output.saturation_mask)


@dataclass
class PacerStats:
    periods: int = 0
    late_periods: int = 0  # started more than one period after their deadline
    max_lateness_s: float = 0.0
    lateness_sum_s: float = 0.0

    @property
    def mean_lateness_s(self) -> float:
        return self.lateness_sum_s / self.periods if self.periods else 0.0

    def as_dict(self) -> dict:
        return {
            "periods": self.periods,
            "late_periods": self.late_periods,
            "max_lateness_s": self.max_lateness_s,
            "mean_lateness_s": self.mean_lateness_s,
        }


class FastPacer:
    """No waiting: the simulator runs as fast as the computer allows."""

    paced = False

    def __init__(self) -> None:
        self.stats = PacerStats()

    def start(self) -> None:
        pass

    def wait_until(self, time_s: float) -> None:
        self.stats.periods += 1


class RealTimePacer:
    """Sleeps to each deadline on the monotonic clock, busy-waiting the last ``spin_s``."""

    paced = True

    def __init__(self, period_s: float, spin_s: float = 0.0005, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.period_s = period_s
        self.spin_s = spin_s
        self._clock = clock
        self._sleep = sleep
        self.stats = PacerStats()
        self._t0 = 0.0

    def start(self) -> None:
        self._t0 = self._clock()

    def wait_until(self, time_s: float) -> None:
        deadline = self._t0 + time_s
        remaining = deadline - self._clock()
        if remaining > self.spin_s:
            self._sleep(remaining - self.spin_s)
        while self._clock() < deadline:
            pass
        lateness = self._clock() - deadline
        st = self.stats
        st.periods += 1
        st.lateness_sum_s += lateness
        if lateness > st.max_lateness_s:
            st.max_lateness_s = lateness
        if lateness > self.period_s:
            st.late_periods += 1


@dataclass
class LoopResult:
    ended: str  # completed | stopped | aborted | interrupted
    reason: str | None
    periods: int
    duration_s: float  # session time reached
    pacer: dict = field(default_factory=dict)
    safety_clips: int = 0


def log_row(s: LoopSample) -> tuple:
    """One log.csv row (controller.runtime.logs.LOG_COLUMNS) for a loop sample."""
    meas_p = s.meas.pressure_mpa if s.meas.pressure_mpa is not None else (math.nan,) * 6
    return (
        s.time_s, s.ref.hip_rad, s.ref.knee_rad, s.meas.hip_rad, s.meas.knee_rad,
        *s.pressure_mpa, *meas_p, *s.output.tau_ref_nm, s.saturation_mask,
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
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {duration_s}")
        self.device = device
        self.controller = controller
        self.trajectory = trajectory
        self.safety = safety
        self.rate_hz = float(rate_hz)
        self.duration_s = float(duration_s)
        self.pacer = pacer if pacer is not None else FastPacer()
        self.log = log
        self.observer = observer
        self.stop = stop

    def run(self) -> LoopResult:
        """Run to the end of the session (or a stop); the device is vented however it ends."""
        period = 1.0 / self.rate_hz
        n = int(math.floor(self.duration_s * self.rate_hz + 1e-9)) + 1  # samples at 0 .. duration
        device, ctrl, traj, safety = self.device, self.controller, self.trajectory, self.safety
        log_append = self.log.append if self.log is not None else None
        observer, stop, pacer = self.observer, self.stop, self.pacer
        ended, reason, t = "completed", None, 0.0
        done = 0  # periods that produced a sample (a log row)
        ctrl.reset()
        pacer.start()
        try:
            for k in range(n):
                t = k * period
                if stop is not None and stop.is_set():
                    ended, reason = "stopped", "stop requested"
                    break
                pacer.wait_until(t)
                device.advance_to(t)
                meas = device.read()
                ref = traj.sample(t)
                out = ctrl.step(ref, meas)
                verdict = safety.filter(t, (meas.hip_rad, meas.knee_rad), out.pressure_mpa)
                device.command(verdict.pressure_mpa)
                sample = LoopSample(t, ref, meas, out, verdict.pressure_mpa, out.saturation_mask)
                if log_append is not None:
                    log_append(log_row(sample))
                done = k + 1
                if observer is not None:
                    observer(sample)
                if verdict.stop:
                    ended, reason = "aborted", verdict.reason
                    break
        except KeyboardInterrupt:
            ended, reason = "interrupted", "interrupted by the user"
        except Exception as error:  # a failing controller or device must vent, then report
            ended, reason = "aborted", f"{type(error).__name__}: {error}"
        finally:
            safety.vent(reason or "session ended")
            try:
                device.command(VENTED)
            except Exception:
                pass
            device.vent()
        return LoopResult(
            ended=ended,
            reason=reason,
            periods=done,
            duration_s=t,
            pacer=pacer.stats.as_dict(),
            safety_clips=safety.clip_count,
        )
