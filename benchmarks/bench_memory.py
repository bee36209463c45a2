"""Memory of a session against its length (issue 7, class 7: bounded memory).

    python benchmarks/bench_memory.py [--quick] [--traced]

Runs simulated sessions of 60 s and 600 s (``--quick``: 30 s and 120 s), each in a fresh process
(batch, the command line's simulator), and reports the peak resident set size of each process
(``ru_maxrss``) and the peak of Python allocations during the session (tracemalloc), with the
growth per simulated second. Memory independent of the session's length shows as a growth near
zero. The paced loop additionally keeps the collector off its hot path; the pacer's lateness
statistics are a fixed 10 us histogram, so they do not grow either.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, tempfile, tracemalloc
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session
seconds = float(sys.argv[1])
cfg = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=seconds, name="mem")
warm = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=1.0, name="warm")
out = tempfile.mkdtemp()
run_session(warm, out)  # imports, caches, code generation: not the session's own growth
traced = sys.argv[2] == "1"
if traced:
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
run_session(cfg, out)
peak = tracemalloc.get_traced_memory()[1] - base if traced else None
print(json.dumps({"seconds": seconds, "traced_peak_b": peak,
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def measure(seconds: float, traced: bool) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(seconds), "1" if traced else "0"], capture_output=True,
                          text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    quick = "--quick" in sys.argv
    traced = "--traced" in sys.argv  # tracemalloc as well (slows the session several times)
    short, long = (30.0, 120.0) if quick else (60.0, 600.0)
    a, b = measure(short, traced), measure(long, traced)
    span = b["seconds"] - a["seconds"]
    for r in (a, b):
        extra = f", peak traced allocations {r['traced_peak_b'] / 1024:8.1f} KB" if traced else ""
        print(f"{r['seconds']:5.0f} s session: peak RSS {r['maxrss_kb'] / 1024:6.1f} MB{extra}")
    print(f"growth: RSS {(b['maxrss_kb'] - a['maxrss_kb']) / span:+.2f} KB per simulated second")
    if traced:
        print(f"growth: traced {(b['traced_peak_b'] - a['traced_peak_b']) / 1024 / span:+.3f} KB per simulated second")


if __name__ == "__main__":
    main()
