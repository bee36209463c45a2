"""Live adjustments in the runtime: how a checked change reaches the control loop, which never waits.

The server checks a change (controller/control/adjust.py, :func:`check_adjustment`) for a ramp
that begins at a session time it chose a little ahead of the loop, then hands it over through
shared memory (:class:`AdjustChannel`: a request record the server writes and the loop reads,
an answer record the loop writes and the server reads; seqlocks, so neither side ever waits or
sees half a record). At the top of every period the loop's :class:`LoopAdjuster` looks at the
request's sequence number (one 8-byte read); a new request is scheduled on the session's
:class:`~controller.control.adjust.AdjustableTrajectory` if its ramp has not begun yet (its start
is at or after this period), and answered ``scheduled`` with the session time of the ramp's
start, else ``late`` (the reference already went past it: nothing changes, the server checks
again for a later start) or ``not_running`` (not in the run phase). When the first period at or
after the start runs, the answer gains the monotonic instant the loop reached the ramp (the
latency the server reports). Every answer also carries the last request the loop scheduled in
the session, so a server that gave up waiting (and withdrew its request by writing
:meth:`AdjustChannel.withdraw` over it) learns whether the loop took it before that.
:class:`ScriptedAdjuster` feeds changes at given session times instead (batch runs and tests).
"""

from __future__ import annotations

import math
import struct
import time
from typing import Sequence

from controller.control.adjust import AdjustableTrajectory, Settings

REQUEST_FIELDS: tuple[str, ...] = ("seq", "session_no", "request_id", "start_s", "hip_amplitude_fraction",
                                   "knee_amplitude_fraction", "period_s", "base_force_n", "guidance_fraction")
ANSWER_FIELDS: tuple[str, ...] = ("seq", "session_no", "request_id", "status_code", "start_s", "session_start_s",
                                  "taken_monotonic_s", "reached_monotonic_s", "last_scheduled_id")
ANSWER_STATUS: tuple[str, ...] = ("none", "scheduled", "late", "not_running")
_REQUEST_BYTES = 8 * len(REQUEST_FIELDS)
BUFFER_BYTES = _REQUEST_BYTES + 8 * len(ANSWER_FIELDS)


class SeqRecord:
    """A record of doubles in a shared buffer, ``seq`` first: one writer, any readers. The
    writer makes ``seq`` odd, writes, makes it even; a reader keeps a copy only if ``seq`` was
    the same even number before and after (the newest whole record, never a torn one)."""

    def __init__(self, view: memoryview, offset: int, fields: Sequence[str]) -> None:
        self.view, self.offset, self.fields = view, offset, tuple(fields)
        self._fmt = "<" + "d" * len(self.fields)
        self._data_fmt = "<" + "d" * (len(self.fields) - 1)
        self._seq = 0.0

    def peek(self) -> float:
        return struct.unpack_from("<d", self.view, self.offset)[0]

    def write(self, **values: float) -> None:
        """Write every field (missing ones NaN) as one new record."""
        data = [float(values.get(name, math.nan)) for name in self.fields[1:]]
        self._seq = max(self._seq, self.peek()) + 1.0
        if int(self._seq) % 2 == 0:
            self._seq += 1.0
        struct.pack_into("<d", self.view, self.offset, self._seq)  # odd: writing
        struct.pack_into(self._data_fmt, self.view, self.offset + 8, *data)
        self._seq += 1.0
        struct.pack_into("<d", self.view, self.offset, self._seq)  # even: whole

    def read(self) -> dict[str, float] | None:
        for _ in range(1000):
            s1 = self.peek()
            if int(s1) % 2:
                continue
            values = struct.unpack_from(self._fmt, self.view, self.offset)
            if values[0] == s1 == self.peek():
                return dict(zip(self.fields, values))
        return None


class AdjustChannel:
    """The shared buffer of one loop process (``BUFFER_BYTES``, e.g. a multiprocessing RawArray):
    the server's side (:meth:`send`, :meth:`answer`) and the loop's (:attr:`request`, :meth:`reply`)."""

    def __init__(self, raw) -> None:
        self.raw = raw
        view = memoryview(raw).cast("B")
        if len(view) < BUFFER_BYTES:
            raise ValueError(f"the adjustment buffer needs {BUFFER_BYTES} bytes, got {len(view)}")
        self.request = SeqRecord(view, 0, REQUEST_FIELDS)
        self.answer_record = SeqRecord(view, _REQUEST_BYTES, ANSWER_FIELDS)

    # the server's side ----------------------------------------------------------------------
    def send(self, session_no: int, request_id: int, start_s: float, settings: Settings) -> None:
        """Ask the loop to ramp to ``settings`` from ``start_s`` (the trajectory's clock)."""
        g = settings.guidance_fraction
        self.request.write(session_no=session_no, request_id=request_id, start_s=start_s,
                           hip_amplitude_fraction=settings.hip_amplitude_fraction,
                           knee_amplitude_fraction=settings.knee_amplitude_fraction, period_s=settings.period_s,
                           base_force_n=settings.base_force_n, guidance_fraction=math.nan if g is None else g)

    def withdraw(self, session_no: int, request_id: int, withdrawal_id: int, timeout_s: float = 0.5) -> dict | None:
        """Give up on ``request_id``: overwrite it with a request the loop answers ``not_running`` (a
        ramp start before the run), so that a request the loop has not read yet is never taken.
        Returns None when the loop did not take ``request_id`` (or did not answer within
        ``timeout_s``: it is not reading at all), else its answer (status ``scheduled``; the ramp's
        start as the loop reported it, or from the withdrawal's answer)."""
        self.request.write(session_no=session_no, request_id=withdrawal_id, start_s=-1.0,
                           hip_amplitude_fraction=1.0, knee_amplitude_fraction=1.0, period_s=1.0, base_force_n=0.0)
        deadline = time.monotonic() + timeout_s
        while True:
            taken = self.answer(request_id)
            if taken is not None:
                return taken if taken["status"] == "scheduled" else None
            after = self.answer(withdrawal_id)
            if after is not None:
                return dict(after, status="scheduled") if after["last_scheduled_id"] == request_id else None
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.001)

    def answer(self, request_id: int) -> dict | None:
        """The loop's answer to ``request_id`` (status, the ramp's start in session time, the
        monotonic instants it took the request and reached the ramp), or None (not yet)."""
        rec = self.answer_record.read()
        if rec is None or math.isnan(rec["request_id"]) or int(rec["request_id"]) != request_id:
            return None
        code = int(rec["status_code"])
        out = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in rec.items()}
        out["status"] = ANSWER_STATUS[code] if 0 <= code < len(ANSWER_STATUS) else "none"
        return out

    def wait_answer(self, request_id: int, timeout_s: float, reached: bool = False,
                    poll_s: float = 0.001) -> dict | None:
        """Poll for the answer (the server's thread waits, never the loop); ``reached``: until
        the loop also reached the ramp (or another answer than ``scheduled``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            out = self.answer(request_id)
            if out is not None and (not reached or out["status"] != "scheduled" or out["reached_monotonic_s"]):
                return out
            if time.monotonic() >= deadline:
                return out
            time.sleep(poll_s)

    # the loop's side ------------------------------------------------------------------------
    def reply(self, **values: float) -> None:
        self.answer_record.write(**values)


class _Adjuster:
    """What both feeders share: scheduling a change on the session's reference, if it may be."""

    def __init__(self) -> None:
        self.adjustable: AdjustableTrajectory | None = None
        self.reference = None
        self.run_s = math.inf

    def bind(self, adjustable: AdjustableTrajectory, reference, run_s: float) -> None:
        """The session's adjustable trajectory, its SessionReference (approach, retreat) and the
        run phase's length (run_session calls it)."""
        self.adjustable, self.reference, self.run_s = adjustable, reference, float(run_s)

    def _take(self, t: float, start_s: float, settings: Settings) -> str:
        """Schedule a ramp from ``start_s`` (trajectory clock) at period time ``t``: "scheduled",
        "late" or "not_running"."""
        ref = self.reference
        if ref is None or ref.retreat_start_s <= t or start_s < 0.0 or start_s >= self.run_s:
            return "not_running"
        if start_s + ref.approach_s < t - 1e-9:
            return "late"
        self.adjustable.schedule(start_s, settings)
        return "scheduled"


class LoopAdjuster(_Adjuster):
    """The loop's end of an :class:`AdjustChannel` for one session (``session_no``): called at the
    top of every period with the session time; a few microseconds, no waiting."""

    def __init__(self, channel: AdjustChannel, session_no: int) -> None:
        super().__init__()
        self.channel = channel
        self.session_no = float(session_no)
        self._seen = channel.request.peek()  # a request from before this session is not ours
        self._pending: tuple[float, dict] | None = None  # (ramp start, session time; the answer) until reached
        self._last_scheduled = math.nan

    def __call__(self, t: float) -> None:
        pending = self._pending
        if pending is not None and t >= pending[0] - 1e-9:
            self._pending = None
            self.channel.reply(**pending[1], reached_monotonic_s=time.monotonic())
        seq = self.channel.request.peek()
        if seq == self._seen or int(seq) % 2:
            return
        rec = self.channel.request.read()
        if rec is None:
            return
        self._seen = rec["seq"]
        taken = time.monotonic()
        answer = {"session_no": rec["session_no"], "request_id": rec["request_id"], "taken_monotonic_s": taken,
                  "last_scheduled_id": self._last_scheduled}
        if rec["session_no"] != self.session_no:
            self.channel.reply(**answer, status_code=ANSWER_STATUS.index("not_running"))
            return
        g = rec["guidance_fraction"]
        settings = Settings(rec["hip_amplitude_fraction"], rec["knee_amplitude_fraction"], rec["period_s"],
                            rec["base_force_n"], None if math.isnan(g) else g)
        try:
            status = self._take(t, rec["start_s"], settings)
        except ValueError:  # the server sent what cannot be scheduled (its bug): nothing changes
            status = "not_running"
        answer.update(status_code=ANSWER_STATUS.index(status), start_s=rec["start_s"])
        if status == "scheduled":
            self._last_scheduled = answer["last_scheduled_id"] = rec["request_id"]
            answer["session_start_s"] = rec["start_s"] + self.reference.approach_s
            if t >= answer["session_start_s"] - 1e-9:
                answer["reached_monotonic_s"] = taken
            else:
                self._pending = (answer["session_start_s"], answer)
        self.channel.reply(**answer)


class ScriptedAdjuster(_Adjuster):
    """Changes at given session times: ``[(session_time_s, Settings), ...]`` in time order; each
    ramps in from the first period at or after its time. ``taken`` lists (period time, status)."""

    def __init__(self, script: Sequence[tuple[float, Settings]]) -> None:
        super().__init__()
        self.script = sorted(script, key=lambda item: item[0])
        self.taken: list[tuple[float, str]] = []
        self._next = 0

    def __call__(self, t: float) -> None:
        while self._next < len(self.script) and self.script[self._next][0] <= t + 1e-9:
            _, settings = self.script[self._next]
            self._next += 1
            self.taken.append((t, self._take(t, t - self.reference.approach_s, settings)))
