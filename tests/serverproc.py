"""A real ``airgait serve`` process on a free loopback port, an ``airgait emulator`` process (the
rig), and the load run (tests and benchmarks).

Used by tests/test_server_live.py, tests/test_server_load.py, tests/test_server_hardware.py,
benchmarks/bench_server.py and benchmarks/bench_link.py.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx

TOKEN = "live-test-token-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def children_of(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rfind(")") + 2:].split()
        if int(fields[1]) == pid:
            out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2:].split()[0] != "Z"


class ServerProcess:
    def __init__(self, sessions_dir: Path, port: int | None = None, extra_args: tuple[str, ...] = ()) -> None:
        self.sessions_dir = Path(sessions_dir)
        self.extra_args = tuple(extra_args)
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.headers = {"Authorization": f"Bearer {TOKEN}"}
        self.proc: subprocess.Popen | None = None
        self.output = b""

    def start(self, timeout_s: float = 30.0) -> "ServerProcess":
        exe = Path(sys.executable).with_name("airgait")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]
        env = dict(os.environ, AIRGAIT_TOKEN=TOKEN)
        self.proc = subprocess.Popen([*cmd, "serve", "--port", str(self.port), "--sessions-dir",
                                      str(self.sessions_dir), *self.extra_args], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"airgait serve exited: {self.proc.stdout.read().decode()}")
            try:
                if httpx.get(self.base + "/api/health", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        else:
            raise RuntimeError("airgait serve did not come up")
        # The loop process is spawned at start-up (eager); wait until it is there.
        while time.monotonic() < deadline and not self.loop_pids():
            time.sleep(0.05)
        return self

    def loop_pids(self) -> list[int]:
        """The loop process: the spawned child that names itself airgait-loop once it is ready
        (controller/runtime/worker.py; not the resource tracker, nor the live adjustments' check
        process, airgait-check)."""
        out = []
        for pid in children_of(self.proc.pid) if self.proc else []:
            try:
                if Path(f"/proc/{pid}/comm").read_text().strip() == "airgait-loop":
                    out.append(pid)
            except OSError:
                pass
        return out

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 15.0) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.output = self.proc.stdout.read() if self.proc.stdout else b""
        return self.proc.returncode

    def __enter__(self) -> "ServerProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class EmulatorProcess:
    """``airgait emulator --port 0 --realtime ...`` in its own process (as the rig is): ``address``
    once it listens. ``--realtime``: the scheduling a rig's I/O module has (on this shared
    computer a normal process can be kept off the processor longer than the 50 ms link timeout)."""

    def __init__(self, *extra: str) -> None:
        self.extra = extra
        self.proc: subprocess.Popen | None = None
        self.address = ""

    def start(self) -> "EmulatorProcess":
        exe = Path(sys.executable).with_name("airgait")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "app.cli"]
        self.proc = subprocess.Popen([*cmd, "emulator", "--port", "0", "--realtime", *self.extra],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"listening on (127\.0\.0\.1:\d+)", line)
        if not m:
            rest = self.proc.stdout.read() if self.proc.poll() is not None else ""
            raise RuntimeError(f"emulator did not start: {line!r} {rest}")
        self.address = m.group(1)
        return self

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(5)

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc.stdout.close()

    def __enter__(self) -> "EmulatorProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def read_events(path: Path) -> list[dict]:
    """The emulator's --events file: one JSON object a line (monotonic_s, time_s, event, session)."""
    if not Path(path).exists():
        return []
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def wait_status(client: httpx.Client, session_id: str, statuses: tuple[str, ...], timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(f"/api/sessions/{session_id}").json()
        if body["status"] in statuses or time.monotonic() > deadline:
            return body
        time.sleep(0.02)


def wait_run_phase(client, session_id: str, timeout_s: float = 30.0) -> None:
    """Until the session's live state is in its run phase (past the approach), or the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        live = client.get(f"/api/sessions/{session_id}").json().get("live") or {}
        if live.get("phase") == "run" and live.get("periods", 0) > 0:
            return
        time.sleep(0.05)


def sine_session(client, patient_id: str, frequency_hz: float, base_force_n: float | None = None,
                 stop_after_s: float | None = None, timeout_s: float = 40.0) -> str:
    """A sine session of the patient over REST, to its end: 2 s and ``completed``; or, with
    ``stop_after_s``, a soft stop that long into its run phase, ``stopped``. Returns its id."""
    body = {"trajectory": {"kind": "sine", "frequency_hz": frequency_hz}, "patient_id": patient_id,
            "duration_s": 2.0 if stop_after_s is None else 30.0}
    if base_force_n is not None:
        body["base_force_n"] = base_force_n
    r = client.post("/api/sessions", json=body)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    if stop_after_s is not None:
        wait_run_phase(client, sid)  # past the approach
        time.sleep(stop_after_s)
        assert client.post(f"/api/sessions/{sid}/stop").json()["stopped"]
    done = wait_status(client, sid, ("completed", "stopped", "aborted", "interrupted"), timeout_s)
    assert done["status"] == ("completed" if stop_after_s is None else "stopped"), done
    return sid


def quantile(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, max(0, int(round(q * len(values))) - 1))] if values else float("nan")


async def _poller(client: httpx.AsyncClient, session_id: str | None, until, interval_s: float,
                  stats: dict) -> None:
    paths = ([f"/api/sessions/{session_id}"] if session_id else []) + ["/api/sessions?limit=10", "/api/orthosis",
                                                                      "/api/health"]
    k = 0
    while not until():
        t0 = time.monotonic()
        try:
            r = await client.get(paths[k % len(paths)])
            ok = r.status_code == 200
        except httpx.HTTPError:
            ok = False
        stats["requests"] += 1
        stats["failed"] += 0 if ok else 1
        stats["latency_s"].append(time.monotonic() - t0)
        k += 1
        await asyncio.sleep(max(0.0, interval_s - (time.monotonic() - t0)))


async def _watcher(port: int, until, stats: dict) -> None:
    """A live client: its rate is counted while a session streams (first to last state message)."""
    import websockets

    uri = f"ws://127.0.0.1:{port}/api/live"
    count, last_seq, older, first_t, last_t = 0, -1, 0, None, None
    async with websockets.connect(uri, additional_headers={"Authorization": f"Bearer {TOKEN}"},
                                  close_timeout=1.0) as ws:
        while not until():
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=0.2)
            except asyncio.TimeoutError:
                continue
            msg = json.loads(raw)
            if msg["type"] == "state":
                now = time.monotonic()
                first_t = now if first_t is None else first_t
                last_t = now
                count += 1
                if msg["seq"] <= last_seq:
                    older += 1
                last_seq = msg["seq"]
    if count >= 2:
        stats["ws_rates_hz"].append((count - 1) / (last_t - first_t))
    stats["ws_older"] += older


def _new_stats() -> dict:
    return {"requests": 0, "failed": 0, "latency_s": [], "ws_rates_hz": [], "ws_older": 0}


async def _wait_status(client: httpx.AsyncClient, sid: str, statuses, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        body = (await client.get(f"/api/sessions/{sid}")).json()
        if body["status"] in statuses or time.monotonic() > deadline:
            return body
        await asyncio.sleep(0.02)


def run_load(server: ServerProcess, duration_s: float = 20.0, pollers: int = 50, websockets_n: int = 5,
             poll_interval_s: float = 0.5, stop_tries: int = 50) -> dict:
    """A session of ``duration_s`` at 200 Hz under load (``pollers`` clients each polling every
    ``poll_interval_s``, ``websockets_n`` live streams), then ``stop_tries`` emergency stops under
    the same polling load, timed from the request to the vent at the device.

    The load comes from a process of its own (as 50 browsers would); the session is started and
    stopped from this one, as the therapist's page would."""
    with httpx.Client(base_url=server.base, headers=server.headers, timeout=10.0) as main:
        load = _LoadProcess(server, pollers, websockets_n, poll_interval_s)
        r = main.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5},
                                             "duration_s": duration_s})
        r.raise_for_status()
        sid = r.json()["id"]
        load.go(sid)
        wait_status(main, sid, ("completed", "stopped", "aborted"), duration_s + 20)
        stats = load.finish()
        done = wait_status(main, sid, ("completed", "stopped", "aborted"), duration_s + 10)
        meta = main.get(f"/api/sessions/{sid}/meta.json").json()
        lateness = meta.get("lateness") or {}
        span = stats["span_s"] or duration_s
        result = {
            "session_id": sid, "status": done["status"], "duration_s": duration_s, "load_span_s": span, "pollers": pollers,
            "poll_interval_s": poll_interval_s, "websockets": websockets_n,
            "requests": stats["requests"], "failed_requests": stats["failed"],
            "request_rate_hz": stats["requests"] / span,
            "request_p50_ms": 1000 * quantile(stats["latency_s"], 0.5),
            "request_p99_ms": 1000 * quantile(stats["latency_s"], 0.99),
            "ws_rate_min_hz": min(stats["ws_rates_hz"]) if stats["ws_rates_hz"] else 0.0,
            "ws_older_messages": stats["ws_older"],
            "lateness_p50_ms": 1000 * lateness.get("p50_s", float("nan")),
            "lateness_p99_ms": 1000 * lateness.get("p99_s", float("nan")),
            "lateness_max_ms": 1000 * lateness.get("max_s", float("nan")),
            "overruns": lateness.get("overruns"), "longest_overrun_streak": lateness.get("longest_overrun_streak"),
            "host_steal_s": lateness.get("host_steal_s"), "periods": lateness.get("periods"), "pacer": meta.get("pacer"), "realtime": meta.get("realtime"),
        }
        # Emergency stops under the same polling load.
        latencies, server_side, failures = [], [], 0
        load = _LoadProcess(server, pollers, 0, poll_interval_s)
        load.go("-")
        for _ in range(stop_tries):
            r = main.post("/api/sessions", json={"duration_s": 60.0})
            if r.status_code != 201:
                failures += 1
                time.sleep(0.2)
                continue
            sid = r.json()["id"]
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:  # the loop itself runs (not still preparing)
                live = main.get(f"/api/sessions/{sid}").json().get("live")
                if live and live["periods"] >= 10:
                    break
                time.sleep(0.02)
            time.sleep(0.05)
            t_send = time.monotonic()
            main.post("/api/stop")
            wait_status(main, sid, ("completed", "stopped", "aborted", "interrupted"), 10.0)
            stop = main.get(f"/api/sessions/{sid}/meta.json").json().get("stop") or {}
            vented = stop.get("vented_monotonic_s")
            if vented is None:
                failures += 1
            else:
                latencies.append(vented - t_send)
                if stop.get("stop_to_vent_s") is not None:
                    server_side.append(stop["stop_to_vent_s"])
        stats2 = load.finish()
    result.update({
        "stop_tries": stop_tries, "stop_failures": failures,
        "stop_to_vent_p50_ms": 1000 * statistics.median(latencies) if latencies else float("nan"),
        "stop_to_vent_p99_ms": 1000 * quantile(latencies, 0.99),
        "stop_to_vent_max_ms": 1000 * max(latencies) if latencies else float("nan"),
        "server_stop_to_vent_p50_ms": 1000 * statistics.median(server_side) if server_side else float("nan"),
        "server_stop_to_vent_p99_ms": 1000 * quantile(server_side, 0.99),
        "stop_phase_requests": stats2["requests"], "stop_phase_failed_requests": stats2["failed"]})
    return result


class _LoadProcess:
    """The load generator in a process of its own: it connects, says ready, waits for a session id
    on stdin, loads the server until its stdin closes, then prints its statistics."""

    def __init__(self, server: ServerProcess, pollers: int, websockets_n: int, interval_s: float) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, __file__, server.base, str(server.port), str(pollers), str(websockets_n),
             str(interval_s)], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        line = self.proc.stdout.readline()
        if line.strip() != b"ready":
            raise RuntimeError(f"load generator failed: {line!r}")

    def go(self, session_id: str) -> None:
        self.proc.stdin.write(session_id.encode() + b"\n")
        self.proc.stdin.flush()
        time.sleep(0.2)

    def finish(self) -> dict:
        out, _ = self.proc.communicate(timeout=60)
        return json.loads(out.decode())


async def _generate(base: str, port: int, pollers: int, websockets_n: int, interval_s: float) -> dict:
    limits = httpx.Limits(max_connections=2, max_keepalive_connections=2)
    headers = {"Authorization": f"Bearer {TOKEN}"}
    clients = [httpx.AsyncClient(base_url=base, headers=headers, timeout=10.0, limits=limits)
               for _ in range(pollers)]
    for c in clients:  # connect before the clock starts
        await c.get("/api/health")
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    loop = asyncio.get_running_loop()
    sid = (await loop.run_in_executor(None, sys.stdin.readline)).strip()
    closed = asyncio.Event()
    eof = loop.run_in_executor(None, sys.stdin.read)
    eof.add_done_callback(lambda _: closed.set())
    stats = _new_stats()
    t0 = time.monotonic()
    await asyncio.gather(*[_poller(c, None if sid in ("-", "") else sid, closed.is_set, interval_s, stats)
                           for c in clients],
                         *[_watcher(port, closed.is_set, stats) for _ in range(websockets_n)])
    stats["span_s"] = time.monotonic() - t0
    for c in clients:
        await c.aclose()
    return stats


if __name__ == "__main__":
    base, port, n, w, interval = sys.argv[1:6]
    result = asyncio.run(_generate(base, int(port), int(n), int(w), float(interval)))
    sys.stdout.write(json.dumps(result))


# A session on the rig (or its emulator): feedback + lag compensation approaches from the hanging
# leg with the least undershoot at the knee's 0 rad limit (tests/test_hardware.py explains).
HARDWARE_SESSION = {"device": "hardware", "controller": "feedback", "lag_compensation": True,
                    "trajectory": {"kind": "sine", "frequency_hz": 0.2}}


def run_hardware_stops(server: ServerProcess, events: Path, record: Path | None = None, tries: int = 30,
                       pollers: int = 50, poll_interval_s: float = 0.5) -> dict:
    """``tries`` emergency stops (``POST /api/stop``) of sessions on the emulator, each in a session
    of its own (a stop latches the device's vent until the next session's reset), under the
    polling load of ``pollers`` clients from a process of their own. Each is timed from just before
    the request to the emulator's vent, as the emulator logged it (``--events``, on the monotonic
    clock this process shares). ``problems`` lists every try whose stop did not work: the session
    did not end ``stopped``, the emulator did not vent on the stop's own vent command (its
    watchdog, or nothing), or (with the emulator's ``--record``) a set-point after the vent was not
    zero or the vent was not latched until the next session."""
    latencies: list[float] = []
    server_side: list[float] = []
    to_server: list[float] = []
    problems: list[str] = []
    refused: list[str] = []
    vents: list[tuple[int, float]] = []  # (device session, vent instant)
    with httpx.Client(base_url=server.base, headers=server.headers, timeout=10.0) as main:
        load = _LoadProcess(server, pollers, 0, poll_interval_s)
        load.go("-")
        try:
            k = 0
            while k < tries:
                # The stop comes in the approach: a short session of a short period is quicker to
                # check and prepare (the feasibility check's dry run).
                r = main.post("/api/sessions", json={**HARDWARE_SESSION, "duration_s": 2.0,
                                                     "trajectory": {"kind": "sine", "frequency_hz": 0.5}})
                if r.status_code != 201:
                    problems.append(f"try {k}: POST /api/sessions {r.status_code} {r.text[:200]}")
                    k += 1
                    time.sleep(0.2)
                    continue
                sid = r.json()["id"]
                deadline = time.monotonic() + 20
                body: dict = {}
                while time.monotonic() < deadline:  # the loop itself runs (not still preparing)
                    body = main.get(f"/api/sessions/{sid}").json()
                    live = body.get("live")
                    if (live and live["periods"] >= 10) or body["status"] not in ("pending", "running"):
                        break
                    time.sleep(0.02)
                if body.get("status") in ("aborted", "completed", "stopped", "interrupted"):
                    # It ended before its stop: e.g. the previous stop let the leg fall and it still
                    # swings out of the range of motion (the approach refuses to start there, as it
                    # must), or the host was held off the processor for 100 ms and the device's
                    # watchdog vented (as it must). Not a stop to time: reported, and started again.
                    refused.append(f"{body['status']}: {body.get('reason')}")
                    if len(refused) > tries // 3:
                        problems.append(f"{len(refused)} sessions ended before their stop: {refused}")
                        break
                    time.sleep(0.5)
                    continue
                k += 1
                time.sleep(0.05)
                t_send = time.monotonic()
                answer = main.post("/api/stop")
                done = wait_status(main, sid, ("completed", "stopped", "aborted", "interrupted"), 10.0)
                if answer.status_code != 200 or not answer.json()["stopped"] or done["status"] != "stopped":
                    problems.append(f"try {k}: stop {answer.status_code} {answer.text[:120]}; session "
                                    f"{done['status']} ({done.get('reason')})")
                    continue
                meta = main.get(f"/api/sessions/{sid}/meta.json").json()
                session = meta["device"]["link"]["session"]
                stop = meta.get("stop") or {}
                if stop.get("stop_to_vent_s") is not None:
                    server_side.append(stop["stop_to_vent_s"])  # the server's part: request to vent call
                if stop.get("requested_monotonic_s") is not None:
                    to_server.append(stop["requested_monotonic_s"] - t_send)  # HTTP: client to route
                mine = [e for e in read_events(events) if e["session"] == session]
                # From the session's last reset before the stop (a watchdog trip while it prepared,
                # possible on a loaded computer, is cleared by the reset before its first command):
                # the first latch after it must be the stop's vent.
                resets = [i for i, e in enumerate(mine) if e["event"] == "reset" and e["monotonic_s"] <= t_send]
                latched = [e for e in mine[resets[-1] if resets else 0:] if e["event"] in ("vent", "watchdog")]
                if not resets or not latched or latched[0]["event"] != "vent" or latched[0]["monotonic_s"] < t_send:
                    problems.append(f"try {k}: the emulator's events of the session: {mine}")
                    continue
                vent_at = latched[0]["monotonic_s"]
                if any(e["event"] == "reset" and e["monotonic_s"] > vent_at for e in mine):
                    problems.append(f"try {k}: a reset of the stopped session after its vent: {mine}")
                latencies.append(vent_at - t_send)
                vents.append((session, vent_at))
        finally:
            stats = load.finish()
    if record is not None:
        problems += _moved_after_vent(record, vents)
    return {"tries": tries, "stopped": len(latencies), "problems": problems, "ended_before_stop": refused,
            "latencies_s": latencies,
            "request_to_route_p50_ms": 1000 * statistics.median(to_server) if to_server else float("nan"),
            "request_to_route_p99_ms": 1000 * quantile(to_server, 0.99),
            "server_stop_to_vent_p50_ms": 1000 * statistics.median(server_side) if server_side else float("nan"),
            "server_stop_to_vent_p99_ms": 1000 * quantile(server_side, 0.99),
            "stop_to_vent_p50_ms": 1000 * statistics.median(latencies) if latencies else float("nan"),
            "stop_to_vent_p99_ms": 1000 * quantile(latencies, 0.99),
            "stop_to_vent_max_ms": 1000 * max(latencies) if latencies else float("nan"),
            "requests": stats["requests"], "failed_requests": stats["failed"],
            "request_p99_ms": 1000 * quantile(stats["latency_s"], 0.99)}


def _moved_after_vent(record: Path, vents: list[tuple[int, float]]) -> list[str]:
    """From the emulator's true-state record: every 1 ms row of a stopped session from its vent on
    must hold all six set-points at zero, latched (nothing moves until the next session's reset)."""
    import csv

    first = {session: at for session, at in vents}
    bad: dict[int, int] = {}
    rows = 0
    with Path(record).open(newline="") as handle:
        for row in csv.DictReader(handle):
            session = int(row["session"])
            at = first.get(session)
            if at is None or float(row["monotonic_s"]) < at + 1e-6:
                continue
            rows += 1
            if row["latched"] != "1" or any(float(v) != 0.0 for c, v in row.items() if c.endswith("_setpoint_mpa")):
                bad[session] = bad.get(session, 0) + 1
    out = [f"session {s}: {n} rows after its vent with a set-point or unlatched" for s, n in bad.items()]
    if vents and rows == 0:
        out.append("the emulator's record has no row after any vent")
    return out
