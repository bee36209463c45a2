"""Live adjustment latency (issue 17: a change reaches the reference within 50 ms of the request and
completes its ramp within 1 s; tests/test_server_adjust.py gates loosely).

    python benchmarks/bench_adjust.py [--changes 30] [--controller paper] [--trajectory sine]
                                      [--pollers 0] [--json FILE]

A real ``airgait serve`` on a free loopback port, one long session at 200 Hz; ``--changes``
adjustments (the hip's amplitude between 80 % and 100 %, then the period between 2.0 and 2.4 s,
alternately), one every 1.2 s (after the previous ramp). Each is timed from the moment the client
sends ``POST /api/sessions/{id}/adjust`` to the instant the loop computed the ramp's first sample
(``reached_monotonic_s``, CLOCK_MONOTONIC, shared by the processes), split into the server's
feasibility check (``check_s``) and the rest (the lead the server gives the loop beyond the
check, the hand-over through shared memory, the loop's next period). ``--pollers N``: N clients
polling the API (as bench_server.py) from a process of their own meanwhile. The load average is
printed beside the figures (the lead re-measures on an idle machine).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import httpx  # noqa: E402

from serverproc import ServerProcess, _LoadProcess, quantile, wait_run_phase, wait_status  # noqa: E402

TRAJECTORIES = {"sine": {"kind": "sine", "frequency_hz": 0.5}, "walk": {"kind": "recorded", "period_s": 2.0}}


def _stats(values: list[float]) -> str:
    if not values:
        return "none"
    ms = [1000 * v for v in values]
    return (f"p50 {statistics.median(ms):.1f} ms, p99 {1000 * quantile(values, 0.99):.1f} ms, "
            f"max {max(ms):.1f} ms")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--changes", type=int, default=30)
    parser.add_argument("--controller", choices=("paper", "allocation", "feedback"), default="paper")
    parser.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default="sine")
    parser.add_argument("--pollers", type=int, default=0)
    parser.add_argument("--no-viewer", action="store_true", help="serve without the 3D view (its thread shares the "
                                                               "server's interpreter with the check)")
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args()
    load_before = os.getloadavg()
    e2e, checks, rest, ramps, failures, tries, before = [], [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as folder, ServerProcess(Path(folder) / "sessions", extra_args=("--no-viewer",) if args.no_viewer else ()) as server, \
            httpx.Client(base_url=server.base, headers=server.headers, timeout=20.0) as client:
        duration = 1.2 * args.changes + 4.0
        r = client.post("/api/sessions", json={"trajectory": TRAJECTORIES[args.trajectory], "duration_s": duration,
                                               "controller": args.controller})
        r.raise_for_status()
        sid = r.json()["id"]
        load = _LoadProcess(server, args.pollers, 0, 0.5) if args.pollers else None
        try:
            if load is not None:
                load.go(sid)
            wait_run_phase(client, sid)
            period = 2.0  # both trajectories' set period [s]
            for k in range(args.changes):
                if k % 2 == 0:
                    body = {"hip_amplitude_fraction": 0.8 if (k // 2) % 2 == 0 else 1.0}
                else:
                    body = {"period_s": period * (1.2 if (k // 2) % 2 == 0 else 1.0)}
                t_send = time.monotonic()
                r = client.post(f"/api/sessions/{sid}/adjust", json=body)
                if r.status_code != 200 or not r.json()["reached_monotonic_s"]:
                    failures.append(f"{body}: {r.status_code} {r.text[:200]}")
                else:
                    out = r.json()
                    e2e.append(out["reached_monotonic_s"] - t_send)
                    checks.append(out["check_s"])
                    rest.append(out["reached_monotonic_s"] - t_send - out["check_s"])
                    ramps.append(out["ramp_end_s"] - out["ramp_start_s"])
                    tries.append(out["tries"])
                    before.append(out["reached_monotonic_s"] - t_send - out["latency_s"])
                time.sleep(max(0.0, t_send + 1.2 - time.monotonic()))
        finally:
            stats = load.finish() if load is not None else None
            client.post("/api/stop")
            wait_status(client, sid, ("completed", "stopped", "aborted", "interrupted"), 30.0)
        meta = client.get(f"/api/sessions/{sid}/meta.json").json()
    load_after = os.getloadavg()
    lateness = meta.get("lateness") or {}
    print(f"{args.changes} adjustments of a {args.trajectory} session, {args.controller} controller, 200 Hz; "
          f"{args.pollers} pollers; {'no 3D view' if args.no_viewer else 'the 3D view on'}; load average {load_before[0]:.2f} before, {load_after[0]:.2f} after "
          f"({os.cpu_count()} cores)")
    print(f"request to the ramp's first sample: {_stats(e2e)} (target <= 50 ms)")
    print(f"  the feasibility check:            {_stats(checks)}")
    print(f"  the rest (lead margin, hand-over, a second check when the first outlasted the lead): {_stats(rest)}")
    print(f"  of it, client to the route:       {_stats(before)}")
    print(f"ramp: {min(ramps) if ramps else float('nan'):.3f}-{max(ramps) if ramps else float('nan'):.3f} s "
          f"(<= 1 s); {len(failures)} failed; {sum(1 for t in tries if t > 1)} checked again (the first check "
          "outlasted the lead)")
    print(f"loop lateness meanwhile: p99 {1000 * lateness.get('p99_s', float('nan')):.3f} ms, max "
          f"{1000 * lateness.get('max_s', float('nan')):.3f} ms")
    if stats is not None:
        print(f"pollers: {stats['requests']} requests, {stats['failed']} failed, p99 "
              f"{1000 * quantile(stats['latency_s'], 0.99):.1f} ms")
    for f in failures:
        print("  failed:", f)
    result = {"changes": args.changes, "controller": args.controller, "trajectory": args.trajectory,
              "pollers": args.pollers, "load_average": [load_before[0], load_after[0]],
              "request_to_ramp_s": e2e, "check_s": checks, "rest_s": rest, "ramp_s": ramps, "tries": tries, "failures": failures,
              "lateness": lateness}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    ok = not failures and e2e and quantile(e2e, 0.5) <= 0.05 and max(ramps) <= 1.0
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
