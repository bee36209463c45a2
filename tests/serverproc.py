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
    def __init__(self, sessions_dir: Path, port: int | None = None) -> None:
        self.sessions_dir = Path(sessions_dir)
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
                                      str(self.sessions_dir)], env=env, stdout=subprocess.PIPE,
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


async def _watcher(port: int, stop_at: float, stats: dict) -> None:
    import websockets

    uri = f"ws://127.0.0.1:{port}/api/live"
    count, last_seq, older = 0, -1, 0
    async with websockets.connect(uri, additional_headers={"Authorization": f"Bearer {TOKEN}"},
                                  origin=None) as ws:
        t0 = time.monotonic()
        while time.monotonic() < stop_at:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.01, stop_at - time.monotonic()))
            except asyncio.TimeoutError:
                break
            msg = json.loads(raw)
            if msg["type"] == "state":
                count += 1
                if msg["seq"] <= last_seq:
                    older += 1
                last_seq = msg["seq"]
        stats["ws_rates_hz"].append(count / max(1e-9, time.monotonic() - t0))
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
    the same polling load, timed from the request to the vent at the device."""
    return asyncio.run(_run_load(server, duration_s, pollers, websockets_n, poll_interval_s, stop_tries))


async def _run_load(server, duration_s, pollers, websockets_n, poll_interval_s, stop_tries) -> dict:
    limits = httpx.Limits(max_connections=4, max_keepalive_connections=4)
    clients = [httpx.AsyncClient(base_url=server.base, headers=server.headers, timeout=10.0, limits=limits)
               for _ in range(pollers + 1)]
    main = clients[-1]
    try:
        r = await main.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5},
                                                   "duration_s": duration_s})
        r.raise_for_status()
        sid = r.json()["id"]
        await _wait_status(main, sid, ("running",), 20.0)
        stats = _new_stats()
        stop_at = time.monotonic() + duration_s
        until = lambda: time.monotonic() >= stop_at  # noqa: E731
        await asyncio.gather(*[_poller(c, sid, until, poll_interval_s, stats) for c in clients[:pollers]],
                             *[_watcher(server.port, stop_at, stats) for _ in range(websockets_n)])
        done = await _wait_status(main, sid, ("completed", "stopped", "aborted"), duration_s + 10)
        meta = (await main.get(f"/api/sessions/{sid}/meta.json")).json()
        lateness = meta.get("lateness") or {}
        result = {
            "session_id": sid, "status": done["status"], "duration_s": duration_s, "pollers": pollers,
            "poll_interval_s": poll_interval_s, "websockets": websockets_n,
            "requests": stats["requests"], "failed_requests": stats["failed"],
            "request_rate_hz": stats["requests"] / duration_s,
            "request_p50_ms": 1000 * quantile(stats["latency_s"], 0.5),
            "request_p99_ms": 1000 * quantile(stats["latency_s"], 0.99),
            "ws_rate_min_hz": min(stats["ws_rates_hz"]) if stats["ws_rates_hz"] else 0.0,
            "ws_older_messages": stats["ws_older"],
            "lateness_p50_ms": 1000 * lateness.get("p50_s", float("nan")),
            "lateness_p99_ms": 1000 * lateness.get("p99_s", float("nan")),
            "lateness_max_ms": 1000 * lateness.get("max_s", float("nan")),
            "overruns": lateness.get("overruns"), "longest_overrun_streak": lateness.get("longest_overrun_streak"),
            "periods": lateness.get("periods"), "pacer": meta.get("pacer"), "realtime": meta.get("realtime"),
        }
        # Emergency stops under the same polling load.
        latencies, failures = [], 0
        stats2 = _new_stats()
        finished = False
        poll_tasks = [asyncio.create_task(_poller(c, None, lambda: finished, poll_interval_s, stats2))
                      for c in clients[:pollers]]
        for _ in range(stop_tries):
            r = await main.post("/api/sessions", json={"duration_s": 60.0})
            if r.status_code != 201:
                failures += 1
                await asyncio.sleep(0.2)
                continue
            sid = r.json()["id"]
            while (await main.get(f"/api/sessions/{sid}")).json().get("live") is None:
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.05)
            t_send = time.monotonic()
            await main.post("/api/stop")
            await _wait_status(main, sid, ("completed", "stopped", "aborted", "interrupted"), 10.0)
            stop = (await main.get(f"/api/sessions/{sid}/meta.json")).json().get("stop") or {}
            vented = stop.get("vented_monotonic_s")
            if vented is None:
                failures += 1
            else:
                latencies.append(vented - t_send)
        finished = True
        await asyncio.gather(*poll_tasks, return_exceptions=True)
        result.update({
            "stop_tries": stop_tries, "stop_failures": failures,
            "stop_to_vent_p50_ms": 1000 * statistics.median(latencies) if latencies else float("nan"),
            "stop_to_vent_p99_ms": 1000 * quantile(latencies, 0.99),
            "stop_to_vent_max_ms": 1000 * max(latencies) if latencies else float("nan"),
            "stop_phase_requests": stats2["requests"], "stop_phase_failed_requests": stats2["failed"]})
        return result
    finally:
        for c in clients:
            await c.aclose()
