"""``airgait diagnose``: its outputs (diagnosis.json per FORMATS.md, report, extended parameters),
bad logs refused with one line, and the parameter file's [effects] section."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from controller.model.params import ParameterError, default_params, params_from_dict
from controller.runtime.session import SessionConfig, run_session
from tests.diagnosis_cases import TRAJECTORIES
from tests.cli_helpers import run


@pytest.fixture(scope="module")
def hidden_log(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sessions")
    result = run_session(SessionConfig(trajectory=TRAJECTORIES["sine"], duration_s=14.0,
                                       effects=["coulomb_friction:knee=1.2"], seed=3, name="hidden"), folder)
    return result.folder / "log.csv"


def test_diagnose_writes_the_json_the_report_and_the_extended_parameters(capsys, tmp_path, hidden_log):
    from controller.runtime.files import load_params

    out_json, report, ext = tmp_path / "d.json", tmp_path / "report", tmp_path / "ext.toml"
    code, out, err = run(capsys, "diagnose", hidden_log, "--json", out_json, "--report", report,
                         "--write-params", ext)
    assert code == 0, err
    assert "coulomb_friction at knee" in out
    data = json.loads(out_json.read_text())
    # the contract of FORMATS.md
    assert data["verdict"] in ("no_discrepancy", "explained", "partly_explained", "unexplained")
    assert set(data["rmse_nominal_rad"]) == {"hip", "knee"} == set(data["rmse_extended_rad"])
    first = data["findings"][0]
    assert set(first) >= {"cause", "where", "estimate", "gain_percent"}
    assert first["cause"] == "coulomb_friction" and list(first["estimate"]) == ["torque_nm"]
    assert data["rmse_extended_rad"]["knee"] < data["rmse_nominal_rad"]["knee"]
    assert (report / "diagnosis.json").exists() and (report / "replay.png").stat().st_size > 1000
    text = (report / "diagnosis.md").read_text()
    assert "Candidates tried" in text and data["summary"] in text
    params = load_params(str(ext))
    assert params.effects.coulomb_nm[1] == pytest.approx(1.2, rel=0.25)


def test_a_clean_log_gives_no_discrepancy(capsys, tmp_path):
    result = run_session(SessionConfig(trajectory=TRAJECTORIES["walk"], duration_s=12.0, seed=5, name="clean"), tmp_path)
    code, out, _ = run(capsys, "diagnose", result.folder, "--print-json", "--quiet")
    data = json.loads(out)
    assert code == 0 and data["verdict"] == "no_discrepancy" and data["findings"] == []


def _rewrite(src, dst, edit):
    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    rows = edit(rows)
    with open(dst, "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return dst


def _one_line_refusal(code, out, err):
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    return err


def test_a_log_with_nan_is_refused_with_one_line(capsys, tmp_path, hidden_log):
    def nan(rows):
        col = rows[0].index("hip_rad")
        rows[500][col] = "nan"
        return rows

    err = _one_line_refusal(*run(capsys, "diagnose", _rewrite(hidden_log, tmp_path / "log.csv", nan)))
    assert "hip_rad" in err


def test_a_log_with_a_gap_uses_its_longest_even_stretch(capsys, tmp_path, hidden_log):
    def gap(rows):
        return rows[:40] + rows[60:]  # 0.1 s missing near the start

    code, out, err = run(capsys, "diagnose", _rewrite(hidden_log, tmp_path / "log.csv", gap), "--quiet")
    assert code == 0, err
    assert "note" in out and "gap" in out


def test_a_short_log_or_a_log_in_pieces_is_refused(capsys, tmp_path, hidden_log):
    err = _one_line_refusal(*run(capsys, "diagnose", _rewrite(hidden_log, tmp_path / "a.csv", lambda r: r[:800])))
    assert "lasts" in err

    def pieces(rows):  # gaps every 4 s: no even stretch long enough
        return [rows[0]] + [r for i, r in enumerate(rows[1:]) if i % 800 > 5]

    err = _one_line_refusal(*run(capsys, "diagnose", _rewrite(hidden_log, tmp_path / "b.csv", pieces)))
    assert "not uniform" in err


def test_a_log_without_excitation_is_refused(capsys, tmp_path):
    still = TRAJECTORIES["sine"].model_copy(update={"hip_amplitude_rad": 0.0, "knee_amplitude_rad": 0.0})
    result = run_session(SessionConfig(trajectory=still, duration_s=12.0, seed=1, name="still"), tmp_path)
    err = _one_line_refusal(*run(capsys, "diagnose", result.folder))
    assert "too little excitation" in err


# ------------------------------------------------------------------ the [effects] section
def test_the_effects_section_is_what_the_plant_builds_from_effects(params):
    from controller.analysis.diagnosis.extend import extended_params, params_to_toml
    from controller.model.params import params_from_toml
    from controller.sim.effects import parse_effects
    from controller.sim.plant import PlantModel

    effects = parse_effects(["hysteresis:knee_flexor=12", "muscle_weakness:hip_flexor=0.8", "coulomb_friction:hip=0.7",
                             "passive_stiffness:knee=1.5", "sensor_offset:knee=0.02", "extra_mass:shank=0.4",
                             "pneumatic_lag:bi_flexor=0.09", "pneumatic_delay=0.02", "viscous_friction:hip=1.1",
                             "supply_limit=0.4"])
    ext = extended_params(params, effects)
    assert params_from_toml(params_to_toml(ext)) == ext  # the file round-trips
    a, b = PlantModel.build(ext), PlantModel.build(params, effects)
    for field in ("time_constant_s", "dead_time_s", "hysteresis_n", "force_factor", "supply_mpa", "damping_nms_per_rad",
                  "coulomb_nm", "stiffness_nm_per_rad", "sensor_offset_rad", "dynamics"):
        assert getattr(a, field) == getattr(b, field), field


def test_the_effects_section_is_validated(params):
    data = params.model_dump(mode="json")
    data["effects"]["force_factor"] = [1, 1, 0, 1, 1, 1]
    with pytest.raises(ParameterError, match="effects.force_factor"):
        params_from_dict(data)
    data = params.model_dump(mode="json")
    data["effects"]["sensor_offset_rad"] = [0.9, 0.0]
    with pytest.raises(ParameterError, match="effects.sensor_offset_rad"):
        params_from_dict(data)


def test_the_controllers_model_compensates_the_effects_section(params):
    """With friction, stiffness, weakness and hysteresis in the model, the paper controller asks
    for the torque and forces that overcome them."""
    from controller.analysis.diagnosis.extend import extended_params
    from controller.control.controllers import make_controller
    from controller.interface.device import Measurement
    from controller.model.orthosis import OrthosisModel
    from controller.sim.effects import parse_effects

    traj = TRAJECTORIES["sine"].build()
    ref = traj.sample(0.3)
    meas = Measurement(0.3, ref.hip_rad, ref.knee_rad)
    plain = make_controller("paper", OrthosisModel.from_params(params), traj).compute(ref, meas)
    weak = extended_params(params, parse_effects(["muscle_weakness=0.5"]))
    out = make_controller("paper", OrthosisModel.from_params(weak), traj).compute(ref, meas)
    # the same forces delivered by muscles at half strength need more pressure on every muscle
    assert out.force_n == pytest.approx(plain.force_n)
    assert all(pw > pp for pw, pp in zip(out.pressure_mpa, plain.pressure_mpa))
    stiff = extended_params(params, parse_effects(["passive_stiffness:knee=2"]))
    m = OrthosisModel.from_params(stiff)
    c = make_controller("paper", m, traj)
    _, _, n1, n2 = c._feedforward_torque(ref)
    _, _, p1, p2 = make_controller("paper", OrthosisModel.from_params(params), traj)._feedforward_torque(ref)
    assert n2 - p2 == pytest.approx(2.0 * ref.knee_rad)
