"""The airgait command line: the engineer's commands, and one clear line for every bad input."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from controller.runtime.logs import LOG_COLUMNS, read_log
from tests.cli_helpers import run


def test_model_quick_look_prints_torques_and_muscles(capsys):
    code, out, err = run(capsys, "model", "--q", "1.5707963267948966", "0")
    assert code == 0 and err == ""
    for name in ("hip_flexor", "bi_extensor", "torque", "ankle"):
        assert name in out


def test_model_json_matches_the_model(capsys, params):
    from controller.model.dynamics import LegDynamics

    code, out, _ = run(capsys, "model", "--q", "1.2", "0.7", "--qd", "0.5", "-1", "--qdd", "2", "3", "--json",
                       "--force", "100")
    data = json.loads(out)
    assert data["torque"]["tau_hip_nm"] == pytest.approx(LegDynamics.from_params(params).inverse(1.2, 0.7, 0.5, -1, 2, 3)[0])
    assert [m["name"] for m in data["muscles"]][0] == "hip_flexor"
    assert all(m["force_n"] == 100 for m in data["muscles"])


def test_model_clinical_angles_convert(capsys):
    _, out, _ = run(capsys, "model", "--q", "0.3", "0.5", "--clinical", "--json")
    assert json.loads(out)["posture"]["hip_rad"] == pytest.approx(math.pi / 2 - 0.3)


def test_params_copy_edit_and_check(capsys, tmp_path):
    target = tmp_path / "mine.toml"
    assert run(capsys, "params", "--out", str(target))[0] == 0
    text = target.read_text().replace("thigh_mass_kg = 1.34", "thigh_mass_kg = -1.34")
    target.write_text(text)
    code, out, err = run(capsys, "params", "--check", str(target))
    assert code == 2 and "links.thigh_mass_kg" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "model", "--q", "1.57", "0", "--params", str(target))
    assert code == 2 and "thigh_mass_kg" in err


def _simulate(capsys, out_dir, *extra):
    return run(capsys, "simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "3",
               "--out", str(out_dir), *extra)


def test_simulate_writes_the_log_layout_and_prints_metrics(capsys, tmp_path):
    code, out, err = _simulate(capsys, tmp_path, "--name", "s1")
    assert code == 0, err
    for word in ("RMSE", "delay", "ankle", "saturated"):
        assert word in out
    folder = tmp_path / "s1"
    with open(folder / "log.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0].keys()) == [*LOG_COLUMNS, "phase"]  # the phase: an optional column
    assert len(rows) == 3 * 200 + 1
    assert "tau_ref_hip_nm" in rows[0] and "tau_ref_knee_nm" in rows[0]
    meta = json.loads((folder / "meta.json").read_text())
    assert meta["ended"] == "completed" and meta["device"]["kind"] == "simulator"
    assert meta["trajectory"]["kind"] == "sine" and meta["trajectory"]["frequency_hz"] == 0.5
    assert meta["model"]["hash"] and meta["software"]["version"]


def test_simulate_is_deterministic_for_a_seed(capsys, tmp_path):
    _simulate(capsys, tmp_path, "--name", "a", "--seed", "4")
    _simulate(capsys, tmp_path, "--name", "b", "--seed", "4")
    _simulate(capsys, tmp_path, "--name", "c", "--seed", "5")
    a, b, c = ((tmp_path / n / "log.csv").read_bytes() for n in "abc")
    assert a == b and a != c


@pytest.mark.parametrize("rate", ["500", "1000"])
def test_simulate_runs_at_higher_rates(capsys, tmp_path, rate):
    code, _, err = _simulate(capsys, tmp_path, "--name", "r", "--rate", rate)
    assert code == 0, err
    log = read_log(tmp_path / "r")
    assert len(log) == 3 * int(rate) + 1
    assert np.allclose(np.diff(log.time_s), 1 / float(rate), atol=1e-6)


def test_simulate_with_effects_and_controllers(capsys, tmp_path):
    for ctrl in ("paper", "allocation", "feedback"):
        code, _, err = _simulate(capsys, tmp_path, "--controller", ctrl, "--lag-compensation",
                                 "--effects", "extra_mass:shank=0.3", "hysteresis=5", "--name", ctrl)
        assert code == 0, err
        meta = json.loads((tmp_path / ctrl / "meta.json").read_text())
        assert meta["controller"]["name"] == f"{ctrl}+lag"
        assert meta["device"]["effects"] == ["extra_mass:shank=0.3", "hysteresis=5"]


def test_recorded_walk_runs_from_the_shipped_file_and_a_users_file(capsys, tmp_path):
    code, _, err = run(capsys, "simulate", "--trajectory", "recorded", "--period", "2", "--duration", "2",
                       "--out", str(tmp_path), "--name", "w")
    assert code == 0, err
    t = np.arange(0, 3.3, 0.01)
    user = tmp_path / "walk.csv"
    user.write_text("time_s,hip_flexion_deg,knee_flexion_deg,comment\n" + "".join(
        f"{x:.3f},{10 + 20 * math.sin(2 * math.pi * x / 1.1):.4f},{30 - 25 * math.cos(2 * math.pi * x / 1.1):.4f},a\n"
        for x in t))
    code, _, err = run(capsys, "simulate", "--trajectory", "recorded", "--file", str(user), "--duration", "2",
                       "--out", str(tmp_path), "--name", "u")
    assert code == 0, err
    assert json.loads((tmp_path / "u" / "meta.json").read_text())["trajectory"]["detected_period_s"] == \
        pytest.approx(1.1, rel=0.01)


def _bad_recording(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    "argv_factory, needle",
    [
        (lambda p: ["--trajectory", "sine", "--frequency", "-1"], "positive"),
        (lambda p: ["--trajectory", "sine", "--frequency", "0.5", "--hip-amplitude", "0.9"], "range-of-motion"),
        (lambda p: ["--trajectory", "square", "--frequency", "0.5", "--knee-mean", "-0.2"], "knee"),
        (lambda p: ["--trajectory", "recorded", "--file", _bad_recording(
            p, "nan.csv", "time_s,hip_flexion_deg,knee_flexion_deg\n" + "".join(
                f"{i * 0.01:.2f},{'nan' if i == 50 else f'{math.sin(i * 0.05):.3f}'},{math.cos(i * 0.05):.3f}\n"
                for i in range(400)))], "NaN"),
        (lambda p: ["--trajectory", "recorded", "--file", _bad_recording(
            p, "short.csv", "time_s,hip_flexion_deg,knee_flexion_deg\n" + "".join(
                f"{i * 0.01:.2f},{20 * math.sin(i * 0.01 * 2 * math.pi / 1.1):.3f},{30:.3f}\n" for i in range(50)))],
         "short"),
        (lambda p: ["--trajectory", "recorded", "--file", _bad_recording(p, "cols.csv", "a,b,c\n1,2,3\n4,5,6\n")],
         "column"),
        (lambda p: ["--effects", "extra_mass:hip=1"], "extra_mass"),
        (lambda p: ["--effects", "muscle_weakness:knee_extensor=-1"], "muscle_weakness"),
        (lambda p: ["--controller", "pid"], "controller"),
        (lambda p: ["--base-force", "abc"], "number"),
        (lambda p: ["--params", str(p / "missing.toml")], "missing.toml"),
    ],
)
def test_bad_inputs_get_one_line_naming_the_problem_and_status_2(capsys, tmp_path, argv_factory, needle):
    argv = argv_factory(tmp_path)
    if "--frequency" not in argv and "--trajectory" not in argv:
        argv = ["--trajectory", "sine", "--frequency", "0.5", *argv]
    code, out, err = run(capsys, "simulate", "--duration", "2", "--out", str(tmp_path / "o"), *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert needle.lower() in lines[0].lower()
    assert "Traceback" not in err


def test_a_session_name_in_use_is_refused_and_the_old_log_kept(capsys, tmp_path):
    assert _simulate(capsys, tmp_path, "--name", "same")[0] == 0
    before = (tmp_path / "same" / "log.csv").read_bytes()
    code, _, err = _simulate(capsys, tmp_path, "--name", "same", "--seed", "9")
    assert code == 2 and "already holds a log" in err
    assert (tmp_path / "same" / "log.csv").read_bytes() == before


def test_replay_of_a_session_reproduces_it(capsys, tmp_path):
    _simulate(capsys, tmp_path, "--name", "s")
    code, out, err = run(capsys, "replay", str(tmp_path / "s"))
    assert code == 0, err
    line = next(l for l in out.splitlines() if l.startswith("RMSE")).split()
    hip, knee = float(line[line.index("hip") + 1]), float(line[line.index("knee") + 1])
    # Open loop the nominal plant reproduces the logged motion to about the sensor noise (2 mrad).
    assert hip < 0.006 and knee < 0.006
    code, out, _ = run(capsys, "replay", str(tmp_path / "s"), "--effects", "extra_mass:shank=1")
    line = next(l for l in out.splitlines() if l.startswith("RMSE")).split()
    assert float(line[line.index("knee") + 1]) > 0.02  # an unmodelled kilogram shows
    code, _, err = run(capsys, "replay", str(tmp_path / "nothing"))
    assert code == 2 and "cannot read" in err
