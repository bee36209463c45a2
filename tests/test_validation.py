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
