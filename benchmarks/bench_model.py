"""Model-core benchmark: what a controller pays per sample, single and vectorized.

    python benchmarks/bench_model.py

One sample = inverse dynamics + the six muscles' geometry + six pressure inversions. Reports the
median of repeated timings (timeit), the per-sample cost vectorized over 100k samples, and the
closed-form inverse against a numerical root finder (scipy's brentq) on the same polynomial.
"""

from __future__ import annotations

import math
import statistics
import timeit

import numpy as np
from scipy.optimize import brentq

from controller.model.orthosis import OrthosisModel


def median_us(fn, number: int, repeat: int = 15) -> float:
    return statistics.median(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def main() -> None:
    model = OrthosisModel.from_params()
    dyn, geo, pam = model.dynamics, model.geometry, model.pam
    inv = pam.pressure_for_force
    q = (1.3, 0.6, 0.4, -0.8, 2.0, -3.0)

    def one_sample():
        dyn.inverse(*q)
        g = geo.at(q[0], q[1])
        for y in g.contraction:
            inv(60.0, y)

    single = median_us(one_sample, 20000)
    id_only = median_us(lambda: dyn.inverse(*q), 100000)
    geo_only = median_us(lambda: geo.at(q[0], q[1]), 50000)
    inv_only = median_us(lambda: inv(60.0, 0.15), 100000)

    n = 100_000
    rng = np.random.default_rng(0)
    arrays = [rng.uniform(math.pi / 2 - 0.5, math.pi / 2 + 0.5, n), rng.uniform(0, 1.2, n),
              *rng.uniform(-2, 2, (2, n)), *rng.uniform(-10, 10, (2, n))]
    forces = rng.uniform(0, 300, (n, 6))

    def vectorized():
        dyn.inverse(*arrays)
        g = geo.evaluate(arrays[0], arrays[1])
        pam.pressure_for_force_array(forces, g.contraction)

    vec = statistics.median(timeit.repeat(vectorized, number=1, repeat=7)) / n * 1e6

    a1, a2, a3, a4, a5, a6, a7, a8, a9 = pam.coefficients

    def numerical(force_n: float, y: float) -> float:
        poly = lambda x: a1 + a2 * x + a3 * y + a4 * x * x + a5 * x * y + a6 * y * y + a7 * x * x * y + a8 * x * y * y + a9 * y ** 3 - force_n
        lo = pam.physical_branch_mpa(y)[0]
        return brentq(poly, lo, 0.5, xtol=1e-12)

    assert abs(numerical(60.0, 0.15) - inv(60.0, 0.15)[0]) < 1e-9
    num = median_us(lambda: numerical(60.0, 0.15), 5000)

    print(f"single sample (ID + 6 geometry + 6 inversions): median {single:.2f} us   (target <= 10 us)")
    print(f"  inverse dynamics {id_only:.2f} us, geometry of six muscles {geo_only:.2f} us, one pressure inversion {inv_only:.3f} us")
    print(f"vectorized over {n} samples: {vec:.3f} us per sample   (target <= 0.5 us)")
    print(f"pressure inversion: closed form {inv_only:.3f} us vs numerical root finding (brentq) {num:.1f} us: "
          f"{num / inv_only:.0f}x faster")


if __name__ == "__main__":
    main()
