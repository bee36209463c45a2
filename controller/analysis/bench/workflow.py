"""The bench workflows behind ``airgait characterize`` and ``airgait bench simulate``: read a bench
file, run the pure numerics, write the tables, figures and parameter files. Errors are one line
(BenchFileError, SurfaceError, CycleError, ParameterError)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from controller.analysis.bench import files
from controller.analysis.bench.cycles import COMPLETION_TOLERANCE, LEVELS, DynamicAnalysis, analyse_dynamic
from controller.analysis.bench.surface import (
    DEFAULT_MIN_GAIN, MODEL_TERMS, PAPER_COEFFICIENTS, PAPER_DEGREES, PAPER_TABLE1, Choice, SurfaceFit,
    choose_fit, design_matrix, fit_all, model_coefficients, term_name,
)
from controller.sim.effects import HYSTERESIS_VELOCITY_M_S, make_effect

DEFAULT_REST_LENGTH_M = 0.40


# --------------------------------------------------------------------------- static
@dataclass
class StaticResult:
    data: files.BenchData
    fits: list[SurfaceFit]
    choice: Choice
    written: list[Path] = field(default_factory=list)
    params_file: Path | None = None
    inverse_check: dict | None = None
    report: str = ""


def model_from_coefficients(coefficients, pressure_max_mpa: float = 0.5, contraction_max: float = 0.3):
    from controller.model.pam import PamModel

    return PamModel(coefficients=tuple(float(c) for c in coefficients), pressure_min_mpa=0.0,
                    pressure_max_mpa=pressure_max_mpa, contraction_max=contraction_max)


def inverse_round_trip(fit: SurfaceFit, pressure_mpa, contraction) -> dict:
    """The model's closed-form inverse on the fitted surface at the measured points: where the
    point is on the physical branch with positive force, pressure_for_force(F(p, y), y) = p."""
    coefficients = model_coefficients(fit)
    pam = model_from_coefficients(coefficients, min(0.5, max(fit.pressure_range_mpa[1], 1e-3)),
                                  max(fit.contraction_range[1], 1e-3))
    x = np.clip(np.asarray(pressure_mpa, dtype=float), 0.0, pam.pressure_max_mpa)
    y = np.asarray(contraction, dtype=float)
    f = pam.force_array(x, y)
    slope = np.asarray(pam.force_slope_n_per_mpa(x, y))
    on_branch = (f > 0.0) & (slope > 0.0)
    p, flags = pam.pressure_for_force_array(f[on_branch], y[on_branch])
    err = np.abs(p - x[on_branch])
    gx, gy = np.meshgrid(np.linspace(0.0, pam.pressure_max_mpa, 51), np.linspace(0.0, pam.contraction_max, 31))
    rising = float(np.mean(np.asarray(pam.force_slope_n_per_mpa(gx, gy)) >= 0.0))
    return {"points": int(on_branch.sum()), "max_error_mpa": float(err.max()) if err.size else 0.0,
            "rising_fraction": rising}


def sensitivity_rows(fits: Sequence[SurfaceFit]) -> list[dict]:
    paper = {(m, n): r for m, n, r in PAPER_TABLE1}
    return [{"degree_pressure": f.m, "degree_contraction": f.n, "rmse_n": f.rmse_n,
             "paper_rmse_n": paper.get((f.m, f.n)), "coefficients": f.n_coefficients,
             "invertible": f.invertible, "model_supported": f.model_supported} for f in fits]


def rule_text(min_gain: float) -> str:
    return (f"a fit is sufficient when no fitted pair containing its terms lowers the RMSE by more than "
            f"{100 * min_gain:.0f} %; the sufficient fit with pressure degree <= 2 (closed-form inverse) and "
            "contraction degree <= 3 (the model's polynomial) with the fewest coefficients is chosen")


def static_report(source: str, data: files.BenchData, fits: Sequence[SurfaceFit], choice: Choice,
                  inverse_check: dict | None) -> str:
    x, y = data["pressure_mpa"], data["contraction"]
    lines = [f"# PAM static characterization: {source}", "",
             f"{len(data)} points; pressure {x.min():.3f} to {x.max():.3f} MPa; contraction {y.min():.3f} to "
             f"{y.max():.3f}. RMSE = sqrt(SSE / (N - p)), as in the paper's Table 1.", "",
             "## Sensitivity analysis (the paper's Table 1 form)", "",
             "| degree of x (pressure) | degree of y (contraction) | RMSE [N] | paper RMSE [N] | coefficients | "
             "closed-form inverse | model form |",
             "|---|---|---|---|---|---|---|"]
    for r in sensitivity_rows(fits):
        paper = f"{r['paper_rmse_n']:.0f}" if r["paper_rmse_n"] is not None else "-"
        lines.append(f"| {r['degree_pressure']} | {r['degree_contraction']} | {r['rmse_n']:.1f} | {paper} | "
                     f"{r['coefficients']} | {'yes' if r['invertible'] else 'no'} | "
                     f"{'yes' if r['model_supported'] else 'no'} |")
    lines += ["", "## Choice", "", f"Rule: {rule_text(choice.min_gain)}.", "",
              f"Sufficient: {', '.join(choice.sufficient) or 'none'}. "
              f"Chosen: **{choice.chosen.label if choice.chosen else 'none'}**."]
    lines += [f"- {note}" for note in choice.notes]
    if choice.chosen is not None:
        fit = choice.chosen
        lines += ["", f"## Coefficients of the {fit.label} fit beside the paper's Table 2", "",
                  "| parameter | term | fitted | std. error | paper |", "|---|---|---|---|---|"]
        coefficients = model_coefficients(fit)
        errors = dict(zip(fit.exponents, fit.standard_errors))
        for k, (e, c, paper) in enumerate(zip(MODEL_TERMS, coefficients, PAPER_COEFFICIENTS), start=1):
            se = f"{errors[e]:.4g}" if e in errors else "(not in the fit)"
            lines.append(f"| a{k} | {term_name(*e)} | {c:.6g} | {se} | {paper:g} |")
        if inverse_check is not None:
            lines += ["", f"Closed-form pressure inverse (controller/model/pam.py) on the fitted surface at the "
                      f"{inverse_check['points']} measured points on its physical branch: largest error "
                      f"{inverse_check['max_error_mpa']:.2e} MPa. The force rises with pressure on "
                      f"{100 * inverse_check['rising_fraction']:.0f} % of the characterized range."]
    return "\n".join(lines) + "\n"


def characterized_ranges(data: files.BenchData) -> tuple[float, float]:
    """The characterized pressure and contraction maxima written with a fit: the data's, rounded
    (pressure to 0.01 MPa, at most the model's 0.5 MPa; contraction to 0.001)."""
    pressure_max = min(0.5, round(float(data["pressure_mpa"].max()), 2))
    contraction_max = min(0.999, round(float(data["contraction"].max()), 3))
    return pressure_max, contraction_max


def run_static(path: str | Path, pairs: Sequence[tuple[int, int]] = PAPER_DEGREES, out: str | Path | None = None,
               write_params: str | Path | None = None, base_params_text: str | None = None,
               min_gain: float = DEFAULT_MIN_GAIN, figures: bool = True,
               progress: Callable[[int, int, int, int], None] | None = None) -> StaticResult:
    data = files.read_static(path)
    x, y, f = data["pressure_mpa"], data["contraction"], data["force_n"]
    fits = fit_all(x, y, f, pairs, progress=progress)
    choice = choose_fit(fits, min_gain)
    check = inverse_round_trip(choice.chosen, x, y) if choice.chosen is not None else None
    result = StaticResult(data=data, fits=fits, choice=choice, inverse_check=check)
    result.report = static_report(Path(path).name, data, fits, choice, check)
    if out is not None:
        folder = Path(out)
        result.written.append(files.write_text(folder / "static_sensitivity.md", result.report))
        result.written.append(files.write_json(folder / "static_fit.json", {
            "source": str(path), "rule": rule_text(min_gain), "min_gain": min_gain,
            "sensitivity": sensitivity_rows(fits), "fits": [fit.to_dict() for fit in fits],
            "chosen": choice.chosen.label if choice.chosen else None,
            "model_coefficients": list(model_coefficients(choice.chosen)) if choice.chosen else None,
            "paper_coefficients": list(PAPER_COEFFICIENTS), "notes": list(choice.notes),
            "inverse_check": check}))
        if figures and choice.chosen is not None:
            from controller.analysis.bench.figures import static_figures

            result.written += static_figures(folder, choice.chosen, x, y, f)
    if write_params is not None:
        if choice.chosen is None:
            raise files.BenchFileError("no fit to write: " + "; ".join(choice.notes))
        result.params_file = write_params_file(write_params, choice.chosen, data, Path(path).name, base_params_text)
    return result


def params_text_for_fit(fit: SurfaceFit, data: files.BenchData, source: str, base_params_text: str | None = None) -> str:
    """A whole, validated parameter file: the base (default: the built-in orthosis) with the fit's
    coefficients and the characterized ranges in its [pam] section.

    The characterized contraction range is the bench's, shrunk (in 0.5 % steps, at most to 80 %
    of it) to where the fitted surface still describes a muscle that pulls, and harder with
    pressure, as the parameter schema demands: near a muscle's largest contraction its force is
    close to zero at every pressure, and a low-degree fit may dip below zero or fall with pressure
    there. The note in the
    file says when the range was shrunk. Anything else the schema refuses is refused here.
    """
    from controller.model.params import ParameterError, default_params_text, params_from_toml

    base = base_params_text if base_params_text is not None else default_params_text()
    pressure_max, bench_contraction_max = characterized_ranges(data)
    contraction_max, first_error = bench_contraction_max, None
    while True:
        note = (f"fitted by airgait characterize static from {source}: degree {fit.label}, RMSE {fit.rmse_n:.1f} N, "
                f"{fit.n_points} points")
        if contraction_max < bench_contraction_max:
            note += (f"; characterized contraction shrunk from {bench_contraction_max:.3f} to {contraction_max:.3f}, "
                     "where the fit still pulls and rises with pressure")
        text = files.params_text_with_pam(base, model_coefficients(fit), pressure_max, contraction_max, note)
        try:
            params_from_toml(text, f"the parameters fitted from {source}")  # refuse what the model would refuse
            return text
        except ParameterError as error:
            if first_error is None:
                first_error = error
            at_the_edge = "does not rise with pressure" in str(error) or "a PAM pulls" in str(error)
            if not at_the_edge or contraction_max <= 0.8 * bench_contraction_max:
                raise first_error from None
            contraction_max = round(contraction_max - 0.005, 6)


def write_params_file(target: str | Path, fit: SurfaceFit, data: files.BenchData, source: str,
                      base_params_text: str | None = None) -> Path:
    return files.write_text(target, params_text_for_fit(fit, data, source, base_params_text))


# -------------------------------------------------------------------------- dynamic
@dataclass
class DynamicResult:
    analysis: DynamicAnalysis
    written: list[Path] = field(default_factory=list)
    effects_file: Path | None = None
    report: str = ""


def _load_name(load: float) -> str:
    return "free end" if load == 0 else f"{load:g} kg"


def dynamic_report(source: str, analysis: DynamicAnalysis, surface_name: str) -> str:
    lines = [f"# PAM dynamic characterization (hysteresis cycles): {source}", "",
             f"{len(analysis.cycles)} cycles. Static surface for force widths and the fit: {surface_name}. "
             f"Muscle rest length {analysis.rest_length_m:g} m (for the lengthening speed).", "",
             f"Completed: pressure and contraction back within {100 * COMPLETION_TOLERANCE:.0f} % of their "
             "excursion at the cycle's nominal end (start + cycle time).", "",
             "| load | cycle [s] | peak [MPa] | completed | residual [%] | "
             + " | ".join(f"width at {100 * q:.0f} % [-]" for q in LEVELS) + " | force width at 50 % [N] |",
             "|---|---|---|---|---|" + "---|" * len(LEVELS) + "---|"]
    for c in analysis.cycles:
        widths = " | ".join(f"{c.widths_contraction[q]:.4f}" if q in c.widths_contraction else "-" for q in LEVELS)
        fw = f"{c.width_force_n:.1f}" if math.isfinite(c.width_force_n) else "-"
        lines.append(f"| {_load_name(c.load_kg)} | {c.cycle_s:.1f} | {c.peak_mpa:.3f} | "
                     f"{'yes' if c.completed else 'NO' + (' (cut short)' if c.cut_short else '')} | "
                     f"{100 * c.residual:.1f} | {widths} | {fw} |")
    lines += ["", "## Hysteresis (the form of controller/sim/effects.py)", "",
              f"Tension = F(P, e) + H tanh(v / {1000 * HYSTERESIS_VELOCITY_M_S:g} mm/s) + c v, v the lengthening "
              "speed; fitted on the ramps."]
    if analysis.hysteresis_n is not None:
        lines.append(f"H = **{analysis.hysteresis_n:.2f} N** (standard error {analysis.hysteresis_se_n:.2f} N, "
                     f"{analysis.fit_samples} samples); per load: "
                     + ", ".join(f"{_load_name(k)} {v:.2f} N" for k, v in analysis.hysteresis_per_load_n.items()))
    lines += [f"- {note}" for note in analysis.notes]
    return "\n".join(lines) + "\n"


def effects_text(analysis: DynamicAnalysis, source: str, surface_name: str) -> str:
    """The fitted hysteresis as a small TOML file in the effects vocabulary (cause, where, force_n)."""
    h = analysis.hysteresis_n
    make_effect("hysteresis", "all", round(h, 3))  # the simulator and the diagnosis accept it
    lines = [
        f"# PAM hysteresis fitted by airgait characterize dynamic from {source}",
        "# The form of controller/sim/effects.py: force higher while the muscle lengthens, by force_n,",
        f"# tanh-smoothed over {1000 * HYSTERESIS_VELOCITY_M_S:g} mm/s. Same cause id and estimate key as diagnosis.json.",
        f"# Use: airgait simulate ... --effects {'hysteresis=' + format(round(h, 3), 'g')}",
        "[hysteresis]",
        'cause = "hysteresis"',
        'where = "all"',
        f"force_n = {round(h, 3)!r}",
        f"standard_error_n = {round(analysis.hysteresis_se_n, 3)!r}",
        f'effect = "hysteresis={format(round(h, 3), "g")}"',
        f"rest_length_m = {analysis.rest_length_m!r}",
        f'source = "{source}"',
        f'static_surface = "{surface_name}"',
        "",
        "[hysteresis.per_load_force_n]",
    ]
    lines += [f'"{k:g}" = {round(v, 3)!r}' for k, v in analysis.hysteresis_per_load_n.items()]
    return "\n".join(lines) + "\n"


def run_dynamic(path: str | Path, params=None, surface_name: str = "built-in parameters",
                out: str | Path | None = None, rest_length_m: float = DEFAULT_REST_LENGTH_M,
                effects_file: str | Path | None = None, figures: bool = True) -> DynamicResult:
    from controller.model.params import default_params

    data = files.read_dynamic(path)
    params = params if params is not None else default_params()
    coefficients = np.asarray(params.pam.coefficients, dtype=float)

    def surface(p, e):
        return design_matrix(p, e, MODEL_TERMS) @ coefficients

    analysis = analyse_dynamic(data["time_s"], data["pressure_mpa"], data["contraction"], data["load_kg"],
                               surface, rest_length_m, (0.0, params.pam.characterized_pressure_max_mpa),
                               (0.0, params.pam.characterized_contraction_max))
    result = DynamicResult(analysis=analysis)
    source = Path(path).name
    result.report = dynamic_report(source, analysis, surface_name)
    if out is not None:
        folder = Path(out)
        result.written.append(files.write_text(folder / "dynamic_cycles.md", result.report))
        result.written.append(files.write_json(folder / "dynamic_cycles.json",
                                               {"source": str(path), "static_surface": surface_name,
                                                **analysis.to_dict()}))
        if figures:
            from controller.analysis.bench.figures import dynamic_figures

            result.written += dynamic_figures(folder, analysis, data["pressure_mpa"], data["contraction"])
    if analysis.hysteresis_n is not None:
        target = Path(effects_file) if effects_file is not None else (Path(out) / "hysteresis.toml" if out else None)
        if target is not None:
            result.effects_file = files.write_text(target, effects_text(analysis, source, surface_name))
    return result


# ------------------------------------------------------------------------- simulate
def simulate_bench(kind: str, out: str | Path, seed: int = 0, hysteresis_n: float | None = None) -> tuple[Path, dict]:
    """Write a simulated bench file; returns its path and a summary of the bench model."""
    from dataclasses import asdict

    from controller.analysis.bench.model import DEFAULT_MUSCLE, simulate_dynamic, simulate_static, with_hysteresis

    muscle = DEFAULT_MUSCLE if hysteresis_n is None else with_hysteresis(DEFAULT_MUSCLE, hysteresis_n)
    if kind == "static":
        columns = simulate_static(muscle, seed=seed)
        fmt = {"pressure_mpa": ".5f", "contraction": ".6f", "force_n": ".3f"}
        summary = {"rows": len(columns["force_n"])}
    else:
        columns, truth = simulate_dynamic(muscle, seed=seed)
        fmt = {"time_s": ".3f", "pressure_mpa": ".5f", "contraction": ".6f", "load_kg": "g"}
        summary = {"rows": len(columns["time_s"]), "cycles": truth.cycles}
    summary["muscle"] = asdict(muscle)
    return files.write_bench(out, columns, fmt), summary
