"""The paper's section 5 on the simulator: the numbers the issue and the paper ask for."""

from __future__ import annotations

import json

import pytest

from controller.analysis.validation import run_validation

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def summary(tmp_path_factory, params):
    out = tmp_path_factory.mktemp("validation")
    result = run_validation(out)
    result["_out"] = out
    return result


def row(summary, test, controller):
    return next(r for r in summary["rows"] if r["test"] == test and r["controller"] == controller)


def worst(r):
    return max(r["rmse_hip_rad"], r["rmse_knee_rad"])


def test_writes_table_json_and_figures_in_the_papers_style(summary):
    out = summary["_out"]
    assert json.loads((out / "validation.json").read_text())["rows"]
    md = (out / "validation.md").read_text()
    assert "| sine 1 Hz |" in md and "Agreement with the paper" in md
    for controller in ("paper", "paper_lag", "allocation", "feedback_lag"):
        for fig in ("sine.png", "square.png", "walk.png", "ankle.png"):
            assert (out / "figures" / controller / fig).stat().st_size > 10_000
    assert (out / "figures" / "rmse_by_controller.png").exists()


def test_paper_controller_tracks_the_slow_sine_within_0_02_rad(summary):
    r = row(summary, "sine_0.1hz", "paper")
    assert r["ended"] == "completed"
    assert r["rmse_hip_rad"] <= 0.02 and r["rmse_knee_rad"] <= 0.02


def test_paper_controller_delay_at_1_hz_is_about_the_regulator_lag(summary, params):
    tau = params.pneumatics.time_constant_s
    r = row(summary, "sine_1hz", "paper")
    # A first-order lag delays a 1 Hz sine by atan(2 pi f tau) / (2 pi f) = 0.048 s for tau = 0.05 s.
    assert 0.7 * tau <= r["delay_hip_s"] <= 1.5 * tau
    assert 0.7 * tau <= r["delay_knee_s"] <= 1.5 * tau


def test_lag_compensation_removes_most_of_the_delay_and_error(summary, params):
    tau = params.pneumatics.time_constant_s
    for ctrl in ("paper", "allocation"):
        plain, comp = row(summary, "sine_1hz", ctrl), row(summary, "sine_1hz", f"{ctrl}+lag")
        assert abs(comp["delay_hip_s"]) < 0.25 * tau and abs(comp["delay_knee_s"]) < 0.25 * tau
        assert worst(comp) < 0.5 * worst(plain)
        walk_plain, walk_comp = row(summary, "walk_2s", ctrl), row(summary, "walk_2s", f"{ctrl}+lag")
        assert worst(walk_comp) < 0.5 * worst(walk_plain)


def test_feedback_beats_the_paper_without_lag_compensation_and_on_an_unmodelled_rig(summary):
    for test in ("sine_0.1hz", "sine_1hz", "walk_2s", "mismatch_0.5hz"):
        assert worst(row(summary, test, "feedback")) < worst(row(summary, test, "paper")), test
    assert worst(row(summary, "mismatch_0.5hz", "feedback+lag")) < worst(row(summary, "mismatch_0.5hz", "paper+lag"))


def test_allocation_runs_a_stiff_co_contraction_that_the_papers_split_cannot(summary):
    assert row(summary, "stiff_mismatch_0.5hz", "paper")["ended"] == "refused"
    stiff = row(summary, "stiff_mismatch_0.5hz", "allocation")
    assert stiff["ended"] == "completed"
    # The stiffer leg resists the unmodelled shank mass and hysteresis better than R = 60 N does.
    assert worst(stiff) < worst(row(summary, "mismatch_0.5hz", "allocation"))


def test_every_nominal_session_completes(summary):
    for r in summary["rows"]:
        if r["test"] != "stiff_mismatch_0.5hz" or not r["controller"].startswith("paper"):
            assert r["ended"] == "completed", (r["test"], r["controller"], r.get("reason"))


def test_verdicts_cover_the_papers_statements(summary):
    statements = " ".join(v["statement"] for v in summary["verdicts"])
    for key in ("1 Hz", "square", "walk", "0.1 Hz"):
        assert key in statements
    assert all(isinstance(v["agrees"], bool) and v["measured"] for v in summary["verdicts"])


def _table(summary):
    """The markdown table of worst joint RMSE [mrad]: {(test title, controller): cell text}."""
    md = (summary["_out"] / "validation.md").read_text()
    lines = md.split("## Worst joint RMSE [mrad] by test and controller")[1].strip().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")][1:]
    cells = {}
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        parts = [c.strip() for c in line.strip("|").split("|")]
        for controller, cell in zip(header, parts[1:]):
            cells[(parts[0], controller)] = cell
    return header, cells


def _mrad(cell):
    return float(cell.strip("*").split()[0])


def test_the_table_shows_each_sessions_worst_rmse_and_meets_the_thresholds(summary, params):
    header, cells = _table(summary)
    assert header == summary["controllers"]
    titles = {t["key"]: t["title"] for t in summary["tests"]}
    assert len(cells) == len(titles) * len(header)
    for r in summary["rows"]:
        cell = cells[(r["title"], r["controller"])]
        if r["ended"] == "refused":
            assert cell == "refused"
        else:  # the row's own numbers, to the table's 0.1 mrad
            assert abs(_mrad(cell) - 1000 * worst(r)) <= 0.05 + 1e-9, (r["test"], r["controller"])
    # The thresholds the tests above use, read from the table itself.
    assert _mrad(cells[(titles["sine_0.1hz"], "paper")]) <= 20.0  # 0.02 rad, the project's requirement
    for ctrl in ("paper", "allocation"):
        for test in ("sine_1hz", "walk_2s"):
            assert _mrad(cells[(titles[test], f"{ctrl}+lag")]) < 0.5 * _mrad(cells[(titles[test], ctrl)])
    for test in ("sine_0.1hz", "sine_1hz", "walk_2s", "mismatch_0.5hz"):
        assert _mrad(cells[(titles[test], "feedback")]) < _mrad(cells[(titles[test], "paper")])
    stiff = titles["stiff_mismatch_0.5hz"]
    assert cells[(stiff, "paper")] == cells[(stiff, "paper+lag")] == "refused"
    assert _mrad(cells[(stiff, "allocation")]) < _mrad(cells[(titles["mismatch_0.5hz"], "allocation")])
    # Nothing tracks better than the potentiometers' noise allows (the metric is on measured angles).
    sigma_mrad = 1000 * params.sensors.potentiometer_noise_rad
    for cell in cells.values():
        if cell != "refused":
            assert _mrad(cell) >= 0.5 * sigma_mrad
    # The 1 Hz verdict: a first-order regulator lag delays the measured sine by about tau.
    verdicts = {v["statement"]: v for v in summary["verdicts"]}
    assert any("1 Hz" in s and v["agrees"] for s, v in verdicts.items())


def test_a_session_that_stands_for_its_dry_run_is_refused_as_the_dry_run_would(tmp_path, params, monkeypatch):
    """A nominal validation session is its own feasibility check 4; where it would be stopped,
    the row says refused with check 4's own message, and no session folder is left."""
    from controller.analysis import validation
    from controller.control import feasibility
    from controller.runtime.session import SessionConfig, SessionError, prepare

    test = validation.Test("tight", "sine 0.5 Hz, tight limits", validation.TrajectorySpec(kind="sine", frequency_hz=0.5),
                           4.0)
    assert validation._session_is_the_dry_run(test)
    # Narrow the safety layer's tolerance so that the nominal run is stopped at the knee's 0 rad limit.
    tight = params.model_copy(update={"safety": params.safety.model_copy(update={"rom_tolerance_rad": 1e-4})})
    monkeypatch.setattr(validation, "_params", lambda _file: tight)
    cfg = SessionConfig(trajectory=test.spec, controller="paper", duration_s=test.duration_s, name="x")
    with pytest.raises(SessionError) as refused:
        prepare(cfg, tight)
    assert "nominal simulator" in str(refused.value)
    row, completed = validation._run_one(test, "paper", False, str(tmp_path), None, 0)
    assert row["ended"] == "refused" and row["reason"] == str(refused.value) and not completed
    assert not (tmp_path / "tight-paper").exists()
    assert feasibility.DRY_RUN_CAP_S >= test.duration_s
