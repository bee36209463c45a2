"""A real ``airgait serve`` process on a free loopback port, and the load run (tests and benchmarks).

Used by tests/test_server_live.py, tests/test_server_load.py and benchmarks/bench_server.py.
"""

from __future__ import annotations

import asyncio
import json
import os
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
        """The loop process (multiprocessing's spawn child; the resource tracker is not it)."""
        out = []
        for pid in children_of(self.proc.pid) if self.proc else []:
            try:
                if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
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


def wait_status(client: httpx.Client, session_id: str, statuses: tuple[str, ...], timeout_s: float = 20.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        body = client.get(f"/api/sessions/{session_id}").json()
        if body["status"] in statuses or time.monotonic() > deadline:
            return body
        time.sleep(0.02)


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
