"""Bench figures (PNG, matplotlib): the static fit and residuals, the dynamic loops and widths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.analysis.bench.cycles import DynamicAnalysis
from controller.analysis.bench.surface import SurfaceFit


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def static_figures(folder: Path, fit: SurfaceFit, pressure_mpa, contraction, force_n) -> list[Path]:
    """The fitted surface with the measured points (the paper's figure of the fit) and the residuals."""
    plt = _pyplot()
    folder = Path(folder)
    x = np.asarray(pressure_mpa, dtype=float)
    y = np.asarray(contraction, dtype=float)
    f = np.asarray(force_n, dtype=float)
    written = []
    gx, gy = np.meshgrid(np.linspace(x.min(), x.max(), 41), np.linspace(y.min(), y.max(), 41))
    gf = fit.evaluate(gx, gy)
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot_surface(gx, gy, gf, cmap="viridis", alpha=0.6, linewidth=0)
    ax.scatter(x, y, f, s=5, c="tab:blue", depthshade=False, label="measured")
    ax.view_init(elev=22, azim=-125)
    ax.set_xlabel("pressure [MPa]")
    ax.set_ylabel("contraction [-]")
    ax.set_zlabel("force [N]")
    ax.legend(loc="upper left")
    ax2 = fig.add_subplot(1, 2, 2)
    sc = ax2.scatter(x, f, c=y, s=6, cmap="viridis")
    px = np.linspace(x.min(), x.max(), 60)
    for level in np.linspace(y.min(), y.max(), 7):
        ax2.plot(px, fit.evaluate(px, np.full_like(px, level)), color=plt.cm.viridis(
            (level - y.min()) / max(y.max() - y.min(), 1e-12)), lw=1.2)
    fig.colorbar(sc, ax=ax2, label="contraction [-]")
    ax2.set_xlabel("pressure [MPa]")
    ax2.set_ylabel("force [N]")
    ax2.grid(alpha=0.3)
    ax2.set_title("measured points and the fit at 7 contractions")
    fig.suptitle(f"PAM static fit, degree {fit.label} (RMSE {fit.rmse_n:.1f} N)")
    fig.tight_layout()
    path = folder / "static_surface.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    residual = f - fit.evaluate(x, y)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, v, name, c, cname in ((axes[0], x, "pressure [MPa]", y, "contraction"),
                                  (axes[1], y, "contraction [-]", x, "pressure [MPa]")):
        sc = ax.scatter(v, residual, c=c, s=8, cmap="viridis")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(name)
        fig.colorbar(sc, ax=ax, label=cname)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("measured - fitted force [N]")
    fig.suptitle(f"Residuals of the degree {fit.label} fit")
    fig.tight_layout()
    path = folder / "static_residuals.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


def _groups(analysis: DynamicAnalysis):
    groups: dict[tuple[float, float], list] = {}
    for c in analysis.cycles:
        groups.setdefault((c.load_kg, round(c.cycle_s)), []).append(c)
    return groups


def dynamic_figures(folder: Path, analysis: DynamicAnalysis, pressure_mpa, contraction) -> list[Path]:
    """Loops of contraction against pressure per load and cycle time (the paper's hysteresis
    figures; a cycle that did not complete is dashed and ends with a cross), and loop widths."""
    plt = _pyplot()
    folder = Path(folder)
    p = np.asarray(pressure_mpa, dtype=float)
    e = np.asarray(contraction, dtype=float)
    groups = _groups(analysis)
    n = len(groups)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 4.5 * rows), squeeze=False)
    for ax, ((load, cycle_s), cycles) in zip(axes.ravel(), sorted(groups.items())):
        for c in sorted(cycles, key=lambda c: c.peak_mpa):
            seg = slice(c.i_start, c.i_end + 1)
            line, = ax.plot(p[seg], e[seg], lw=1.0, ls="-" if c.completed else "--",
                            label=f"{c.peak_mpa:.2f} MPa{'' if c.completed else ' (not completed)'}")
            if not c.completed:
                ax.plot(p[c.i_end], e[c.i_end], "x", color=line.get_color(), ms=8)
        ax.set_title(f"{'free end' if load == 0 else f'{load:g} kg'}, {cycle_s:g} s cycle")
        ax.set_xlabel("pressure [MPa]")
        ax.set_ylabel("contraction [-]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    path = folder / "dynamic_loops.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written = [path]

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for (load, cycle_s), cycles in sorted(groups.items()):
        cycles = sorted(cycles, key=lambda c: c.peak_mpa)
        name = f"{'free end' if load == 0 else f'{load:g} kg'}, {cycle_s:g} s"
        axes[0].plot([c.peak_mpa for c in cycles], [c.width_contraction for c in cycles], "o-", label=name)
        axes[1].plot([c.peak_mpa for c in cycles], [c.width_force_n for c in cycles], "o-", label=name)
    axes[0].set_ylabel("loop width at half the peak [contraction]")
    axes[1].set_ylabel("loop width at half the peak [N, static surface]")
    if analysis.hysteresis_n is not None:
        axes[1].axhline(2 * analysis.hysteresis_n, color="k", ls=":", label=f"2 H = {2 * analysis.hysteresis_n:.1f} N")
    for ax in axes:
        ax.set_xlabel("peak pressure [MPa]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = folder / "dynamic_widths.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written
