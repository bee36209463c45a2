"""The dynamic characterization (controller/analysis/bench/cycles.py) against the bench model that
made the data (controller/analysis/bench/model.py): the hysteresis put in, and which cycles the
model let complete. The static surface used is the one fitted to the same muscle's static test,
as in the workflow (characterize static, then dynamic with its parameters)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.analysis.bench.cycles import COMPLETION_TOLERANCE, analyse_dynamic, find_cycles
from controller.analysis.bench.model import DEFAULT_MUSCLE, simulate_dynamic, simulate_static, with_hysteresis
from controller.analysis.bench.surface import PAPER_DEGREES, choose_fit, fit_all

REST_LENGTH_M = DEFAULT_MUSCLE.rest_length_m
LOADED_20S = ((10.0, 20.0), (20.0, 20.0))


def static_surface(muscle, seed):
    s = simulate_static(muscle, seed=seed)
    return choose_fit(fit_all(s["pressure_mpa"], s["contraction"], s["force_n"], PAPER_DEGREES)).chosen


def analyse(data, fit):
    return analyse_dynamic(data["time_s"], data["pressure_mpa"], data["contraction"], data["load_kg"], fit.evaluate,
                           REST_LENGTH_M, fit.pressure_range_mpa, fit.contraction_range)


@pytest.fixture(scope="module")
def paper_protocol():
    data, truth = simulate_dynamic(DEFAULT_MUSCLE, seed=21)
    fit = static_surface(DEFAULT_MUSCLE, seed=22)
    return data, truth, analyse(data, fit)


def test_the_bench_model_makes_the_papers_observation(paper_protocol):
    _, truth, _ = paper_protocol
    by = {(c["load_kg"], c["cycle_s"], c["peak_mpa"]): c for c in truth.cycles}
    # "for high values of the pressure 10 s are not enough to complete the loading-unloading cycle"
    assert not by[(0.0, 10.0, 0.5)]["completed"] and not by[(0.0, 10.0, 0.4)]["completed"]
    assert by[(0.0, 10.0, 0.1)]["completed"]
    # "with a time cycle of 20 s ... with all the values of the pressure, the cycle is completed", loads too
    assert all(c["completed"] for c in truth.cycles if c["cycle_s"] == 20.0)


def test_every_cycle_is_found_with_its_cycle_time_and_peak(paper_protocol):
    _, truth, analysis = paper_protocol
    assert len(analysis.cycles) == len(truth.cycles) == 20
    for found, made in zip(analysis.cycles, truth.cycles):
        assert found.load_kg == made["load_kg"]
        assert found.cycle_s == pytest.approx(made["cycle_s"], rel=0.03)
        assert found.peak_mpa == pytest.approx(made["peak_mpa"], rel=0.03)
        assert found.start_s == pytest.approx(made["start_s"], abs=0.15)


def test_completion_is_reported_where_the_bench_model_made_it_so(paper_protocol):
    _, truth, analysis = paper_protocol
    clear = 0
    for found, made in zip(analysis.cycles, truth.cycles):
        # Judge the cycles whose loop is clearly closed or open (residual below 0.6 or above twice
        # the 10 % tolerance); a cycle near the tolerance may go either way under sensor noise.
        if made["residual"] < 0.6 * COMPLETION_TOLERANCE or made["residual"] > 2 * COMPLETION_TOLERANCE:
            assert found.completed == made["completed"], (made, found.residual)
            clear += 1
    assert clear >= 18
    slow = next(c for c in analysis.cycles if c.load_kg == 0 and c.cycle_s < 15 and c.peak_mpa > 0.45)
    assert not slow.completed  # the paper's 10 s cycle at 0.5 MPa


def test_fitted_half_width_matches_the_hysteresis_put_into_the_bench(paper_protocol):
    _, truth, analysis = paper_protocol
    assert analysis.hysteresis_n == pytest.approx(truth.hysteresis_n, rel=0.15)
    for load in (10.0, 20.0):
        assert analysis.hysteresis_per_load_n[load] == pytest.approx(truth.hysteresis_n, rel=0.15)


def test_loops_run_the_way_friction_makes_them(paper_protocol):
    _, _, analysis = paper_protocol
    # Falling pressure: the friction holds the muscle contracted, so the unloading curve lies above
    # the loading curve at every level where both are measured.
    widths = [w for c in analysis.cycles if c.completed for w in c.widths_contraction.values()]
    assert len(widths) > 40 and min(widths) > 0.0


@pytest.mark.parametrize("half_width_n", [0.0, 25.0])
def test_other_half_widths_are_recovered(half_width_n):
    muscle = with_hysteresis(DEFAULT_MUSCLE, half_width_n)
    data, truth = simulate_dynamic(muscle, seed=31, runs=LOADED_20S, pressures_mpa=(0.3, 0.5), dt_s=0.002)
    analysis = analyse(data, static_surface(muscle, seed=32))
    if half_width_n == 0.0:
        # no braid friction: no hysteresis read from the viscous term or the surface's error (1 N:
        # the load cell's 2 N noise averaged over the static test)
        assert abs(analysis.hysteresis_n) <= 1.0
    else:
        assert analysis.hysteresis_n == pytest.approx(half_width_n, rel=0.15)


def test_a_file_without_cycles_is_refused():
    from controller.analysis.bench.cycles import CycleError

    t = np.arange(0.0, 10.0, 0.01)
    with pytest.raises(CycleError, match="no pressure cycles"):
        analyse_dynamic(t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), lambda p, e: p, 0.4)
    assert find_cycles(t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)) == []
