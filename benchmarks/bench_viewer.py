"""The 3D view's rates and the relay's added latency (docs/dashboard.md, "The 3D view").

    python benchmarks/bench_viewer.py [--duration 10] [--json FILE]

A real ``airgait serve`` on a free loopback port runs a ``--duration`` s sine session. Two
websocket clients receive viser's scene messages at once: one through the app's authenticated
relay (/viewer/ws), one straight to viser's loopback port (the test may; a browser never does).
Each viser message carries viser's ``time.perf_counter()`` at sending (CLOCK_MONOTONIC, shared by
the processes on Linux); its age on arrival is the delivery latency, and the relay's added latency
is the difference of the medians of the two paths. The scene's own update rate is the server's
``updates_per_s`` (GET /api/viewer/state), sampled through the session.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import httpx  # noqa: E402
import msgspec  # noqa: E402
import viser  # noqa: E402
import websockets  # noqa: E402
import zstandard  # noqa: E402

from serverproc import TOKEN, ServerProcess  # noqa: E402

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def sent_at(frame: bytes) -> float:
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed], max_output_size=size)
    return float(msgspec.msgpack.decode(inner)["timestampSec"])


async def receive(uri: str, headers: dict, until: float, ages: list[float], counts: list[float]) -> None:
    async with websockets.connect(uri, additional_headers=headers, subprotocols=[f"viser-v{viser.__version__}"],
                                  max_size=None, open_timeout=5) as ws:
        while time.monotonic() < until:
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.5)
            except asyncio.TimeoutError:
                continue
            now = time.perf_counter()
            ages.append(now - sent_at(frame))
            counts.append(time.monotonic())


async def run(server: ServerProcess, duration_s: float) -> dict:
    async with httpx.AsyncClient(base_url=server.base, headers=AUTH, timeout=10) as client:
        port = (await client.get("/api/viewer/state")).json()["port"]
        r = await client.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5},
                                                     "duration_s": duration_s})
        r.raise_for_status()
        sid = r.json()["id"]
        while (await client.get("/api/viewer/state")).json()["session_id"] != sid:
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)  # past the approach's start
        until = time.monotonic() + duration_s - 2.0
        relay_ages, direct_ages, relay_t, direct_t = [], [], [], []
        rates: list[float] = []

        async def sample() -> None:
            while time.monotonic() < until:
                rates.append((await client.get("/api/viewer/state")).json()["updates_per_s"])
                await asyncio.sleep(0.5)

        await asyncio.gather(
            receive(f"ws://127.0.0.1:{server.port}/viewer/ws", AUTH, until, relay_ages, relay_t),
            receive(f"ws://127.0.0.1:{port}", {}, until, direct_ages, direct_t), sample())

    def rate(times: list[float]) -> float:
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0

    return {"duration_s": duration_s, "scene_updates_per_s_median": statistics.median(rates) if rates else 0.0,
            "scene_updates_per_s_min": min(rates) if rates else 0.0,
            "relay_frames_per_s": rate(relay_t), "direct_frames_per_s": rate(direct_t),
            "relay_latency_p50_ms": 1000 * statistics.median(relay_ages),
            "direct_latency_p50_ms": 1000 * statistics.median(direct_ages),
            "relay_added_latency_p50_ms": 1000 * (statistics.median(relay_ages) - statistics.median(direct_ages)),
            "relay_latency_p99_ms": 1000 * sorted(relay_ages)[int(0.99 * (len(relay_ages) - 1))]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder, ServerProcess(Path(folder) / "sessions") as server:
        r = asyncio.run(run(server, args.duration))
    print(f"scene updates: median {r['scene_updates_per_s_median']:.1f}/s, lowest sample "
          f"{r['scene_updates_per_s_min']:.1f}/s (poll at 40 Hz; the issue asks >= 20 in the browser)")
    print(f"frames: {r['relay_frames_per_s']:.1f}/s through the relay, {r['direct_frames_per_s']:.1f}/s direct")
    print(f"latency viser -> client p50: {r['relay_latency_p50_ms']:.2f} ms relayed, {r['direct_latency_p50_ms']:.2f} ms "
          f"direct: the relay adds {r['relay_added_latency_p50_ms']:.2f} ms (relayed p99 {r['relay_latency_p99_ms']:.2f} ms)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    ok = r["scene_updates_per_s_median"] >= 20.0 and r["relay_frames_per_s"] >= 20.0
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
