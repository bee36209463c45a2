"""Writing a diagnosis: ``diagnosis.json`` (docs/formats.md), a markdown report with PNG figures,
and the extended parameter file. The numbers come from core.py; this module only writes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from controller.analysis.diagnosis.core import Diagnosis
from controller.analysis.diagnosis.extend import extended_params, params_to_toml
from controller.model.facts import JOINT_NAMES
from controller.model.params import OrthosisParams


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _clean(value):
    """NaN / inf -> None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (float, np.floating)) and not math.isfinite(float(value)):
        return None
    return value


def diagnosis_json(diag: Diagnosis, source: str | None = None) -> str:
    data = diag.as_dict()
    if source is not None:
        data["log"] = source
    return json.dumps(_clean(data), indent=2, default=_json_default) + "\n"


def write_json(diag: Diagnosis, path: str | Path, source: str | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(diagnosis_json(diag, source), encoding="utf-8")
    return path


def write_params(diag: Diagnosis, params: OrthosisParams, path: str | Path, source: str | None = None) -> Path:
    ext = extended_params(params, diag.effects())
    found = ", ".join(f"{f.cause}:{f.where}={next(iter(f.estimate.values())):g}" for f in diag.findings) or "nothing"
    header = (f"AIRGAIT parameters extended by `airgait diagnose`{' of ' + source if source else ''}.\n"
              f"Verdict: {diag.verdict}; found: {found}.\n"
              f"Held-out RMSE hip/knee [mrad]: nominal {1e3 * diag.rmse_nominal_rad['hip']:.1f} / "
              f"{1e3 * diag.rmse_nominal_rad['knee']:.1f}, extended {1e3 * diag.rmse_extended_rad['hip']:.1f} / "
              f"{1e3 * diag.rmse_extended_rad['knee']:.1f}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(params_to_toml(ext, header), encoding="utf-8")
    return path


def _figures(diag: Diagnosis, folder: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = diag.series
    t = s["time_s"]
    names = []
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, s["measured_rad"][:, j], color="k", lw=0.8, label="measured")
        ax.plot(t, s["nominal_rad"][:, j], color="tab:red", lw=1.0, label="nominal model")
        ax.plot(t, s["extended_rad"][:, j], color="tab:blue", lw=1.0, ls="--", label="extended model")
        ax.axvspan(diag.split["held_out_from_s"], t[-1], color="0.9", zorder=-1)
        ax.set_ylabel(f"{JOINT_NAMES[j]} [rad]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title("Replay of the logged commands (grey: held-out part)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(folder / "replay.png", dpi=110)
    plt.close(fig)
    names.append("replay.png")

    fig, axes = plt.subplots(2, 2, figsize=(11, 6))
    rows = np.isfinite(s["nominal_rad"][:, 0])
    for j in range(2):
        e_nom = s["nominal_rad"][:, j] - s["measured_rad"][:, j]
        e_ext = s["extended_rad"][:, j] - s["measured_rad"][:, j]
        ax = axes[j, 0]
        ax.plot(t[rows], 1e3 * e_nom[rows], color="tab:red", lw=0.7, label="nominal")
        ax.plot(t[rows], 1e3 * e_ext[rows], color="tab:blue", lw=0.7, label="extended")
        sig = 1e3 * diag.noise_rad[JOINT_NAMES[j]]
        ax.axhspan(-sig, sig, color="0.85", zorder=-1, label="sensor noise (1 sigma)")
        ax.set_ylabel(f"{JOINT_NAMES[j]} residual [mrad]")
        ax.set_xlabel("time [s]")
        ax = axes[j, 1]
        x = e_nom[rows] - e_nom[rows].mean()
        if len(x) > 16:
            f = np.fft.rfftfreq(len(x), t[1] - t[0])
            for e, color, label in ((x, "tab:red", "nominal"),
                                    (e_ext[rows] - e_ext[rows].mean(), "tab:blue", "extended")):
                amp = 2.0 * np.abs(np.fft.rfft(e * np.hanning(len(e)))) / (0.5 * len(e))
                ax.semilogy(f[1:], 1e3 * amp[1:] + 1e-6, color=color, lw=0.7, label=label)
            ax.set_xlim(0, min(10.0, f[-1]))
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("amplitude [mrad]")
    axes[0, 0].legend(fontsize=7)
    axes[0, 1].legend(fontsize=7)
    fig.suptitle("Residual (simulated minus measured): in time and its spectrum")
    fig.tight_layout()
    fig.savefig(folder / "residuals.png", dpi=110)
    plt.close(fig)
    names.append("residuals.png")
    return names


def write_report(diag: Diagnosis, folder: str | Path, source: str | None = None) -> Path:
    """``diagnosis.md`` with figures and ``diagnosis.json`` in ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_json(diag, folder / "diagnosis.json", source)
    figures = _figures(diag, folder)
    mr = lambda x: f"{1e3 * x:.1f}"  # noqa: E731
    lines = [f"# Diagnosis{' of ' + source if source else ''}", "", f"**Verdict: {diag.verdict}.** {diag.sentence}", ""]
    lines += ["| joint | sensor noise [mrad] | nominal RMSE [mrad] | extended RMSE [mrad] | systematic, nominal -> extended [mrad] |",
              "|---|---|---|---|---|"]
    for j in JOINT_NAMES:
        lines.append(f"| {j} | {mr(diag.noise_rad[j])} | {mr(diag.rmse_nominal_rad[j])} | {mr(diag.rmse_extended_rad[j])} | "
                     f"{mr(diag.systematic_nominal_rad[j])} -> {mr(diag.systematic_extended_rad[j])} |")
    lines += ["", f"Held-out part: {diag.split['held_out_from_s']:.1f} s to {diag.split['end_s']:.1f} s; the first "
              f"{diag.split['settle_s']:g} s (a transient from a state the log does not record) are in no judgement.", ""]
    if diag.findings:
        lines += ["## Findings", "", "| cause | where | estimate | held-out gain |", "|---|---|---|---|"]
        for f in diag.findings:
            k, v = next(iter(f.estimate.items()))
            lines.append(f"| {f.cause} | {f.where} | {k} = {v:g} | {f.gain_percent:.0f} % |")
        lines.append("")
    if diag.ambiguity:
        lines += ["## Ambiguity", ""]
        for a in diag.ambiguity:
            alt = " + ".join(f"{c['cause']} ({c['where']}, {next(iter(c['estimate'].items()))[0]} = "
                             f"{next(iter(c['estimate'].values())):g})" for c in a["alternative"])
            lines.append(f"- {alt} explains the held-out data about as well (RMSE {mr(a['held_out_rmse_rad'])} against "
                         f"{mr(a['chosen_held_out_rmse_rad'])} mrad). To separate them: {a['experiment']}.")
        lines.append("")
    lines += ["## What the nominal model gets wrong", "", diag.residual["description"] + ".", ""]
    lines += ["| joint | mean [mrad] | dominant frequency [Hz] | phase vs reference [deg] | corr. velocity sign | velocity | posture | gravity load | acceleration |",
              "|---|---|---|---|---|---|---|---|---|"]
    for j in JOINT_NAMES:
        r = diag.residual[j]
        c = r["correlation"]
        phase = "-" if r["phase_vs_reference_deg"] is None else f"{r['phase_vs_reference_deg']:+.0f}"
        lines.append(f"| {j} | {mr(r['mean_rad'])} | {r['dominant_frequency_hz']:.2f} | {phase} | "
                     f"{c['velocity_sign']:+.2f} | {c['velocity']:+.2f} | {c['posture']:+.2f} | {c['gravity_load']:+.2f} | "
                     f"{c['acceleration']:+.2f} |")
    lines += ["", f"What the extended model leaves: {diag.remaining['description']}.", ""]
    for name in figures:
        lines += [f"![{name}]({name})", ""]
    lines += ["## Candidates tried", "",
              "Regression gain: held-out reduction of the residual torque (in acceleration) by a fit on the training "
              "part; replay gain: held-out angle RMSE reduction when the logged commands are replayed through the "
              "extended simulator (the best candidates only).", "",
              "| candidate(s) | estimate(s) | regression gain | replay gain |", "|---|---|---|---|"]
    for e in diag.candidates:
        names = " + ".join(f"{c['cause']}:{c['where']}" for c in e["causes"])
        est = ", ".join(f"{next(iter(c['estimate'].items()))[0]} = {next(iter(c['estimate'].values())):g}" for c in e["causes"])
        rep = f"{e['replay_gain_percent']:.0f} %" if "replay_gain_percent" in e else "-"
        lines.append(f"| {names} | {est} | {e['regression_gain_percent']:.0f} % | {rep} |")
    if diag.notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in diag.notes]
    t = diag.timing_s
    lines += ["", f"Timing: regression {t['regression']:.2f} s ({t['candidate_fits']} candidate fits), replay "
              f"{t['replay']:.2f} s ({t['replayed_variants']} variants), total {t['total']:.2f} s.", ""]
    path = folder / "diagnosis.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
