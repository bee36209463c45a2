"""A physically based PAM bench: the paper's static and dynamic tests, simulated.

The paper's bench data are not published, so this model writes bench files in the FORMATS.md
layouts; a real bench's files take their place unchanged.

Muscle (Tondu-Lopez McKibben model, with its pressure-dependent end correction k):

    F_p(P, e) = pi r0^2 P_eff [a (1 - k(P) e)^2 - b],   a = 3 / tan^2(theta0),  b = 1 / sin^2(theta0)
    k(P) = k0 + k1 exp(-P / P_k),   P_eff = max(P - P_th, 0)   (the bladder's threshold pressure)
    F_s(P, e) = F_p - F_b tanh(e / e_b)  (e > 0: the bladder pulls the muscle back to rest length)
    F_s(P, e) = F_p - K_s e              (e < 0: the braid resists stretching)

with P the gauge pressure and e the contraction. The default numbers resemble the paper's muscle:
theta0 = 18 deg, r0 = 6.2 mm, a 0.02 MPa bladder threshold and a 40 N bladder pull give 1046 N
at 0.5 MPa and e = 0 (the paper's polynomial: 1068 N); r0 and k0 were least-squares matched to
the paper's polynomial over its characterized range (33 N RMS difference where the polynomial is
positive; the paper's own fit residual is 21 N).

Braid friction (hysteresis): the muscle's tension is F_s + hysteresis_force_n(H, lengthening
speed) + c * lengthening speed, the SAME form the simulator and the diagnosis use
(controller/sim/effects.py: higher while lengthening by the half-width H, tanh-smoothed over
10 mm/s), plus a small viscous term c. In the isometric (static) test the braid slides as the
pressure changes: the load cell reads F_s - H while the pressure rises (the braid tends to shorten)
and F_s + H while it falls.

Regulator and venting: the muscle pressure follows the set pressure with a first-order lag, but
the exhaust's flow limits how fast it can fall: |dP/dt| <= R_v sqrt(P / P_ref) near atmosphere
(subsonic orifice flow). A fast cycle to a high pressure outruns it: the muscle is still under
pressure, and contracted, when the set pressure is back at zero (the paper: "for high values of
the pressure 10 s are not enough to complete the loading-unloading cycle"). Its residual at the
cycle's end grows as P_max / T^2.

Dynamic test (one end fixed, the other free or carrying a load): quasi-static force balance of a
massless end, tension = m g, solved for the lengthening speed at each 1 ms step.

Noise: load cell 2 N, pressure sensor 1 kPa, potentiometer 0.1 mm on the muscle length (1 sigma,
Gaussian, independent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from controller.sim.effects import hysteresis_force_n

G_MPS2 = 9.81
# The paper's protocol: set pressures, cycle times, loads.
PAPER_PRESSURES_MPA = (0.1, 0.2, 0.3, 0.4, 0.5)
# (load_kg, cycle_s): free end at 10 s and 20 s, then 10 and 20 kg at 20 s.
PAPER_DYNAMIC_RUNS = ((0.0, 10.0), (0.0, 20.0), (10.0, 20.0), (20.0, 20.0))
COMPLETION_TOLERANCE = 0.10   # a loop is closed when it is back within 10 % of its excursion


@dataclass(frozen=True)
class BenchMuscle:
    """Tondu-Lopez McKibben muscle with braid friction, and the bench around it."""

    radius_m: float = 0.00622
    braid_angle_rad: float = math.radians(18.0)
    k0: float = 1.195
    k1: float = 0.3
    k_pressure_mpa: float = 0.1
    threshold_mpa: float = 0.02
    bladder_force_n: float = 40.0            # F_b: the bladder's pull back to rest length (e > 0)
    bladder_contraction: float = 0.01        # e_b: ... reached over this contraction
    braid_stretch_stiffness_n: float = 5000.0  # per unit contraction (e < 0)
    rest_length_m: float = 0.40
    hysteresis_n: float = 12.0               # half-width H, the effects.py form
    damping_n_s_per_m: float = 60.0
    end_mass_kg: float = 0.2                 # end fitting and potentiometer slider of the "free" end
    regulator_time_constant_s: float = 0.05
    vent_rate_mpa_s: float = 0.05            # R_v
    vent_reference_mpa: float = 0.1          # P_ref: |dP/dt| <= R_v sqrt(P / P_ref) while venting
    fill_rate_mpa_s: float = 2.0
    load_cell_noise_n: float = 2.0
    pressure_noise_mpa: float = 0.001
    potentiometer_noise_m: float = 0.0001

    def pressure_force_n(self, pressure_mpa, contraction):
        th = self.braid_angle_rad
        a = 3.0 / math.tan(th) ** 2
        b = 1.0 / math.sin(th) ** 2
        p = np.asarray(pressure_mpa, dtype=float)
        e = np.asarray(contraction, dtype=float)
        k = self.k0 + self.k1 * np.exp(-np.maximum(p, 0.0) / self.k_pressure_mpa)
        p_eff = np.maximum(p - self.threshold_mpa, 0.0) * 1e6
        return math.pi * self.radius_m**2 * p_eff * (a * (1.0 - k * e) ** 2 - b)

    def static_force_n(self, pressure_mpa, contraction):
        """F_s: the tension without friction (may be negative: the muscle would need a push)."""
        e = np.asarray(contraction, dtype=float)
        elastic = np.where(e > 0.0, self.bladder_force_n * np.tanh(e / self.bladder_contraction),
                           self.braid_stretch_stiffness_n * e)
        return self.pressure_force_n(pressure_mpa, e) - elastic

    @property
    def contraction_noise(self) -> float:
        return self.potentiometer_noise_m / self.rest_length_m


DEFAULT_MUSCLE = BenchMuscle()


# ------------------------------------------------------------------------ static test
def simulate_static(muscle: BenchMuscle = DEFAULT_MUSCLE, seed: int = 0,
                    contractions=tuple(np.round(np.arange(0.0, 0.3001, 0.025), 4)),
                    pressure_step_mpa: float = 0.025, pressure_max_mpa: float = 0.5) -> dict[str, np.ndarray]:
    """The paper's static test: ends fixed at each contraction, the pressure stepped 0 -> max -> 0.

    Returns the FORMATS.md static columns (measured, with noise). The load cell reads tension
    only (a slack muscle reads 0 plus noise).
    """
    rng = np.random.default_rng(seed)
    up = np.round(np.arange(0.0, pressure_max_mpa + 1e-9, pressure_step_mpa), 6)
    sweep = np.concatenate([up, up[-2::-1]])
    rising = np.concatenate([np.ones(up.size, bool), np.zeros(up.size - 1, bool)])
    p_true = np.tile(sweep, len(contractions))
    e_true = np.repeat(np.asarray(contractions, dtype=float), sweep.size)
    sign = np.tile(np.where(rising, -1.0, 1.0), len(contractions))
    tension = muscle.static_force_n(p_true, e_true) + sign * muscle.hysteresis_n
    n = p_true.size
    return {
        "pressure_mpa": np.maximum(p_true + rng.normal(0.0, muscle.pressure_noise_mpa, n), 0.0),
        "contraction": e_true + rng.normal(0.0, muscle.contraction_noise, n),
        "force_n": np.maximum(tension, 0.0) + rng.normal(0.0, muscle.load_cell_noise_n, n),
    }


# ----------------------------------------------------------------------- dynamic test
@dataclass(frozen=True)
class DynamicTruth:
    """What the bench model did, for checking an analysis against it."""

    hysteresis_n: float
    cycles: list[dict] = field(default_factory=list)  # load_kg, cycle_s, peak_mpa, start_s, residual, completed


def _set_pressure(t, start, cycle_s, peak):
    """The paper's cycle: zero -> set value -> zero, linear ramps, after ``start``."""
    u = (t - start) / cycle_s
    return np.where((u > 0.0) & (u < 1.0), peak * (1.0 - np.abs(2.0 * u - 1.0)), 0.0)


def _equilibrium_contraction(muscle: BenchMuscle, pressure_mpa: float, load_n: float) -> float:
    """Contraction at which F_s(P, e) = load (bisection; F_s falls with e)."""
    lo, hi = -0.5, 0.6
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if float(muscle.static_force_n(pressure_mpa, mid)) > load_n:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def simulate_dynamic(muscle: BenchMuscle = DEFAULT_MUSCLE, seed: int = 0, runs=PAPER_DYNAMIC_RUNS,
                     pressures_mpa=PAPER_PRESSURES_MPA, rest_before_s: float = 3.0, rest_after_s: float = 5.0,
                     sample_hz: float = 100.0, dt_s: float = 0.001) -> tuple[dict[str, np.ndarray], DynamicTruth]:
    # dt_s: explicit Euler on the contraction; its stiffest rate, |dF_s/de| / (L0 c) ~ 400 /s at the
    # default numbers, keeps steps up to 2 ms monotone (rate * dt < 1).
    """The paper's dynamic test: for each (load, cycle time) and set pressure, one cycle from rest.

    Each cycle is simulated from rest (rest_before_s at zero pressure, the cycle, rest_after_s),
    all cycles at once (numpy over cycles). Returns the FORMATS.md dynamic columns (measured, with
    noise, cycles one after another in time) and the truth: the half-width and, per cycle, whether
    the loop closed within the cycle time (the muscle's noise-free pressure and contraction back
    within 10 % of their excursion at the end of the cycle).
    """
    rng = np.random.default_rng(seed)
    cases = [(load, cycle, p) for load, cycle in runs for p in pressures_mpa]
    if not cases:
        raise ValueError("no cycles to simulate")
    loads = np.array([c[0] for c in cases])
    cycles = np.array([c[1] for c in cases])
    peaks = np.array([c[2] for c in cases])
    durations = rest_before_s + cycles + rest_after_s
    steps = int(round(float(durations.max()) / dt_s))
    every = int(round(1.0 / (sample_hz * dt_s)))
    weight_n = (loads + muscle.end_mass_kg) * G_MPS2
    # Table of v -> H tanh(v / v0) + c v (odd, increasing), inverted by interpolation.
    v_grid = np.sinh(np.linspace(-8.0, 8.0, 8001)) * 2e-3
    g_grid = hysteresis_force_n(muscle.hysteresis_n, v_grid, tanh=np.tanh) + muscle.damping_n_s_per_m * v_grid
    p = np.zeros(len(cases))
    e = np.array([_equilibrium_contraction(muscle, 0.0, w) for w in weight_n])
    n_out = steps // every + 1
    out_p = np.empty((n_out, len(cases)))
    out_e = np.empty((n_out, len(cases)))
    k_out = 0
    tau = muscle.regulator_time_constant_s
    for step in range(steps + 1):
        t = step * dt_s
        if step % every == 0:
            out_p[k_out], out_e[k_out] = p, e
            k_out += 1
        p_set = _set_pressure(t, rest_before_s, cycles, peaks)
        rate = (p_set - p) / tau
        vent_limit = muscle.vent_rate_mpa_s * np.sqrt(np.maximum(p, 0.0) / muscle.vent_reference_mpa)
        rate = np.clip(rate, -vent_limit, muscle.fill_rate_mpa_s)
        # Force balance of the massless end: F_s + H tanh(v/v0) + c v = m g  ->  lengthening speed v.
        imbalance = weight_n - muscle.static_force_n(p, e)
        v = np.interp(imbalance, g_grid, v_grid)
        e = e - v * dt_s / muscle.rest_length_m
        p = np.maximum(p + rate * dt_s, 0.0)
    time = np.arange(n_out) * every * dt_s
    truth_cycles = []
    columns = {"time_s": [], "pressure_mpa": [], "contraction": [], "load_kg": []}
    offset = 0.0
    for k, (load, cycle, peak) in enumerate(cases):
        keep = time <= durations[k] + 1e-9
        tk = time[keep]
        pk, ek = out_p[keep, k], out_e[keep, k]
        i0 = int(round(rest_before_s * sample_hz))
        i1 = int(round((rest_before_s + cycle) * sample_hz))
        excursion_e = float(ek[i0:i1].max() - ek[i0])
        residual = max(float(pk[i1] - pk[i0]) / peak, float(ek[i1] - ek[i0]) / max(excursion_e, 1e-9))
        truth_cycles.append({"load_kg": float(load), "cycle_s": float(cycle), "peak_mpa": float(peak),
                             "start_s": offset + rest_before_s, "residual": residual,
                             "completed": residual < COMPLETION_TOLERANCE})
        n = tk.size
        columns["time_s"].append(offset + tk)
        columns["pressure_mpa"].append(np.maximum(pk + rng.normal(0.0, muscle.pressure_noise_mpa, n), 0.0))
        columns["contraction"].append(ek + rng.normal(0.0, muscle.contraction_noise, n))
        columns["load_kg"].append(np.full(n, float(load)))
        offset += float(tk[-1]) + 1.0 / sample_hz
    data = {c: np.concatenate(v) for c, v in columns.items()}
    return data, DynamicTruth(hysteresis_n=muscle.hysteresis_n, cycles=truth_cycles)


def with_hysteresis(muscle: BenchMuscle, half_width_n: float) -> BenchMuscle:
    return replace(muscle, hysteresis_n=float(half_width_n))
