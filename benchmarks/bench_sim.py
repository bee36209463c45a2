"""Simulator and controller benchmark.

    python benchmarks/bench_sim.py [--quick]

Reports: simulated seconds per wall second of a whole `airgait simulate` process for a 60 s
session (median of 3), the median controller step of each controller, the plant alone, a batched
open-loop replay, the pacing of a real-time session (lateness at 200, 500, 1000 Hz) and the
wall time of `airgait validate`.
"""

from __future__ import annotations

import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from controller.control.controllers import make_controller
from controller.interface.device import Measurement
from controller.model.orthosis import OrthosisModel
from controller.model.params import default_params
from controller.sim.plant import BatchPlant, Plant, PlantModel
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session, session_device
from controller.control.trajectories import SineTrajectory

AIRGAIT = [sys.executable, "-m", "app.cli"]


def whole_process(out: Path, controller: str, runs: int = 3) -> float:
    times = []
    for i in range(runs):
        cmd = AIRGAIT + ["simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "60",
                         "--controller", controller, "--out", str(out), "--name", f"{controller}{i}"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return 60.0 / statistics.median(times)


def controller_steps() -> dict[str, float]:
    model = OrthosisModel.from_params()
    traj = SineTrajectory(0.5)
    out = {}
    for name in ("paper", "allocation", "feedback"):
        for lag in (False, True):
            ctrl = make_controller(name, model, traj, lag_compensation=lag)
            samples = [(traj.sample(k * 0.005), Measurement(k * 0.005, 1.57, 0.4)) for k in range(400)]
            state = {"k": 0}

            def step(ctrl=ctrl, samples=samples, state=state):
                ref, meas = samples[state["k"] % 400]
                state["k"] += 1
                ctrl.step(ref, meas)

            out[ctrl.name] = statistics.median(timeit.repeat(step, number=2000, repeat=9)) / 2000 * 1e6
    return out


def plant_alone(integrator: str) -> float:
    import tomllib

    from controller.model.params import default_params_text, params_from_dict

    data = tomllib.loads(default_params_text())
    data["simulator"]["integrator"] = integrator
    plant = Plant(PlantModel.build(params_from_dict(data)), 0.005)
    plant.reset(1.57, 0.4, pressure_mpa=[0.1] * 6)
    t0 = time.perf_counter()
    for k in range(2000):
        plant.command([0.1 + 0.02 * math.sin(k * 0.03), 0.1, 0.1, 0.12, 0.1, 0.1])
        plant.advance(0.005)
    return 10.0 / (time.perf_counter() - t0)


def batch_replay(variants: int = 256, steps: int = 2000) -> float:
    params = default_params()
    models = [PlantModel.build(params) for _ in range(variants)]
    bp = BatchPlant(PlantModel.stack(models), 0.005)
    cmd = np.array([[0.1 + 0.02 * math.sin(k * 0.03), 0.1, 0.1, 0.12, 0.1, 0.1] for k in range(steps)])
    t0 = time.perf_counter()
    bp.replay(cmd, 1.57, 0.4)
    el = time.perf_counter() - t0
    return el / (variants * steps * 5) * 1e6  # us per variant per plant step


def paced(out: Path) -> dict[int, dict]:
    res = {}
    for rate in (200, 500, 1000):
        cfg = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=5.0,
                            rate_hz=rate, name=f"paced{rate}")
        t0 = time.perf_counter()
        r = run_session(cfg, out, device=session_device(cfg, realtime=True, start="reference"))
        res[rate] = {**r.loop.pacer, "wall_s": time.perf_counter() - t0, "ended": r.loop.ended}
    return res


def main() -> None:
    quick = "--quick" in sys.argv
    tmp = Path(tempfile.mkdtemp(prefix="airgait-bench-"))
    try:
        print("controller step, median [us]:")
        for name, us in controller_steps().items():
            print(f"  {name:16s} {us:7.1f}")
        for integ in ("midpoint", "rk4"):
            print(f"plant alone at 1 kHz ({integ}): {plant_alone(integ):.0f}x real time")
        print(f"batched replay (256 variants): {batch_replay():.3f} us per variant per plant step")
        for ctrl in ("paper", "allocation", "feedback"):
            print(f"airgait simulate, 60 s session, whole process ({ctrl}): {whole_process(tmp, ctrl, 1 if quick else 3):.0f}x real time")
        if not quick:
            for rate, st in paced(tmp).items():
                print(f"paced {rate} Hz, 5 s: {st['periods']} periods, late {st['late_periods']}, "
                      f"max lateness {1000 * st['max_lateness_s']:.2f} ms, mean {1000 * st['mean_lateness_s']:.3f} ms, "
                      f"wall {st['wall_s']:.2f} s")
            t0 = time.perf_counter()
            subprocess.run(AIRGAIT + ["validate", "--out", str(tmp / "validation")], check=True, capture_output=True)
            print(f"airgait validate: {time.perf_counter() - t0:.1f} s wall")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
