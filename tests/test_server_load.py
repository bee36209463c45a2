"""Load gate (loose; the figures come from benchmarks/bench_server.py): 50 clients polling and 5
websocket clients on loopback through a 200 Hz session of a real ``airgait serve``, then
emergency stops under the same load.

The issue's figures are p99 lateness < 1 ms, no overrun streak longer than 2 periods and
stop-to-vent p99 <= 50 ms; this gate, on a shorter session with fewer stops on a shared machine,
allows twice those, and half the live stream's 25 Hz (the benchmark reports against the figures
themselves; tests/test_server_live.py holds the stream to 25 Hz without the load)."""

from __future__ import annotations

import pytest

pytest.importorskip("httpx")
pytest.importorskip("websockets")

from serverproc import ServerProcess, run_load  # noqa: E402


def test_loop_keeps_time_and_stops_fast_under_api_load(tmp_path):
    """Every try must work under the load (the session completes, no request fails, no stop fails,
    the live stream never goes back); the timing figures must hold in one of two tries, since this
    virtual machine's host can take the CPU away for tens of milliseconds (meta.json's
    lateness.host_steal_s; benchmarks/bench_server.py reports the distribution)."""
    timings = []
    for k in range(2):
        with ServerProcess(tmp_path / f"sessions{k}") as server:
            r = run_load(server, duration_s=5.0, pollers=50, websockets_n=5, poll_interval_s=0.5, stop_tries=10)
        assert r["status"] == "completed"
        assert r["failed_requests"] == 0 and r["stop_phase_failed_requests"] == 0 and r["stop_failures"] == 0
        assert r["requests"] >= 50 * 5  # every client kept polling (>= 1 request a second each)
        assert r["ws_rate_min_hz"] >= 12.5 and r["ws_older_messages"] == 0  # half of 25 Hz (the live test: >= 25)
        # 5 s at 200 Hz: 1001 periods of the run, and the approach from rest and the retreat around them.
        assert r["periods"] >= 1001 + 200  # the approach alone lasts at least 1 s
        timing = (r["lateness_p99_ms"], r["longest_overrun_streak"], r["stop_to_vent_p99_ms"])
        timings.append(timing)
        if timing[0] < 2.0 and timing[1] <= 2 and timing[2] <= 100.0:
            return
    raise AssertionError(f"lateness p99 [ms], longest overrun streak, stop-to-vent p99 [ms] per try: {timings}; "
                         "limits 2.0, 2, 100.0")
