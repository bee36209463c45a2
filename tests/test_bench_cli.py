"""``airgait characterize`` and ``airgait bench simulate``: the workflow from bench files to the
parameter file the model then uses, and one clear line (exit 2) for every bad bench file."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from controller.analysis.bench.surface import PAPER_DEGREES
from controller.model.pam import PamModel
from controller.runtime.files import load_params
from controller.sim.effects import parse_effect
from tests.cli_helpers import run

PNG = b"\x89PNG\r\n\x1a\n"


def test_static_then_dynamic_workflow(capsys, tmp_path):
    static, dynamic, out, params = tmp_path / "static.csv", tmp_path / "dyn.csv", tmp_path / "out", tmp_path / "fit.toml"
    assert run(capsys, "bench", "simulate", "--static", "--seed", 3, "--out", static)[0] == 0
    code, text, err = run(capsys, "characterize", "static", static, "--out", out, "--write-params", params)
    assert code == 0, err
    # progress on the fits, the paper's table form, the choice and the coefficients beside the paper's
    assert [line for line in err.splitlines() if line.startswith("fitting")] == [
        f"fitting {k}/{len(PAPER_DEGREES)}: degree {m}-{n}" for k, (m, n) in enumerate(PAPER_DEGREES, start=1)]
    assert "| degree of x (pressure) | degree of y (contraction) | RMSE [N] |" in text
    assert "Chosen: **" in text and "| a9 | y^3 |" in text and "-15960" in text
    result = json.loads((out / "static_fit.json").read_text())
    assert [(r["degree_pressure"], r["degree_contraction"]) for r in result["sensitivity"]] == list(PAPER_DEGREES)
    for name in ("static_surface.png", "static_residuals.png"):
        assert (out / name).read_bytes()[:8] == PNG
    # The model then uses the written file: its PAM polynomial is the chosen fit.
    pam = PamModel.from_params(load_params(params))
    assert pam.coefficients == pytest.approx(result["model_coefficients"], rel=1e-15)
    assert run(capsys, "params", "--check", params)[0] == 0
    code, text, _ = run(capsys, "model", "--q", "1.57", "0.4", "--params", params, "--json")
    assert code == 0 and json.loads(text)["muscles"][0]["pressure_mpa"] > 0.0

    assert run(capsys, "bench", "simulate", "--dynamic", "--seed", 4, "--out", dynamic)[0] == 0
    code, text, err = run(capsys, "characterize", "dynamic", dynamic, "--params", params, "--out", out)
    assert code == 0, err
    assert "| free end | 9." in text and "| NO |" in text  # the fast, high-pressure cycles
    hysteresis = tomllib.loads((out / "hysteresis.toml").read_text())["hysteresis"]
    assert hysteresis["cause"] == "hysteresis" and hysteresis["where"] == "all"
    assert hysteresis["force_n"] == pytest.approx(12.0, rel=0.15)  # the bench model's default half-width
    effect = parse_effect(hysteresis["effect"])  # what simulate/replay --effects take
    assert effect.cause == "hysteresis" and effect.value == pytest.approx(hysteresis["force_n"])
    cycles = json.loads((out / "dynamic_cycles.json").read_text())["cycles"]
    assert len(cycles) == 20
    for name in ("dynamic_loops.png", "dynamic_widths.png"):
        assert (out / name).read_bytes()[:8] == PNG


def test_written_parameters_are_not_overwritten_without_force(capsys, tmp_path):
    static, params = tmp_path / "s.csv", tmp_path / "fit.toml"
    run(capsys, "bench", "simulate", "--static", "--out", static)
    params.write_text("precious")
    code, _, err = run(capsys, "characterize", "static", static, "--no-figures", "--out", tmp_path,
                       "--write-params", params)
    assert code == 2 and "exists" in err and params.read_text() == "precious"
    assert run(capsys, "characterize", "static", static, "--no-figures", "--out", tmp_path, "--quiet",
               "--write-params", params, "--force")[0] == 0
    load_params(params)


def static_rows(n=60, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 0.5, n)
    y = rng.uniform(0, 0.3, n)
    return x, y, 1000 * x * (1 - 3 * y) + rng.normal(0, 5, n)


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(str(v) for v in r) + "\n" for r in rows))
    return path


def good_static(scale_p=1.0, scale_y=1.0, n=60):
    x, y, f = static_rows(n)
    return [(a * scale_p, b * scale_y, c) for a, b, c in zip(x, y, f)]


BAD_STATIC = {
    "missing column": (("pressure_mpa", "force_n"), good_static(), "lacks column contraction"),
    "pressure in bar": (("pressure_mpa", "contraction", "force_n"), good_static(scale_p=10), "looks like bar"),
    "pressure in kPa": (("pressure_mpa", "contraction", "force_n"), good_static(scale_p=1000), "looks like kPa"),
    "bar column name": (("pressure_bar", "contraction", "force_n"), good_static(scale_p=10), "'pressure_bar' should be pressure_mpa"),
    "contraction in percent": (("pressure_mpa", "contraction", "force_n"), good_static(scale_y=100), "looks like percent"),
    "NaN": (("pressure_mpa", "contraction", "force_n"), good_static()[:5] + [(0.2, "nan", 10.0)] + good_static()[5:],
            "line 7: contraction is nan"),
    "not a number": (("pressure_mpa", "contraction", "force_n"), [(0.1, 0.1, "12 N")] + good_static(), "'12 N' is not a number"),
    "empty cell": (("pressure_mpa", "contraction", "force_n"), [(0.1, "", 3.0)] + good_static(), "line 2: contraction is empty"),
    "too few points": (("pressure_mpa", "contraction", "force_n"), good_static(n=8), "too few points for degree"),
    "header only": (("pressure_mpa", "contraction", "force_n"), [], "no data rows"),
}


@pytest.mark.parametrize("case", list(BAD_STATIC))
def test_bad_static_files_get_one_clear_line(capsys, tmp_path, case):
    header, rows, message = BAD_STATIC[case]
    path = write_csv(tmp_path / "bad.csv", header, rows)
    code, out, err = run(capsys, "characterize", "static", path, "--out", tmp_path / "o", "--quiet")
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_too_few_points_for_a_degree_asked_is_refused_before_fitting(capsys, tmp_path):
    path = write_csv(tmp_path / "s.csv", ("pressure_mpa", "contraction", "force_n"), good_static(n=11))
    code, _, err = run(capsys, "characterize", "static", path, "--degrees", "1-1,2-4", "--out", tmp_path / "o")
    assert code == 2 and "too few points for degree 2-4: its 12 coefficients need at least 13 points, the file has 11" in err
    assert "fitting" not in err  # refused up front
    code, _, err = run(capsys, "characterize", "static", path, "--degrees", "2-x")
    assert code == 2 and "PRESSURE-CONTRACTION" in err


def test_missing_and_empty_files_get_one_clear_line(capsys, tmp_path):
    code, _, err = run(capsys, "characterize", "static", tmp_path / "nope.csv")
    assert code == 2 and "not found" in err
    (tmp_path / "empty.csv").write_text("")
    code, _, err = run(capsys, "characterize", "dynamic", tmp_path / "empty.csv")
    assert code == 2 and "is empty" in err


def dynamic_rows(n=400):
    t = np.arange(n) * 0.05
    p = np.clip(0.5 * (1 - np.abs(t / 10 - 1)), 0, None)
    return [(a, b, 0.5 * b, 10) for a, b in zip(t, p)]


BAD_DYNAMIC = {
    "missing load": (("time_s", "pressure_mpa", "contraction"), [r[:3] for r in dynamic_rows()], "lacks column load_kg"),
    "time not increasing": (("time_s", "pressure_mpa", "contraction", "load_kg"),
                            dynamic_rows()[:10] + [(0.2, 0.0, 0.0, 10)] + dynamic_rows()[10:], "does not increase"),
    "kPa": (("time_s", "pressure_mpa", "contraction", "load_kg"),
            [(a, 1000 * b, c, d) for a, b, c, d in dynamic_rows()], "looks like kPa"),
    "percent": (("time_s", "pressure_mpa", "contraction", "load_kg"),
                [(a, b, 100 * c + 1, d) for a, b, c, d in dynamic_rows()], "looks like percent"),
    "negative load": (("time_s", "pressure_mpa", "contraction", "load_kg"),
                      [(a, b, c, -5) for a, b, c, d in dynamic_rows()], "load_kg must be 0"),
    "no cycles": (("time_s", "pressure_mpa", "contraction", "load_kg"),
                  [(a, 0.0, 0.0, 0) for a, b, c, d in dynamic_rows()], "no pressure cycles"),
}


@pytest.mark.parametrize("case", list(BAD_DYNAMIC))
def test_bad_dynamic_files_get_one_clear_line(capsys, tmp_path, case):
    header, rows, message = BAD_DYNAMIC[case]
    path = write_csv(tmp_path / "bad.csv", header, rows)
    code, _, err = run(capsys, "characterize", "dynamic", path, "--out", tmp_path / "o")
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err


def test_bench_simulate_needs_a_kind_and_refuses_to_overwrite(capsys, tmp_path):
    code, _, err = run(capsys, "bench", "simulate", "--out", tmp_path / "x.csv")
    assert code == 2 and "--static" in err
    target = tmp_path / "x.csv"
    target.write_text("keep")
    code, _, err = run(capsys, "bench", "simulate", "--static", "--out", target)
    assert code == 2 and "exists" in err and target.read_text() == "keep"


def test_the_pam_section_is_replaced_and_nothing_else(tmp_path):
    from controller.analysis.bench.files import params_text_with_pam
    from controller.model.params import default_params_text, params_from_toml

    base = default_params_text().replace('name = "AIRGAIT reference orthosis"', 'name = "lab build 7"')
    # a multi-line coefficients array, and the [pam] section last in the file
    lines = base.splitlines()
    start = lines.index("[pam]")
    end = next(k for k in range(start + 1, len(lines)) if lines[k].startswith("["))
    pam = ["[pam]", "coefficients = [", "  -7.0, 2384.0, -1135.0,", "  -467.0, -12480.0, 8682.0,",
           "  4160.0, 13290.0, -15960.0,", "]  # paper", "characterized_contraction_max = 0.3"]
    moved = "\n".join(lines[:start] + lines[end:] + [""] + pam) + "\n"
    new = tuple(float(k) for k in range(1, 10))
    for text in (base, moved):
        out = params_text_with_pam(text, new, 0.5, 0.25, "fitted by a test")
        params = params_from_toml(out, "test")
        assert params.pam.coefficients == new and params.pam.characterized_contraction_max == 0.25
        assert params.name == "lab build 7" and "# fitted by a test" in out
        assert params.muscles == params_from_toml(text, "base").muscles
