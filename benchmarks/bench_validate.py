"""`airgait validate`, whole process: wall and CPU time (the process and its pool), medians.

    python benchmarks/bench_validate.py [--runs 3] [--root DIR]

``--root DIR``: run the code of another checkout (PYTHONPATH=DIR), for a before/after on the
same machine. Prints each run and the medians, with the load average (the machine is shared).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def one_run(root: str | None) -> tuple[float, float]:
    env = dict(os.environ)
    if root:
        env["PYTHONPATH"] = root
    with tempfile.TemporaryDirectory() as out:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import sys; from app.cli import main; sys.exit(main())", "validate", "--out", out],
                       check=True, env=env, stdout=subprocess.DEVNULL, cwd=root or None)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--root", default=None)
    args = ap.parse_args()
    walls, cpus = [], []
    for i in range(args.runs):
        wall, cpu = one_run(args.root)
        walls.append(wall)
        cpus.append(cpu)
        print(f"run {i + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU, load average {os.getloadavg()[0]:.2f}", flush=True)
    print(f"median: {statistics.median(walls):.1f} s wall, {statistics.median(cpus):.1f} s CPU "
          f"(load average now {' '.join(f'{x:.2f}' for x in os.getloadavg())})")


if __name__ == "__main__":
    main()
