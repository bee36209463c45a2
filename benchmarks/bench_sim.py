"""Simulator and controller benchmark.

    python benchmarks/bench_sim.py [--quick]

Reports medians: the controller step of each controller; the plant kernel per plant step
(compiled and as plain Python); the plant alone; batched open-loop replays (64 and 1024
variants, hysteresis and Coulomb friction on) in variant-steps per second; whole processes
(`airgait simulate` of a 60 s session, `airgait replay` of a 60 s log, `airgait validate`) as
simulated seconds per wall second, with the CPU seconds they used beside (the machine is shared:
wall time depends on the load, CPU time much less); the pacing of a real-time session.
"""

from __future__ import annotations

import importlib.util
import math
import resource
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
import controller.sim.plant as plant_module
from controller.sim import kernel
from controller.sim.effects import parse_effects
from controller.sim.plant import BatchPlant, Plant, PlantModel
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session, session_device
from controller.control.trajectories import SineTrajectory

AIRGAIT = [sys.executable, "-m", "app.cli"]


def _child_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_process(cmd: list[str], runs: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``runs`` runs of a command."""
    walls, cpus = [], []
    for _ in range(runs):
        c0, t0 = _child_cpu_s(), time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        walls.append(time.perf_counter() - t0)
        cpus.append(_child_cpu_s() - c0)
    return statistics.median(walls), statistics.median(cpus)


def whole_process(out: Path, controller: str, runs: int = 5) -> tuple[float, float]:
    """`airgait simulate` of a 60 s session: (x real time by wall, by CPU). One run more than
    ``runs`` first, not counted: it warms the page cache."""
    walls, cpus = [], []
    for i in range(runs + 1):
        wall, cpu = timed_process(AIRGAIT + ["simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "60",
                                             "--controller", controller, "--seed", "1", "--out", str(out),
                                             "--name", f"{controller}{i}"], 1)
        if i:
            walls.append(wall)
            cpus.append(cpu)
    return 60.0 / statistics.median(walls), 60.0 / statistics.median(cpus)


def replay_process(out: Path, runs: int = 5) -> tuple[float, float]:
    """`airgait replay` of a 60 s log: (x real time by wall, by CPU)."""
    subprocess.run(AIRGAIT + ["simulate", "--duration", "60", "--frequency", "0.5", "--out", str(out),
                              "--name", "replay60"], check=True, capture_output=True)
    wall, cpu = timed_process(AIRGAIT + ["replay", str(out / "replay60")], runs)
    return 60.0 / wall, 60.0 / cpu


def pure_kernel():
    """controller/sim/kernel.py (and the muscle paths) loaded as plain Python."""
    import sys

    root = Path(kernel.__file__).resolve().parents[2]
    modules = {}
    for name, rel in (("pure_geometry_kernel", "controller/model/geometry_kernel.py"),
                      ("pure_kernel", "controller/sim/kernel.py")):
        spec = importlib.util.spec_from_file_location(name, root / rel)
        module = importlib.util.module_from_spec(spec)
        saved = sys.modules.get("controller.model.geometry_kernel")
        if "pure_geometry_kernel" in modules:
            sys.modules["controller.model.geometry_kernel"] = modules["pure_geometry_kernel"]
        try:
            spec.loader.exec_module(module)
        finally:
            sys.modules["controller.model.geometry_kernel"] = saved
        modules[name] = module
    return modules["pure_kernel"]


def kernel_step_ns(module, effects: str, steps: int = 20000) -> float:
    from array import array

    model = PlantModel.build(default_params(), parse_effects([effects] if effects else []))
    par, rows = array("d", model.kernel_numbers(1e-3)[0]), model.geometry.kernel_rows
    u = array("d", [0.1 + 0.02 * math.sin(k) for k in range(6)])

    def run():
        x = array("d", [1.5, 0.5, 0.3, -0.2, 0.1, 0.1, 0.1, 0.12, 0.1, 0.1] + [0.0] * (module.STATE_SIZE - 10))
        module.step(par, rows, x, u, steps)

    return statistics.median(timeit.repeat(run, number=1, repeat=7)) / steps * 1e9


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


HYSTERESIS_AND_FRICTION = "hysteresis={h},coulomb_friction={c}"


def batch_replay(variants: int, steps: int) -> float:
    """Open-loop replay of varied commands into ``variants`` rigs (hysteresis 5-15 N, Coulomb
    friction 0.1-0.5 N m, all different): million variant-steps (plant steps) per second."""
    params = default_params()
    models = [PlantModel.build(params, parse_effects([HYSTERESIS_AND_FRICTION.format(h=5 + 10 * (i % 11) / 10,
                                                                                     c=0.1 + 0.4 * (i % 7) / 6)]))
              for i in range(variants)]
    bp = BatchPlant(PlantModel.stack(models), 0.005)
    cmd = np.array([[0.15 + 0.1 * math.sin(k * 0.03), 0.15, 0.1 + 0.05 * math.cos(k * 0.05), 0.12, 0.1, 0.1]
                    for k in range(steps)])
    times = timeit.repeat(lambda: bp.replay(cmd, 1.57, 0.4), number=1, repeat=5)
    return variants * steps * bp.substeps / statistics.median(times) / 1e6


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
    runs = 1 if quick else 5
    tmp = Path(tempfile.mkdtemp(prefix="airgait-bench-"))
    try:
        print(f"kernel compiled: {kernel.COMPILED}")
        print("controller step, median [us]:")
        for name, us in controller_steps().items():
            print(f"  {name:16s} {us:7.1f}")
        effects = HYSTERESIS_AND_FRICTION.format(h=10, c=0.3)
        pure = pure_kernel()
        for label, module in (("compiled", kernel), ("pure Python", pure)):
            if label == "compiled" and not kernel.COMPILED:
                continue
            for spec in ("", effects):
                print(f"plant kernel, {label}, {spec or 'nominal'}: {kernel_step_ns(module, spec, 2000 if module is pure else 20000):.0f} ns per plant step")
        for integ in ("midpoint", "rk4"):
            print(f"plant alone at 1 kHz ({integ}): {plant_alone(integ):.0f}x real time")
        for variants, steps in ((64, 2000), (1024, 400)):
            print(f"batched replay, {variants} variants, hysteresis and friction on: "
                  f"{batch_replay(variants, steps):.2f} M variant-steps/s")
        saved, plant_module.kernel = plant_module.kernel, pure
        try:
            print(f"batched replay, 64 variants, pure Python kernel: {batch_replay(64, 100):.3f} M variant-steps/s")
        finally:
            plant_module.kernel = saved
        for ctrl in ("paper", "allocation", "feedback"):
            wall, cpu = whole_process(tmp, ctrl, runs)
            print(f"airgait simulate, 60 s session, whole process ({ctrl}): {wall:.0f}x real time (by CPU time {cpu:.0f}x)")
        wall, cpu = replay_process(tmp, runs)
        print(f"airgait replay of a 60 s log, whole process: {wall:.0f}x real time (by CPU time {cpu:.0f}x)")
        if not quick:
            for rate, st in paced(tmp).items():
                print(f"paced {rate} Hz, 5 s: {st['periods']} periods, late {st['late_periods']}, "
                      f"max lateness {1000 * st['max_lateness_s']:.2f} ms, mean {1000 * st['mean_lateness_s']:.3f} ms, "
                      f"wall {st['wall_s']:.2f} s")
            wall, cpu = timed_process(AIRGAIT + ["validate", "--out", str(tmp / "validation")], 3)
            print(f"airgait validate: {wall:.1f} s wall ({cpu:.1f} s CPU, all processes)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
