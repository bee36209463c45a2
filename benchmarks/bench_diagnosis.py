"""Diagnosis benchmark: a 60 s log at 200 Hz, the whole candidate catalogue.

    python benchmarks/bench_diagnosis.py [--runs 3]

For a few logs (clean, one hidden effect, two hidden effects, a dead time: the slowest replay
path) reports the median wall time of the diagnosis (without reading the file), split into the
residual-torque regression (how many candidate fits) and the replays (how many variants), and
the whole `airgait diagnose` process on one of them. Goal: <= 30 s (issue 9; stretch <= 5 s).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.analysis.diagnosis import check_log, diagnose
from controller.model.params import default_params
from controller.runtime.logs import read_log
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

CASES = {
    "clean walk": (TrajectorySpec(kind="recorded", period_s=2.0), []),
    "hysteresis, sine": (TrajectorySpec(kind="sine", frequency_hz=0.5, hip_amplitude_rad=0.3, knee_mean_rad=0.5,
                                        knee_amplitude_rad=0.3), ["hysteresis=12"]),
    "coulomb knee + extra thigh mass, walk": (TrajectorySpec(kind="recorded", period_s=2.0),
                                              ["coulomb_friction:knee=1.0", "extra_mass:thigh=0.8"]),
    "dead time, square": (TrajectorySpec(kind="square", frequency_hz=0.5, hip_amplitude_rad=0.3, knee_mean_rad=0.5,
                                         knee_amplitude_rad=0.3), ["pneumatic_delay=0.04"]),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--batch-min", type=int, default=None,
                    help="override core.BATCH_MIN_VARIANTS (1: always the batched plant; 10**9: always the scalar one)")
    args = ap.parse_args()
    if args.batch_min is not None:
        from controller.analysis.diagnosis import core
        core.BATCH_MIN_VARIANTS = args.batch_min
    params = default_params()
    with tempfile.TemporaryDirectory() as tmp:
        print(f"diagnosis of a {args.duration:g} s log at 200 Hz (median of {args.runs}):")
        print(f"  {'log':40s} {'total s':>8s} {'regress s':>10s} {'fits':>5s} {'replay s':>9s} {'variants':>8s}  verdict")
        first_folder = None
        for name, (traj, effects) in CASES.items():
            res = run_session(SessionConfig(trajectory=traj, duration_s=args.duration, effects=effects, seed=7,
                                            name=name.replace(" ", "_").replace(",", "")), tmp)
            first_folder = first_folder or res.folder
            log = read_log(res.folder)
            data = check_log(log.time_s, np.stack([log["hip_rad"], log["knee_rad"]], 1),
                             np.stack([log["hip_ref_rad"], log["knee_ref_rad"]], 1), log.commands_mpa,
                             log.measured_pressures_mpa)
            runs = [diagnose(data, params) for _ in range(args.runs)]
            t = {k: statistics.median(r.timing_s[k] for r in runs) for k in ("total", "regression", "replay")}
            r = runs[0]
            found = ", ".join(f"{f.cause}:{f.where}={next(iter(f.estimate.values())):g}" for f in r.findings)
            print(f"  {name:40s} {t['total']:8.2f} {t['regression']:10.2f} {r.timing_s['candidate_fits']:5d} "
                  f"{t['replay']:9.2f} {r.timing_s['replayed_variants']:8d}  {r.verdict} {found}", flush=True)
        cmd = [sys.executable, "-m", "app.cli", "diagnose", str(first_folder), "--report", str(Path(tmp) / "rep"),
               "--quiet"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        print(f"  whole `airgait diagnose --report` process (clean walk): {time.perf_counter() - t0:.2f} s")


if __name__ == "__main__":
    main()
