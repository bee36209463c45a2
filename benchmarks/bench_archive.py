"""Diagnosis over an archive: N session logs of 60 s at 200 Hz on a local Dask cluster.

    python benchmarks/bench_archive.py [--sessions 100] [--duration 60] [--workers 2]

Makes the archive first (sessions on the simulator, a hidden effect in every other one, drawn
from a small catalogue), then times `diagnose_archive` over it on a local cluster of processes:
total wall time, time per log (median, max, from the tasks), and how many verdicts came out as
expected (clean -> no_discrepancy; an effect -> its cause named first). Issue 9 asks for this
figure with the time per log.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from controller.analysis.diagnosis.archive import diagnose_archive, find_sessions
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

SINE = TrajectorySpec(kind="sine", frequency_hz=0.5, hip_amplitude_rad=0.3, knee_mean_rad=0.5, knee_amplitude_rad=0.3)
WALK = TrajectorySpec(kind="recorded", period_s=2.0)
EFFECTS = [None, "hysteresis=12", None, "passive_stiffness:knee=1.5", None, "extra_mass:shank=0.6", None,
           "coulomb_friction:hip=1.0"]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sessions", type=int, default=100)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        expected = {}
        t0 = time.perf_counter()
        for i in range(args.sessions):
            effect = EFFECTS[i % len(EFFECTS)]
            name = f"s{i:03d}"
            run_session(SessionConfig(trajectory=WALK if i % 3 else SINE, duration_s=args.duration, seed=i,
                                      name=name, effects=[effect] if effect else []), root)
            expected[name] = effect.split("=")[0].split(":")[0] if effect else None
        made_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows = diagnose_archive(find_sessions(root), workers=args.workers)
        wall_s = time.perf_counter() - t0
    per_log = [r.seconds for r in rows]
    right = sum((r.verdict == "no_discrepancy") if expected[r.session] is None
                else bool(r.findings) and r.findings[0]["cause"] == expected[r.session] for r in rows)
    print(f"archive: {len(rows)} logs of {args.duration:g} s at 200 Hz (made in {made_s:.0f} s)")
    print(f"diagnosed on a local cluster of {args.workers} processes in {wall_s:.1f} s wall "
          f"({wall_s / len(rows):.2f} s per log); per task: median {statistics.median(per_log):.2f} s, "
          f"max {max(per_log):.2f} s")
    print(f"verdicts as hidden: {right} of {len(rows)}")


if __name__ == "__main__":
    main()
