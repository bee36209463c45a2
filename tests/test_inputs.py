"""Issue 7: every bad input gets one clear line, nothing silently wrong (classes 1, 2, 5, 6, 8).

Each test is an instance of a class of failure the issue found; the assertions are on the
exit status, the one line and its content, and on the values computed (never on what the code
happened to print).
"""

from __future__ import annotations

import copy
import csv
import errno
import json
import math
import os
import re

import numpy as np
import pytest

from app.cli import main, readable_numbers
from controller.model.dynamics import LegDynamics
from controller.model.orthosis import OrthosisModel
from controller.model.params import ParameterError, default_params_text, params_from_dict, params_from_toml
from controller.runtime.logs import LOG_COLUMNS, read_log


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(capsys, *argv, needles=()):
    code, out, err = run(capsys, *argv)
    assert code == 2, (code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle.lower() in lines[0].lower(), (needle, lines[0])
    return lines[0]


def sim(out, *extra):
    return ["simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "1", "--out", out, *extra]


# ----------------------------------------------------------------------------- class 1
def test_non_utf8_parameter_files_name_the_file(capsys, tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(default_params_text().replace('name = "AIRGAIT reference orthosis"',
                                                    'name = "orthèse"').encode("latin-1"))
    for path in (binary, latin):
        for argv in (["params", "--check", path], ["model", "--q", "1.5", "0", "--params", path],
                     sim(tmp_path / "o", "--params", path)):
            one_line_error(capsys, *argv, needles=(path.name, "UTF-8"))
    assert not (tmp_path / "o").exists()


def test_output_paths_that_are_folders_files_missing_unwritable_or_too_long(capsys, tmp_path):
    folder = tmp_path / "folder"
    folder.mkdir()
    one_line_error(capsys, "params", "--out", folder, "--force", needles=("folder",))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    one_line_error(capsys, *sim(a_file), needles=("file",))
    one_line_error(capsys, "validate", "--out", a_file, "--no-figures", needles=("file",))
    one_line_error(capsys, "params", "--out", tmp_path / "missing" / "p.toml", needles=("missing", "no such"))
    one_line_error(capsys, *sim(a_file / "below"), needles=("below",))
    one_line_error(capsys, *sim(tmp_path, "--name", "n" * 300), needles=("name", "300 characters"))
    one_line_error(capsys, "params", "--out", tmp_path / ("p" * 300 + ".toml"), needles=("name too long",))
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if not os.access(locked, os.W_OK):  # (root may write anywhere: nothing to test then)
            line = one_line_error(capsys, "params", "--out", locked / "p.toml")
            assert "locked" in line and ("denied" in line.lower() or "permission" in line.lower())
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("flag, value", [("--seed", "-1"), ("--seed", "1.5"), ("--seed", "9" * 300)])
def test_a_bad_seed_is_one_line(capsys, tmp_path, flag, value):
    line = one_line_error(capsys, *sim(tmp_path, flag, value), needles=("seed",))
    assert "9" * 20 not in line  # numbers a person can read


def test_validate_refuses_bad_workers_and_seed(capsys, tmp_path):
    one_line_error(capsys, "validate", "--out", tmp_path, "--workers", "0", needles=("workers",))
    one_line_error(capsys, "validate", "--out", tmp_path, "--seed", "-2", needles=("seed",))


def test_a_full_disk_ends_the_run_badly_and_meta_json_says_why(capsys, tmp_path, monkeypatch):
    from controller.runtime import logs

    def full(self):
        raise OSError(errno.ENOSPC, "No space left on device", str(self.path))

    monkeypatch.setattr(logs.LogWriter, "_write_buffer", full)
    code, out, err = run(capsys, *sim(tmp_path, "--name", "full"))
    assert code == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "No space left" in err and "failed" in err
    meta = json.loads((tmp_path / "full" / "meta.json").read_text())
    assert meta["ended"] == "failed" and "No space left" in meta["reason"]


def test_a_full_disk_for_meta_json_too_is_exit_1_saying_meta_still_says_running(capsys, tmp_path, monkeypatch):
    from controller.runtime import logs, session

    real = logs.write_meta
    calls = []

    def meta_once(path, meta):
        calls.append(path)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, meta)

    monkeypatch.setattr(session, "write_meta", meta_once)
    code, _, err = run(capsys, *sim(tmp_path, "--name", "m"))
    assert code == 1 and len(err.strip().splitlines()) == 1
    assert "still says running" in err and "completed" in err


def _log(capsys, tmp_path, name="s", *extra):
    code, _, err = run(capsys, *sim(tmp_path, "--name", name, *extra))
    assert code == 0, err
    return tmp_path / name


def _rewrite(src, dst, edit):
    rows = list(csv.reader(open(src / "log.csv", newline="")))
    rows = edit(rows)
    dst.mkdir()
    with open(dst / "log.csv", "w", newline="") as handle:
        csv.writer(handle).writerows(rows)
    return dst


def test_replay_of_one_row_gapped_binary_or_odd_logs_is_one_line(capsys, tmp_path):
    s = _log(capsys, tmp_path)
    one = _rewrite(s, tmp_path / "one", lambda r: r[:2])
    one_line_error(capsys, "replay", one, needles=("1 row", "at least 2"))
    gap = _rewrite(s, tmp_path / "gap", lambda r: r[:60] + r[80:])
    line = one_line_error(capsys, "replay", gap, needles=("control period",))
    assert "0.29 s to 0.395 s" in line  # the gap named in the log's own time
    binary = tmp_path / "binary"
    binary.mkdir()
    (binary / "log.csv").write_bytes(b"\xff\xfe" + bytes(range(256)))
    one_line_error(capsys, "replay", binary, needles=("UTF-8",))
    meta = tmp_path / "meta"
    meta.mkdir()
    (meta / "log.csv").write_bytes((s / "log.csv").read_bytes())
    for content in (b"\x89PNG\r\n\x1a\n\x00\x00", b"[1, 2]", b"{\"model\": {\"parameters\": {\"x\": 1}}}"):
        (meta / "meta.json").write_bytes(content)
        one_line_error(capsys, "replay", meta, needles=("meta.json",))


def test_validation_verdicts_of_refused_sessions_do_not_crash_and_do_not_agree(params):
    from controller.analysis.validation import paper_verdicts

    refused = [{"test": t, "title": t, "controller": "paper", "ended": "refused", "reason": "too fast"}
               for t in ("sine_1hz", "square_0.5hz", "walk_2s", "sine_0.1hz")]
    verdicts = paper_verdicts(refused, params)
    assert len(verdicts) == 5 and not any(v["agrees"] for v in verdicts)
    assert all("refused" in v["measured"] for v in verdicts)
    nan_row = {"test": "sine_0.1hz", "controller": "paper", "ended": "completed",
               "rmse_hip_rad": math.nan, "rmse_knee_rad": 0.001}
    (v,) = paper_verdicts([nan_row], params)
    assert v["agrees"] is False  # nan <= 0.02 is False, but max(nan, x) is x: must not pass
    good = dict(nan_row, rmse_hip_rad=0.005)
    assert paper_verdicts([good], params)[0]["agrees"] is True
    bad = dict(nan_row, rmse_hip_rad=0.05)
    assert paper_verdicts([bad], params)[0]["agrees"] is False


def test_every_validation_session_refused_is_a_table_not_a_traceback(capsys, tmp_path, monkeypatch):
    from controller.analysis import validation
    from controller.runtime.session import SessionError

    def refuse(*args, **kwargs):
        raise SessionError("trajectory refused: the hip leaves its range of motion")

    monkeypatch.setattr(validation, "run_session", refuse)
    code, out, err = run(capsys, "validate", "--out", tmp_path / "v", "--workers", "1", "--no-figures")
    assert code == 1 and "every session was refused" in err and len(err.strip().splitlines()) == 1, err
    assert "DIFFERS" in out and "agrees " not in out and "refused" in out


def test_output_into_a_closed_pipe_is_quiet(tmp_path):
    import subprocess
    import sys

    done = subprocess.run(f"{sys.executable} -m app.cli params | head -c 10 >/dev/null",
                          shell=True, capture_output=True, text=True, timeout=60)
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr


def test_readable_numbers_shortens_long_numbers_not_paths():
    assert readable_numbers("got " + "9" * 300) == "got 1e+300"
    assert readable_numbers("value 0.30000000000000004 rad") == "value 0.3 rad"
    assert readable_numbers("/tmp/20261215123456789012/x 12") == "/tmp/20261215123456789012/x 12"


# ----------------------------------------------------------------------------- class 2
def _edited(**changes) -> dict:
    import tomllib

    data = tomllib.loads(default_params_text())
    for dotted, value in changes.items():
        node = data
        *path, last = dotted.split(".")
        for key in path:
            node = node[int(key)] if key.isdigit() else node[key]
        node[int(last) if last.isdigit() else last] = value
    return data


@pytest.mark.parametrize("changes, needles", [
    ({"links.thigh_mass_kg": True}, ("links.thigh_mass_kg", "boolean")),
    ({"links.thigh_mass_kg": "1.34"}, ("links.thigh_mass_kg", "string")),
    ({"joints.hip_rom_rad": [1.0, True]}, ("hip_rom_rad",)),
    ({"schema_version": True}, ("schema_version",)),
    ({"pam.coefficients": [0.0] * 9}, ("pam", "positive")),
    ({"pam.coefficients": [7.0, -2384.0, 1135.0, 467.0, 12480.0, -8682.0, -4160.0, -13290.0, 15960.0]},
     ("pam", "-1068 N")),
    # Positive at the top, but falling with pressure there (the inverse would have no branch).
    ({"pam.coefficients": [2000.0, -1000.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]}, ("pam", "does not rise")),
    ({"pam.coefficients": [0.0, 1e12, 0, 0, 0, 0, 0, 0, 0]}, ("pam", "more than any PAM")),
    ({"sensors.potentiometer_noise_rad": 1e10}, ("potentiometer_noise_rad", "1e+10")),
    ({"links.gravity_mps2": 1e308}, ("gravity_mps2",)),
    ({"links.thigh_inertia_kgm2": 52.0}, ("thigh_inertia_kgm2", "implausible")),
    ({"links.shank_mass_kg": 970.0}, ("shank_mass_kg",)),
    ({"pneumatics.time_constant_s": 50.0}, ("time_constant_s",)),
])
def test_nonsense_parameters_are_refused_saying_what_is_implausible(changes, needles):
    with pytest.raises(ParameterError) as info:
        params_from_dict(_edited(**changes), "mine.toml")
    message = str(info.value)
    for needle in needles:
        assert needle in message, message


def test_a_muscle_of_zero_length_or_through_its_joint_is_refused_before_any_command(capsys, tmp_path):
    # knee_flexor from the knee centre to the knee centre: zero length at every posture.
    data = _edited(**{"muscles.2.origin.point_m": [0.40, 0.0], "muscles.2.insertion.point_m": [0.0, 0.0]})
    with pytest.raises(ParameterError, match=r"muscles\.2: knee_flexor runs 0\.0 mm"):
        params_from_dict(data)
    # hip_flexor inserted at the hip centre: a constant length and no moment arm anywhere.
    data = _edited(**{"muscles.0.insertion.point_m": [0.0, 0.0]})
    with pytest.raises(ParameterError, match=r"muscles\.0: hip_flexor has a hip moment arm of at most 0\.00 mm"):
        params_from_dict(data)
    path = tmp_path / "zero.toml"
    path.write_text(default_params_text().replace(
        'origin = { segment = "thigh", point_m = [0.10, -0.05] }\ninsertion = { segment = "shank", point_m = [0.06, -0.045] }',
        'origin = { segment = "thigh", point_m = [0.40, 0.0] }\ninsertion = { segment = "shank", point_m = [0.0, 0.0] }'))
    for argv in (["params", "--check", path], ["model", "--q", "1.5", "0.2", "--params", path],
                 sim(tmp_path / "o", "--params", path)):
        one_line_error(capsys, *argv, needles=("knee_flexor",))


def test_integers_are_numbers_and_the_default_file_passes():
    data = _edited(**{"links.thigh_mass_kg": 2})
    assert params_from_dict(data).links.thigh_mass_kg == 2.0
    assert params_from_toml(default_params_text()).pam.coefficients[1] == 2384.0


# ----------------------------------------------------------------------------- class 5
def test_replay_uses_the_parameters_and_effects_the_log_ran_with(capsys, tmp_path):
    heavy_file = tmp_path / "heavy.toml"
    heavy_file.write_text(default_params_text().replace("shank_mass_kg = 0.97", "shank_mass_kg = 2.5"))
    s = _log(capsys, tmp_path, "heavy", "--params", heavy_file, "--effects", "extra_mass:shank=0.5")
    code, out, err = run(capsys, "replay", s)
    assert code == 0, err
    assert "recorded in" in out and "extra_mass:shank=0.5" in out
    rmse = [float(x) for x in re.findall(r"(?:hip|knee) ([0-9.]+) rad", out.splitlines()[-1])]
    # The plant it ran on reproduces it to about the sensor noise (2 mrad): well under 10 mrad.
    assert max(rmse) < 0.01
    # Another parameter file disagrees with the record: refused unless asked for.
    one_line_error(capsys, "replay", s, "--params", tmp_path / "none.toml", needles=("none.toml",))
    other = tmp_path / "light.toml"
    other.write_text(default_params_text())
    one_line_error(capsys, "replay", s, "--params", other, needles=("other parameters", "--use-params"))
    code, out, _ = run(capsys, "replay", s, "--params", other, "--use-params")
    assert code == 0 and "light.toml (given)" in out
    light = [float(x) for x in re.findall(r"(?:hip|knee) ([0-9.]+) rad", out.splitlines()[-1])]
    assert max(light) > 2 * max(rmse)  # the wrong shank shows
    one_line_error(capsys, "replay", s, "--effects", "extra_mass:shank=1", needles=("both set",))


def test_replay_without_meta_says_it_uses_the_defaults(capsys, tmp_path):
    s = _log(capsys, tmp_path)
    (s / "meta.json").unlink()
    code, out, _ = run(capsys, "replay", s)
    assert code == 0 and "built-in defaults (the log has no meta.json)" in out


@pytest.mark.parametrize("extra, needle", [
    (["--trajectory", "recorded", "--frequency", "2"], "--frequency"),
    (["--trajectory", "recorded", "--hip-mean", "1.5"], "--hip-mean"),
    (["--trajectory", "recorded", "--transition", "0.2"], "--transition"),
    (["--trajectory", "sine", "--file", "walk.csv"], "--file"),
    (["--trajectory", "sine", "--period", "2"], "--period"),
    (["--trajectory", "sine", "--transition", "0.2"], "--transition"),
    (["--trajectory", "square", "--period", "2"], "--period"),
])
def test_flags_meaningless_for_the_trajectory_are_refused(capsys, tmp_path, extra, needle):
    argv = ["simulate", "--duration", "1", "--out", tmp_path, *extra]
    one_line_error(capsys, *argv, needles=(needle,))
    assert not any(tmp_path.iterdir())


def test_repeated_effects_flags_all_count_and_a_repeated_cause_is_refused(capsys, tmp_path):
    _log(capsys, tmp_path, "e", "--effects", "extra_mass:shank=0.3", "--effects", "hysteresis=5")
    meta = json.loads((tmp_path / "e" / "meta.json").read_text())
    assert meta["effects"] == ["extra_mass:shank=0.3", "hysteresis=5"]
    one_line_error(capsys, *sim(tmp_path, "--effects", "extra_mass:shank=0.3", "--effects", "extra_mass:shank=0.2"),
                   needles=("both set",))
    one_line_error(capsys, *sim(tmp_path, "--effects", "hysteresis=10", "hysteresis:hip_flexor=5"),
                   needles=("both set", "hip_flexor"))


def test_params_flags_that_do_not_go_together(capsys, tmp_path):
    one_line_error(capsys, "params", "--force", needles=("--force",))
    one_line_error(capsys, "params", "--check", tmp_path / "a.toml", "--params", tmp_path / "b.toml",
                   needles=("--check",))


# ----------------------------------------------------------------------------- class 6
def _walk(tmp_path, name, scale, unit):
    t = np.arange(0, 3.3, 0.01)
    hip = scale * (10 + 20 * np.sin(2 * np.pi * t / 1.1))
    knee = scale * (30 - 25 * np.cos(2 * np.pi * t / 1.1))
    path = tmp_path / name
    path.write_text(f"time_s,hip_flexion_{unit},knee_flexion_{unit}\n" +
                    "".join(f"{a:.3f},{b:.6f},{c:.6f}\n" for a, b, c in zip(t, hip, knee)))
    return path


def test_radians_under_degree_headers_and_degrees_under_radian_headers_are_refused(capsys, tmp_path):
    rad_as_deg = _walk(tmp_path, "r.csv", math.pi / 180, "deg")
    line = one_line_error(capsys, "simulate", "--trajectory", "recorded", "--file", rad_as_deg, "--duration", "1",
                          "--out", tmp_path / "o", needles=("hip_flexion_deg", "radians"))
    assert "deg" in line
    deg_as_rad = _walk(tmp_path, "d.csv", 1.0, "rad")
    one_line_error(capsys, "simulate", "--trajectory", "recorded", "--file", deg_as_rad, "--duration", "1",
                   "--out", tmp_path / "o", needles=("hip_flexion_rad", "degrees"))
    good = _walk(tmp_path, "g.csv", 1.0, "deg")
    code, _, err = run(capsys, "simulate", "--trajectory", "recorded", "--file", good, "--duration", "1",
                       "--out", tmp_path / "o", "--name", "g")
    assert code == 0, err


def test_model_refuses_degrees_typed_as_radians_and_says_so(capsys):
    line = one_line_error(capsys, "model", "--q", "30", "20", "--clinical", needles=("hip flexion", "end stops"))
    assert "30 deg is 0.5236 rad" in line
    one_line_error(capsys, "model", "--q", "1.5", "20", needles=("knee",))


@pytest.mark.parametrize("argv, needle", [
    (["--qd", "1e200", "0"], "--qd"), (["--qdd", "0", "-1e300"], "--qdd"), (["--force", "1e300"], "--force"),
])
def test_model_motion_beyond_any_joint_is_refused(capsys, argv, needle):
    line = one_line_error(capsys, "model", "--q", "1.5", "0.3", "--json", *argv, needles=(needle,))
    assert len(line) < 200


def test_model_json_is_strict_json_and_its_values_are_the_models(capsys, params):
    code, out, err = run(capsys, "model", "--q", "1.2", "0.7", "--qd", "25", "-1", "--qdd", "2", "3", "--json")
    assert code == 0 and "warning" in err and "--qd" in err
    data = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in JSON"))
    tau = LegDynamics.from_params(params).inverse(1.2, 0.7, 25, -1, 2, 3)
    assert data["torque"]["tau_hip_nm"] == pytest.approx(tau[0], rel=1e-12)
    assert data["torque"]["tau_knee_nm"] == pytest.approx(tau[1], rel=1e-12)
    look = OrthosisModel.from_params(params).quick_look(1.2, 0.7, 25, -1, 2, 3)
    geo = OrthosisModel.from_params(params).geometry.at(1.2, 0.7)
    for i, m in enumerate(data["muscles"]):
        assert m["length_m"] == pytest.approx(geo.length_m[i], rel=1e-12)
        assert m["moment_arm_knee_m"] == pytest.approx(geo.moment_arm_knee_m[i], rel=1e-12, abs=1e-15)
        assert m["pressure_mpa"] == pytest.approx(look["muscles"][i]["pressure_mpa"], rel=1e-12)
    # Clinical: hip flexion 0.3 rad is th1 = pi/2 - 0.3, and the velocity sign flips.
    code, out, _ = run(capsys, "model", "--q", "0.3", "0.5", "--qd", "1", "0", "--clinical", "--json")
    data = json.loads(out)
    tau = LegDynamics.from_params(params).inverse(math.pi / 2 - 0.3, 0.5, -1, 0, 0, 0)
    assert data["torque"]["tau_hip_nm"] == pytest.approx(tau[0], rel=1e-12)


def test_logged_pressures_outside_the_regulators_range_are_not_replayed(capsys, tmp_path):
    s = _log(capsys, tmp_path)
    col = LOG_COLUMNS.index("p_cmd_knee_flexor_mpa")

    def negative(rows):
        rows[31][col] = "-3"
        return rows

    neg = _rewrite(s, tmp_path / "neg", negative)
    one_line_error(capsys, "replay", neg, needles=("p_cmd_knee_flexor_mpa", "-3 MPa", "line 32"))
    hip = LOG_COLUMNS.index("hip_rad")

    def degrees(rows):
        for r in rows[1:]:
            r[hip] = str(math.degrees(float(r[hip])))
        return rows

    deg = _rewrite(s, tmp_path / "deg", degrees)
    one_line_error(capsys, "replay", deg, needles=("hip_rad", "end stops"))


# ----------------------------------------------------------------------------- class 8
def test_metrics_say_the_window_they_cover_and_no_nan(capsys, tmp_path):
    code, out, _ = run(capsys, "simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "0.03",
                       "--out", tmp_path, "--name", "short")
    assert code == 0
    assert "(after 1 s)" not in out and "over 0..0.03 s" in out
    code, out, _ = run(capsys, "simulate", "--trajectory", "sine", "--hip-amplitude", "0", "--knee-amplitude", "0",
                       "--duration", "2", "--out", tmp_path, "--name", "still")
    assert code == 0 and "nan" not in out.lower() and "delay     n/a" in out
    code, out, _ = run(capsys, *sim(tmp_path, "--name", "long", "--duration", "3"))
    assert "over 1..3 s" in out


def test_refusals_carry_readable_numbers(capsys, tmp_path):
    for argv in (sim(tmp_path, "--base-force", "9" * 300), sim(tmp_path, "--hip-mean", "1" + "0" * 300),
                 ["model", "--q", "1" + "0" * 300, "0"]):
        code, _, err = run(capsys, *argv)
        assert code == 2 and not re.search(r"\d{20}", err), err


# ------------------------------------------------------------------ the boundary itself
def test_the_boundary_wraps_command_modules_and_lets_bugs_through(capsys, monkeypatch, tmp_path):
    import sys
    import types

    import app.cli as cli

    module = types.ModuleType("fake_cli")

    def register(sub, with_params):
        p = with_params(sub.add_parser("fake"))
        p.add_argument("what")
        p.set_defaults(func=handler)

    def handler(args):
        if args.what == "oserror":
            open(tmp_path / "no" / "such" / "file")
        if args.what == "own":
            raise module.FakeError("the fake input is wrong")
        if args.what == "ended":
            raise cli.RunEndedBadly("the run stopped: pump lost")
        if args.what == "interrupt":
            raise KeyboardInterrupt
        if args.what == "bug":
            raise ValueError("a bug")
        print(json.dumps({"ok": True}))
        return 0

    module.FakeError = type("FakeError", (Exception,), {})
    module.register = register
    module.EXPECTED_ERRORS = ("fake_cli:FakeError",)
    monkeypatch.setitem(sys.modules, "fake_cli", module)
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("fake_cli",))
    monkeypatch.setattr(cli, "EXPECTED_ERRORS", list(cli.EXPECTED_ERRORS))
    one_line_error(capsys, "fake", "oserror", needles=("no/such/file", "no such file"))
    one_line_error(capsys, "fake", "own", needles=("fake input is wrong",))
    one_line_error(capsys, "fake", "interrupt", needles=("interrupted",))
    code, _, err = run(capsys, "fake", "ended")
    assert code == 1 and err.strip() == "airgait fake: the run stopped: pump lost"
    assert run(capsys, "fake", "fine")[0] == 0
    with pytest.raises(ValueError, match="a bug"):
        main(["fake", "bug"])


def test_help_stays_fast_and_imports_nothing_heavy():
    import subprocess
    import sys

    probe = ("import sys, app.cli as c\n"
             "try:\n    c.main(['--help'])\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in ('numpy', 'scipy', 'pydantic', 'matplotlib') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip().splitlines()[-1] == "[]", done.stdout + done.stderr


def test_a_refused_recorded_walk_is_explained_in_the_files_degrees_and_clock(capsys, tmp_path):
    t = np.arange(0, 3.3, 0.01)
    path = tmp_path / "big.csv"
    path.write_text("time_s,hip_flexion_deg,knee_flexion_deg\n" + "".join(
        f"{x:.2f},{20 + 40 * math.sin(2 * math.pi * x / 1.1):.3f},{30 - 25 * math.cos(2 * math.pi * x / 1.1):.3f}\n"
        for x in t))
    line = one_line_error(capsys, "simulate", "--trajectory", "recorded", "--file", path, "--duration", "2",
                          "--out", tmp_path / "o", needles=("big.csv",))
    # The file's hip flexion peaks at 20 + 40 = 60 deg a quarter cycle (0.275 s) in.
    found = re.search(r"hip flexion ([0-9.]+) deg at ([0-9.]+) s of big.csv", line)
    assert found, line
    assert abs(float(found.group(1)) - 60.0) < 1.0 and abs(float(found.group(2)) - 0.275) < 0.02


def test_sine_angles_typed_in_degrees_are_refused_saying_so(capsys, tmp_path):
    line = one_line_error(capsys, *sim(tmp_path, "--hip-mean", "90"), needles=("--hip-mean", "radians"))
    assert "90 deg is 1.571 rad" in line
    one_line_error(capsys, *sim(tmp_path, "--knee-amplitude", "40"), needles=("--knee-amplitude",))
    one_line_error(capsys, "replay", tmp_path, "--use-params", needles=("--use-params", "--params"))


@pytest.mark.parametrize("changes, needle", [
    ({"joints.knee_end_stops_rad": [-0.05, 130.0], "joints.knee_rom_rad": [0.0, 125.0]}, "knee_end_stops_rad"),
    ({"links.thigh_mass_kg": 1e-9}, "links.thigh_mass_kg"),
    ({"links.shank_length_m": 0.001, "links.shank_com_m": 0.0005}, "links.shank_length_m"),
    ({"pneumatics.time_constant_s": 1e-9}, "time_constant_s"),
])
def test_more_parameters_that_validated_but_cannot_be_an_orthosis(changes, needle):
    with pytest.raises(ParameterError, match=re.escape(needle)):
        params_from_dict(_edited(**changes))


@pytest.mark.parametrize("value", [2.225073858507e-311, 1e-300, 0.001])
def test_a_microscopic_rest_length_is_refused_not_compiled(value):
    # Found by the property test: a subnormal rest length made the compiled geometry kernel
    # hold 1/rest = inf as a literal (a NameError).
    with pytest.raises(ParameterError, match=r"muscles\.3\.rest_length_m"):
        params_from_dict(_edited(**{"muscles.3.rest_length_m": value}))
