"""The diagnosis finds hidden effects: every catalogue cause, on this project's simulator and on an
independently written plant; clean data gives no finding; two effects at once; effects outside the
catalogue are not called explained; the extended model tracks better in a second session."""

from __future__ import annotations

import numpy as np
import pytest

from controller.analysis.diagnosis import diagnose
from controller.analysis.diagnosis.core import check_log
from controller.model.params import default_params
from tests.diagnosis_cases import (CAUSES, TRAJECTORIES, draw, estimate, held_out_gain, max_command_mpa,
                                   session_log, spec)
from tests.independent_plant import Rig, make_log

PARAMS = default_params()


def _check_found(diag, cause, where, value):
    assert diag.verdict in ("explained", "partly_explained"), diag.sentence
    first = diag.findings[0]
    assert (first.cause, first.where) == (cause, where), diag.sentence
    assert abs(estimate(first) - value) <= 0.25 * abs(value), (estimate(first), value)
    assert held_out_gain(diag) >= 0.5, diag.sentence


@pytest.mark.parametrize("cause", list(CAUSES))
def test_each_cause_is_found_on_the_projects_simulator(tmp_path, cause):
    seed = 11 + list(CAUSES).index(cause)
    where, traj, value = draw(cause, seed)
    if cause == "supply_limit":
        value *= max_command_mpa(traj)
    data = session_log(tmp_path, traj, [spec(cause, where, value)], seed)
    _check_found(diagnose(data, PARAMS), cause, where, value)


@pytest.mark.parametrize("cause", list(CAUSES))
def test_each_cause_is_found_on_an_independent_plant(cause):
    seed = 101 + list(CAUSES).index(cause)
    where, traj, value = draw(cause, seed)
    if cause == "supply_limit":
        value *= max_command_mpa(traj)
    rig = Rig().apply(cause, where, value)
    log = make_log(PARAMS, TRAJECTORIES[traj].build(), 14.0, rig, seed=seed, rate_hz=100.0)
    data = check_log(log["time_s"], log["angles_rad"], log["ref_rad"], log["commands_mpa"])
    _check_found(diagnose(data, PARAMS), cause, where, value)


CLEAN_CASES = [("own", "sine", 1), ("own", "square", 2), ("own", "walk", 3), ("own", "sine", 4), ("own", "walk", 5),
               ("independent", "sine", 6), ("independent", "square", 7), ("independent", "walk", 8),
               ("independent", "sine", 9), ("independent", "square", 10)]


@pytest.mark.parametrize("plant,traj,seed", CLEAN_CASES)
def test_clean_data_gives_no_discrepancy_and_no_finding(tmp_path, plant, traj, seed):
    # The independent plant starts from a state the log does not record (a transient).
    if plant == "own":
        data = session_log(tmp_path, traj, [], seed, duration_s=12.0)
    else:
        log = make_log(PARAMS, TRAJECTORIES[traj].build(), 12.0, Rig(), seed=seed, rate_hz=100.0)
        data = check_log(log["time_s"], log["angles_rad"], log["ref_rad"], log["commands_mpa"])
    diag = diagnose(data, PARAMS)
    assert diag.verdict == "no_discrepancy", diag.sentence
    assert diag.findings == []


def test_two_hidden_effects_are_both_named(tmp_path):
    data = session_log(tmp_path, "walk", ["coulomb_friction:knee=1.0", "extra_mass:thigh=0.8"], 21)
    diag = diagnose(data, PARAMS)
    named = {(f.cause, f.where) for f in diag.findings}
    assert {("coulomb_friction", "knee"), ("extra_mass", "thigh")} <= named, diag.sentence
    assert held_out_gain(diag) >= 0.5


OUTSIDE = {
    "drifting_sensor_gain": dict(gain_drift_per_s=0.012),
    "valve_dead_band": dict(dead_band_mpa=0.05),
    "intermittent_contact": dict(contact=(1.40, 25.0, 0.5)),
    "muscle_fatigue": dict(fatigue_per_s=0.02),
}


@pytest.mark.parametrize("name", list(OUTSIDE))
def test_effects_outside_the_catalogue_are_not_called_explained(name):
    rig = Rig(**OUTSIDE[name])
    log = make_log(PARAMS, TRAJECTORIES["sine"].build(), 14.0, rig, seed=31, rate_hz=100.0)
    data = check_log(log["time_s"], log["angles_rad"], log["ref_rad"], log["commands_mpa"])
    diag = diagnose(data, PARAMS)
    assert diag.verdict in ("partly_explained", "unexplained"), diag.sentence
    # What remains is described: its size against the noise, and the sentence says it.
    left = diag.remaining
    assert any(left[j]["systematic_rad"] > left[j]["noise_rad"] for j in ("hip", "knee"))
    assert "systematic" in left["description"]
    assert left["description"] in diag.sentence or diag.verdict == "unexplained"


def test_end_to_end_the_extended_model_tracks_better(tmp_path):
    """Session with a hidden effect -> log -> diagnosis -> extended parameters -> a second session
    (same rig, same effect) whose controller uses the extended model: tracking improves."""
    from controller.analysis.diagnosis.extend import extended_params
    from controller.runtime.session import SessionConfig, run_session

    hidden = ["hysteresis=12", "extra_mass:shank=0.5"]
    cfg = dict(trajectory=TRAJECTORIES["sine"], duration_s=16.0, effects=hidden, seed=41)
    first = run_session(SessionConfig(**cfg, name="first"), tmp_path)
    from tests.diagnosis_cases import log_data
    from controller.runtime.logs import read_log

    diag = diagnose(log_data(read_log(first.folder)), PARAMS)
    assert diag.findings and diag.findings[0].cause == "hysteresis"
    ext = extended_params(PARAMS, diag.effects())
    second = run_session(SessionConfig(**cfg, name="second"), tmp_path, params=ext)
    before = max(first.metrics.rmse_hip_rad, first.metrics.rmse_knee_rad)
    after = max(second.metrics.rmse_hip_rad, second.metrics.rmse_knee_rad)
    assert after < 0.5 * before, (before, after)


def test_the_plain_and_the_batched_replay_agree():
    """The scalar Plant, variant after variant, and the batched plant give the same angles."""
    from controller.analysis.diagnosis import core
    from controller.sim.effects import parse_effects
    from controller.sim.plant import PlantModel

    rng = np.random.default_rng(0)
    cmd = np.clip(0.15 + 0.05 * np.cumsum(rng.normal(0, 0.05, (200, 6)), axis=0), 0.0, 0.5)
    variants = ([], ["hysteresis=10", "sensor_offset:hip=0.02"], ["extra_mass:shank=0.5", "coulomb_friction:knee=1"],
                ["pneumatic_delay=0.013"])
    models = [PlantModel.build(PARAMS, parse_effects(e)) for e in variants]
    state = (1.6, 0.4, 0.1, -0.2)
    plain = core.replay_models(models, cmd, 0.005, state, cmd[0], batched=False)
    batched = core.replay_models(models, cmd, 0.005, state, cmd[0], batched=True)
    assert np.all(np.isfinite(plain))
    assert np.max(np.abs(plain[1:] - plain[0])) > 1e-3  # the variants differ, so agreeing means something
    assert np.max(np.abs(plain - batched)) < 1e-9
    assert core.replay_models(models, cmd, 0.005, state, cmd[0]).shape == plain.shape


def test_an_ambiguity_is_named_with_the_experiment_that_separates_it(tmp_path):
    """On one sine frequency an extra thigh mass and a passive hip spring act alike (issue 9)."""
    data = session_log(tmp_path, "sine", ["extra_mass:thigh=0.7"], 51, duration_s=14.0)
    diag = diagnose(data, PARAMS)
    assert diag.findings[0].cause == "extra_mass"
    alternatives = [(c["cause"], c["where"]) for a in diag.ambiguity for c in a["alternative"]]
    assert ("passive_stiffness", "hip") in alternatives
    assert any("frequency" in a["experiment"] for a in diag.ambiguity)
    assert "passive_stiffness" in diag.sentence
