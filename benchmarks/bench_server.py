"""Load benchmark of the session server (the issue's figures; tests/test_server_load.py gates loosely).

    python benchmarks/bench_server.py [--duration 20] [--pollers 50] [--websockets 5]
                                      [--poll-interval 0.5] [--stops 50] [--json FILE]

A real ``airgait serve`` on a free loopback port; 50 clients each polling the API every
``--poll-interval`` s (a session, the list, the orthosis, health in turn) and 5 websocket clients
through a ``--duration`` s session at 200 Hz; then ``--stops`` emergency stops under the same
polling, each timed from the moment the client sends ``POST /api/stop`` to the instant the device
vented (CLOCK_MONOTONIC, shared by the processes). Lateness is the loop process's own (meta.json
"lateness": observer time above the least offset, an upper bound on wake-up lateness).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from serverproc import ServerProcess, run_load  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--pollers", type=int, default=50)
    parser.add_argument("--websockets", type=int, default=5)
    parser.add_argument("--poll-interval", type=float, default=0.5)
    parser.add_argument("--stops", type=int, default=50)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder, ServerProcess(Path(folder) / "sessions") as server:
        r = run_load(server, args.duration, args.pollers, args.websockets, args.poll_interval, args.stops)
    print(f"session {args.duration:g} s at 200 Hz: {r['periods']} periods, {r['status']}; realtime: "
          f"{(r['realtime'] or {}).get('policy')}")
    print(f"API: {r['requests']} requests from {r['pollers']} clients ({r['request_rate_hz']:.0f}/s), "
          f"{r['failed_requests']} failed; latency p50 {r['request_p50_ms']:.1f} ms, p99 {r['request_p99_ms']:.1f} ms")
    print(f"websockets: {r['websockets']} clients, slowest {r['ws_rate_min_hz']:.1f} msg/s, "
          f"{r['ws_older_messages']} older-than-previous messages")
    print(f"loop lateness: p50 {r['lateness_p50_ms']:.3f} ms, p99 {r['lateness_p99_ms']:.3f} ms, "
          f"max {r['lateness_max_ms']:.3f} ms, overruns {r['overruns']}, longest streak {r['longest_overrun_streak']} "
          f"(target p99 < 1 ms, goal < 0.5 ms, streak <= 2); host steal during the session {r['host_steal_s']} s")
    print(f"emergency stop to vent over {r['stop_tries']} tries: p50 {r['stop_to_vent_p50_ms']:.1f} ms, "
          f"p99 {r['stop_to_vent_p99_ms']:.1f} ms, max {r['stop_to_vent_max_ms']:.1f} ms "
          f"({r['stop_failures']} failed; target p99 <= 50 ms)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=2) + "\n")
    ok = (r["failed_requests"] == 0 and r["stop_failures"] == 0 and r["lateness_p99_ms"] < 1.0
          and (r["longest_overrun_streak"] or 0) <= 2 and r["stop_to_vent_p99_ms"] <= 50.0)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
