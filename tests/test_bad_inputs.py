"""Four classes of bad input found from outside, each with several instances, through the API and
the command line:

1. a JSON boolean (or a string) where a number is expected: refused, never coerced to 0 or 1;
2. very small (subnormal) or very large numbers that pass the field bounds: refused with a 422
   naming the field, or handled, never a 5xx (fuzzed over every numeric field of the preview);
3. ``airgait validate`` with parameters that refuse every session: a run with nothing to draw
   says so (exit 1, the reasons in validation.md), no traceback from the figures;
4. a created session's ``log.csv`` and ``meta.json`` before it has written them: answered (the
   log's header alone; a meta document that says pending), not a 404.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings, strategies as st

from app.server import create_app
from controller.runtime.logs import LOG_COLUMNS
from tests.cli_helpers import run
from tests.serverproc import EmulatorProcess, ServerProcess, wait_status

TOKEN = "bad-inputs-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
SUBNORMAL = 5e-324
TINY = (5e-324, 1e-310, 2.2250738585072014e-308, 1e-300)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(tmp_path_factory.mktemp("bad-inputs"), token=TOKEN, allowed_hosts=("testserver",), viewer=False)
    with TestClient(app, headers=AUTH, raise_server_exceptions=False) as c:
        yield c


def _field_named(response, field: str) -> None:
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    locs = [".".join(str(p) for p in d["loc"] if p != "body") for d in detail]
    assert any(loc == field or d["msg"].startswith(field) for loc, d in zip(locs, detail)), detail


# ------------------------------------------------------------------ 1. no silent coercion
@pytest.mark.parametrize("body, field", [
    ({"trajectory": {"frequency_hz": True}}, "trajectory.frequency_hz"),
    ({"trajectory": {"hip_amplitude_rad": False}}, "trajectory.hip_amplitude_rad"),
    ({"trajectory": {"kind": "square", "transition_s": True}}, "trajectory.transition_s"),
    ({"trajectory": {"kind": "recorded", "period_s": True}}, "trajectory.period_s"),
    ({"duration_s": True}, "duration_s"),
    ({"base_force_n": False}, "base_force_n"),
    ({"trajectory": {"knee_mean_rad": "0.4"}}, "trajectory.knee_mean_rad"),   # a string is not a number
    ({"lag_compensation": 1}, "lag_compensation"),                             # a number is not a boolean
    ({"lag_compensation": "true"}, "lag_compensation"),
    ({"notes": 5}, "notes"),                                                   # a number is not text
    ({"patient_id": 7}, "patient_id"),
])
def test_a_boolean_or_string_is_not_a_number_in_a_session_or_a_preview(client, body, field):
    for route in ("/api/sessions", "/api/trajectories/preview"):
        _field_named(client.post(route, json=body), field)
    assert client.get("/api/sessions").json()["total"] == 0  # nothing was created


@pytest.mark.parametrize("settings_, field", [
    ({"base_force_n": True}, "settings.base_force_n"),
    ({"hip_rom_rad": [True, 1.6]}, "settings.hip_rom_rad.0"),
    ({"frequency_hz": False}, "settings.frequency_hz"),
    ({"duration_s": "60"}, "settings.duration_s"),
])
def test_a_boolean_is_not_a_number_in_a_patient(client, settings_, field):
    _field_named(client.post("/api/patients", json={"id": "p-bool", "settings": settings_}), field)
    assert client.get("/api/patients/p-bool").status_code == 404
    assert client.post("/api/patients", json={"id": "p-bool-ok"}).status_code in (201, 409)  # 409: made before
    _field_named(client.patch("/api/patients/p-bool-ok", json={"settings": settings_}), field)
    _field_named(client.patch("/api/patients/p-bool-ok", json={"display_name": 12}), "display_name")


def test_integers_stay_numbers(client):
    r = client.post("/api/trajectories/preview", json={"trajectory": {"frequency_hz": 1, "knee_mean_rad": 0},
                                                        "duration_s": 10})
    assert r.status_code == 200, r.text


DEVICE_TOML = (Path(__file__).resolve().parents[1] / "controller" / "data" / "device.toml").read_text()


@pytest.mark.parametrize("line, value, needle", [
    ("command_timeout_s = 0.1", "true", "link.command_timeout_s"),
    ("dac_bits = 16", "true", "regulators.dac_bits"),
    ("measures_pressure = true", "1", "regulators.measures_pressure"),
    ('address = "127.0.0.1:47100"', "47100", "link.address"),
])
def test_the_device_parameter_file_coerces_nothing_either(capsys, tmp_path, line, value, needle):
    assert line in DEVICE_TOML
    key = line.split(" = ")[0]
    path = tmp_path / "device.toml"
    path.write_text(DEVICE_TOML.replace(line, f"{key} = {value}"))
    code, out, err = run(capsys, "emulator", "--device-params", path, "--port", "0", "--duration", "0.1")
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("argv, needle", [
    (("simulate", "--frequency", "true"), "--frequency"),
    (("simulate", "--duration", "False"), "--duration"),
    (("simulate", "--base-force", "yes"), "--base-force"),
    (("model", "--q", "true", "0.4"), "--q"),
])
def test_the_command_line_takes_no_boolean_for_a_number(capsys, tmp_path, argv, needle):
    code, out, err = run(capsys, *argv, *(("--out", tmp_path) if argv[0] == "simulate" else ()))
    assert code == 2 and needle in err and "Traceback" not in err, err


# ------------------------------------------------------- 2. subnormal and extreme numbers
@pytest.mark.parametrize("body, field", [
    ({"trajectory": {"frequency_hz": SUBNORMAL}}, "trajectory.frequency_hz"),
    ({"trajectory": {"frequency_hz": 1e-300}}, "trajectory.frequency_hz"),
    ({"trajectory": {"kind": "square", "frequency_hz": 2.2250738585072014e-308}}, "trajectory.frequency_hz"),
    ({"trajectory": {"kind": "square", "transition_s": 1e-310}}, "trajectory.transition_s"),
    ({"trajectory": {"kind": "recorded", "period_s": SUBNORMAL}}, "trajectory.period_s"),
    ({"trajectory": {"kind": "recorded", "period_s": 1e300}}, "trajectory.period_s"),
])
def test_subnormal_and_extreme_cycle_numbers_are_refused_naming_the_field(client, body, field):
    for route in ("/api/sessions", "/api/trajectories/preview"):
        _field_named(client.post(route, json=body), field)
    settings_ = {k: v for k, v in body["trajectory"].items() if k == "frequency_hz"}
    if settings_:
        _field_named(client.post("/api/patients", json={"id": "p-tiny", "settings": settings_}),
                     "settings.frequency_hz")


@pytest.mark.parametrize("body", [
    {"duration_s": SUBNORMAL},                                   # one sample
    {"base_force_n": SUBNORMAL, "duration_s": 5},
    {"trajectory": {"hip_amplitude_rad": 1e-310, "knee_amplitude_rad": SUBNORMAL}, "duration_s": 5},
    {"trajectory": {"knee_mean_rad": -SUBNORMAL, "knee_amplitude_rad": 0}, "duration_s": 5},
])
def test_tiny_numbers_that_mean_something_are_handled(client, body):
    r = client.post("/api/trajectories/preview", json=body)
    assert r.status_code in (200, 422), r.text
    if r.status_code == 200:
        out = r.json()
        assert all(math.isfinite(v) for v in out["hip_ref_rad"] + out["ankle_x_m"]), out


NUMBERS = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.sampled_from(TINY),
                    st.sampled_from([-x for x in TINY]), st.integers(-10, 10))
FIELDS = ("frequency_hz", "hip_mean_rad", "hip_amplitude_rad", "knee_mean_rad", "knee_amplitude_rad",
          "transition_s", "period_s")
REACHED: list[int] = []


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(kind=st.sampled_from(["sine", "square", "recorded"]),
       values=st.dictionaries(st.sampled_from(FIELDS + ("duration_s", "base_force_n")), NUMBERS, max_size=4))
def test_any_number_in_any_field_is_a_422_or_an_answer_never_a_5xx(client, kind, values):
    traj = {"kind": kind, **{k: v for k, v in values.items() if k in FIELDS}}
    body = {"trajectory": traj, **{k: v for k, v in values.items() if k not in FIELDS}}
    r = client.post("/api/trajectories/preview", json=body)
    assert r.status_code in (200, 422), (body, r.status_code, r.text[:300])
    REACHED.append(r.status_code)


def test_the_fuzzing_reached_both_answers():
    """The property above ran on enough bodies, of both kinds (so it could have failed)."""
    if not REACHED:
        pytest.skip("the fuzz test did not run in this selection")
    assert len(REACHED) >= 100 and REACHED.count(200) >= 5 and REACHED.count(422) >= 20, \
        (len(REACHED), REACHED.count(200))


@pytest.mark.parametrize("argv, needle", [
    (("--frequency", "5e-324"), "frequency"),
    (("--frequency", "1e-300"), "frequency"),
    (("--frequency", "1e300"), "frequency"),
    (("--frequency", "5000"), "frequency"),
    (("--trajectory", "square", "--transition", "1e-310"), "transition"),
    (("--trajectory", "recorded", "--period", "1.7e308"), "period"),
])
def test_the_command_line_refuses_extreme_cycle_numbers_in_one_line(capsys, tmp_path, argv, needle):
    code, out, err = run(capsys, "simulate", *argv, "--duration", "0.5", "--out", tmp_path)
    assert code == 2 and needle in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1, err


# -------------------------------------------- 3. a validation with nothing to run or draw
def _params_file(tmp_path: Path, name: str, **replace: str) -> Path:
    from controller.model.params import default_params_text

    text = default_params_text()
    for key, value in replace.items():
        lines = [line for line in text.splitlines() if line.startswith(f"{key} = ")]
        assert lines, key
        text = text.replace(lines[0], f"{key} = {value}")
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("replace, needle", [
    ({"hip_rom_rad": "[1.45, 1.70]", "knee_rom_rad": "[0.0, 0.1]"}, "range-of-motion"),   # a tiny range
    ({"pressure_max_mpa": "0.04"}, "cannot produce the torque"),                           # a weak supply
])
def test_validate_with_every_session_refused_says_so_and_draws_nothing(capsys, tmp_path, replace, needle):
    params = _params_file(tmp_path, "refusing.toml", **replace)
    out_dir = tmp_path / "v"
    code, out, err = run(capsys, "validate", "--params", params, "--out", out_dir, "--workers", "1")
    assert code == 1, (out, err)
    assert "Traceback" not in err and "every session was refused" in err and needle in err, err
    report = (out_dir / "validation.md").read_text()
    assert "## Refused before the run" in report and needle in report
    assert not (out_dir / "figures").exists() or not any((out_dir / "figures").rglob("*.png"))


def test_validate_with_the_sessions_refused_by_a_stub_draws_nothing_either(capsys, tmp_path, monkeypatch):
    from controller.analysis import validation
    from controller.runtime.session import SessionError

    def refuse(*args, **kwargs):
        raise SessionError("trajectory refused: the hip leaves its range of motion")

    monkeypatch.setattr(validation, "run_session", refuse)
    code, out, err = run(capsys, "validate", "--out", tmp_path / "v", "--workers", "1")
    assert code == 1 and "every session was refused" in err and "Traceback" not in err, err


def test_figures_of_a_partly_refused_validation_are_those_that_ran(tmp_path):
    from controller.analysis.validation import make_figures
    from controller.model.params import default_params

    summary = {"controllers": ["paper", "feedback"], "tests": [{"key": "sine_0.5hz", "title": "sine 0.5 Hz"}],
               "rows": [{"test": "sine_0.5hz", "title": "sine 0.5 Hz", "controller": "paper", "ended": "refused",
                         "reason": "too fast"},
                        {"test": "sine_0.5hz", "title": "sine 0.5 Hz", "controller": "feedback", "ended": "refused",
                         "reason": "too fast"}]}
    make_figures(summary, tmp_path / "figures", default_params())  # nothing ran: nothing drawn, no error
    assert not any(tmp_path.rglob("*.png"))


# ------------------------------------------- 4. a created session's files, before they exist
HEADER = ",".join(LOG_COLUMNS) + ",phase"


def test_a_pending_sessions_log_is_its_header_and_its_meta_says_pending(tmp_path):
    """On a rig the session waits, pending, for the leg to hang still (the emulator's leg starts
    swinging, undamped: seconds): its files answer meanwhile, and after a stop before it moved."""
    with EmulatorProcess("--start", "1.95", "0.5") as emulator, \
            ServerProcess(tmp_path / "sessions", extra_args=("--device", "hardware", "--device-address",
                                                             emulator.address, "--no-viewer")) as server, \
            httpx.Client(base_url=server.base, headers=server.headers, timeout=10.0) as c:
        r = c.post("/api/sessions", json={"device": "hardware", "controller": "feedback", "lag_compensation": True,
                                          "trajectory": {"frequency_hz": 0.5}, "duration_s": 5})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        seen_pending = 0
        for _ in range(3):  # while it waits (a few reads, some maybe before the loop took it)
            s = c.get(f"/api/sessions/{sid}").json()
            log = c.get(f"/api/sessions/{sid}/log.csv")
            meta = c.get(f"/api/sessions/{sid}/meta.json")
            assert log.status_code == 200 and log.text.splitlines()[0] == HEADER, log.text[:200]
            assert meta.status_code == 200, meta.text
            if s["status"] == "pending":
                seen_pending += 1
                assert log.text == HEADER + "\n" and log.headers["x-log-state"] == "pending"
                assert meta.json()["ended"] == "pending" and meta.json()["session_id"] == sid
        assert seen_pending >= 1, "the session never showed pending (the leg rested at once?)"
        c.post("/api/stop")
        final = wait_status(c, sid, ("stopped", "aborted", "completed"), 15.0)
        assert final["status"] == "stopped", final
        log = c.get(f"/api/sessions/{sid}/log.csv")
        assert log.status_code == 200 and log.text.splitlines()[0] == HEADER
        assert c.get(f"/api/sessions/{sid}/meta.json").status_code in (200, 404)
        assert c.get("/api/sessions/no-such-session/log.csv").status_code == 404
