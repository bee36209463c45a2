"""The paper's section 5 on the simulator, for every controller: table, figures, verdicts.

Tests (the paper's, plus one it could not run):

* sine at 0.05, 0.1, 0.5 and 1 Hz (hip 1.57 +- 0.4 rad, knee 0.4 +- 0.4 rad), two periods or 10 s;
* square at 0.5 Hz, minimum-jerk transitions, time to reach the input;
* the shipped walk replayed at a 2 s cycle (the paper's worst case), with its ankle path;
* ``mismatch``: the 0.5 Hz sine on a rig the controllers do not know (0.5 kg more on the shank,
  a shoe, say, and 10 N of PAM hysteresis) -- where feedback has to earn its keep;
* ``stiff mismatch``: the same with a co-contraction force of 250 N instead of 60 N. A stiffer
  leg resists what the model does not know, but the paper's split (agonist at C/l + R) then asks
  more of a muscle than it can pull, so the paper's controller must refuse the session; the
  allocation shares the load across all six muscles and can run it.

Controllers: paper, allocation, feedback, each without and with lag compensation. Every run is a
normal session (log.csv + meta.json under ``<out>/sessions``); the table (``validation.md``,
``validation.json``) and the figures (``figures/<controller>/*.png``, the paper's style: input
red dashed, measured blue) are made from them.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.model.kinematics import ankle_path_m
from controller.runtime.logs import read_log
from controller.model.params import OrthosisParams
from controller.runtime.files import load_params
from controller.control.feasibility import DRY_RUN_CAP_S
from controller.runtime.session import SessionConfig, SessionError, TrajectorySpec, prepare, run_session

CONTROLLER_VARIANTS: tuple[tuple[str, bool], ...] = (
    ("paper", False), ("paper", True), ("allocation", False), ("allocation", True),
    ("feedback", False), ("feedback", True),
)
MISMATCH_EFFECTS = ["extra_mass:shank=0.5", "hysteresis=10"]


@dataclass(frozen=True)
class Test:
    key: str
    title: str
    spec: TrajectorySpec
    duration_s: float
    effects: tuple[str, ...] = ()
    base_force_n: float | None = None


def paper_tests() -> list[Test]:
    tests = []
    for f in (0.05, 0.1, 0.5, 1.0):
        tests.append(Test(f"sine_{f:g}hz", f"sine {f:g} Hz", TrajectorySpec(kind="sine", frequency_hz=f),
                          max(2.0 / f, 10.0)))
    tests.append(Test("square_0.5hz", "square 0.5 Hz", TrajectorySpec(kind="square", frequency_hz=0.5), 10.0))
    tests.append(Test("walk_2s", "walk, 2 s cycle", TrajectorySpec(kind="recorded", period_s=2.0), 10.0))
    tests.append(Test("mismatch_0.5hz", "sine 0.5 Hz, unmodelled rig", TrajectorySpec(kind="sine", frequency_hz=0.5),
                      10.0, tuple(MISMATCH_EFFECTS)))
    tests.append(Test("stiff_mismatch_0.5hz", "same, co-contraction 250 N", TrajectorySpec(kind="sine", frequency_hz=0.5),
                      10.0, tuple(MISMATCH_EFFECTS), base_force_n=250.0))
    return tests


def variant_name(controller: str, lag: bool) -> str:
    return f"{controller}+lag" if lag else controller


@functools.lru_cache(maxsize=4)
def _params(params_file: str | None) -> OrthosisParams:
    """The parameter file, loaded once per process (a pool worker runs many sessions)."""
    return load_params(params_file)


def _nominal_key(test: Test) -> tuple:
    """What the nominal dry run (feasibility check 4) of a test depends on besides the controller
    variant, the parameters and the seed: the reference, the session's length, the co-contraction.
    Not the effects: the dry run is on the nominal rig."""
    return (test.spec.model_dump_json(), test.duration_s, test.base_force_n)


def _session_is_the_dry_run(test: Test) -> bool:
    """Whether this validation session can stand for its own nominal dry run (check 4).

    The session runs on the nominal simulator (no effects) from the reference's first state with
    the session's seed and the same safety layer: the very run check 4 simulates
    (tests/test_feasibility.py checks the two give the same angles), but over the whole session.
    If it completes, check 4 would have accepted it: within ``DRY_RUN_CAP_S`` the dry run refuses
    only for a safety stop in the stretch it covers, or at the session's end, where no cycles are
    left for its noise bound. A longer session keeps the dry run (its noise bound may refuse at
    the cap what would complete)."""
    return not test.effects and test.duration_s <= DRY_RUN_CAP_S


def _run_group(args: tuple) -> list[dict]:
    """The sessions of one controller variant on tests that share a nominal dry run, nominal first."""
    tests, controller, lag, out_dir, params_file, seed = args
    accepted = False  # the group's nominal dry run is known to accept (its own session completed)
    rows = []
    for test in tests:
        row, completed_as_dry_run = _run_one(test, controller, lag, out_dir, params_file, seed, accepted)
        accepted = accepted or completed_as_dry_run
        rows.append(row)
    return rows


def _refused(test: Test, controller: str, lag: bool, reason: str) -> dict:
    return {"test": test.key, "title": test.title, "controller": variant_name(controller, lag),
            "ended": "refused", "reason": reason}


def _run_one(test: Test, controller: str, lag: bool, out_dir: str, params_file: str | None, seed: int,
             dry_run_accepted: bool = False) -> tuple[dict, bool]:
    """One session as `airgait simulate` would run it: (row, whether it stood for its nominal dry
    run and completed). ``dry_run_accepted``: check 4 is known to accept this reference and
    controller (its nominal twin completed as its own dry run), so it is not redone."""
    cfg = SessionConfig(trajectory=test.spec, controller=controller, lag_compensation=lag,
                        duration_s=test.duration_s, seed=seed, effects=list(test.effects),
                        base_force_n=test.base_force_n,
                        params_file=params_file, name=f"{test.key}-{variant_name(controller, lag)}")
    params = _params(params_file)
    as_dry_run = _session_is_the_dry_run(test)
    try:
        prep = prepare(cfg, params, nominal_run=not (as_dry_run or dry_run_accepted))
        result = run_session(cfg, out_dir, overwrite=True, prepared=prep)  # the validation's own sessions
    except SessionError as error:
        return _refused(test, controller, lag, str(error)), False
    if as_dry_run and result.loop.ended != "completed":
        # Not completed: what check 4 would have said is not known from the session; ask it.
        try:
            prepare(cfg, params)
        except SessionError as error:
            shutil.rmtree(result.folder, ignore_errors=True)  # a refused session leaves no folder
            return _refused(test, controller, lag, str(error)), False
    row = {
        "test": test.key,
        "title": test.title,
        "controller": variant_name(controller, lag),
        "ended": result.loop.ended,
        "reason": result.loop.reason,
        "session": str(result.folder),
        **(result.metrics.as_dict() if result.metrics else {}),
    }
    if "time_to_reach_s" in result.extra_metrics:
        row["time_to_reach_s"] = result.extra_metrics["time_to_reach_s"]["mean"]
    arrays = read_log(result.folder).columns
    row["amplitude_ratio_hip"] = float(np.ptp(arrays["hip_rad"]) / max(np.ptp(arrays["hip_ref_rad"]), 1e-12))
    row["amplitude_ratio_knee"] = float(np.ptp(arrays["knee_rad"]) / max(np.ptp(arrays["knee_ref_rad"]), 1e-12))
    return row, as_dry_run and result.loop.ended == "completed"


def _groups(tests: list[Test]) -> list[list[Test]]:
    """Tests sharing a nominal dry run, in order; the nominal one (no effects) first in each."""
    by_key: dict[tuple, list[Test]] = {}
    for t in tests:
        by_key.setdefault(_nominal_key(t), []).append(t)
    return [sorted(g, key=lambda t: bool(t.effects)) for g in by_key.values()]


def run_validation(out_dir: str | Path, params_file: str | None = None, seed: int = 0, workers: int | None = None,
                   tests: list[Test] | None = None, variants=CONTROLLER_VARIANTS, figures: bool = True) -> dict:
    """Run the suite; write validation.md, validation.json and figures; return the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sessions = out / "sessions"
    params = load_params(params_file)  # fail early, with the parameter file's own message
    tests = tests if tests is not None else paper_tests()
    jobs = [(tuple(g), c, lag, str(sessions), params_file, seed) for g in _groups(tests) for c, lag in variants]
    # Longest first: the pool's last job is then a short one (2 cores, 40 jobs of 3-40 s simulated).
    order = sorted(range(len(jobs)), key=lambda i: -sum(t.duration_s for t in jobs[i][0]))
    started = time.perf_counter()
    workers = workers if workers is not None else max(1, min(len(jobs), os.cpu_count() or 1))
    pool = ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        if pool is not None:
            done = dict(zip(order, pool.map(_run_group, [jobs[i] for i in order])))
        else:
            done = {i: _run_group(jobs[i]) for i in order}
        by_key = {(r["test"], r["controller"]): r for rows in done.values() for r in rows}
        rows = [by_key[(t.key, variant_name(c, lag))] for t in tests for c, lag in variants]
        elapsed = time.perf_counter() - started
        verdicts = paper_verdicts(rows, params)
        summary = {
            "tests": [{"key": t.key, "title": t.title, "duration_s": t.duration_s, "effects": list(t.effects),
                       "base_force_n": t.base_force_n, "trajectory": t.spec.model_dump(mode="json")} for t in tests],
            "controllers": [variant_name(c, lag) for c, lag in variants],
            "rows": rows,
            "verdicts": verdicts,
            "simulation_wall_s": elapsed,
            "simulated_s": sum(t.duration_s for t in tests) * len(variants),
        }
        (out / "validation.json").write_text(json.dumps(summary, indent=2, default=float) + "\n", encoding="utf-8")
        (out / "validation.md").write_text(markdown_report(summary), encoding="utf-8")
        if figures:
            make_figures(summary, out / "figures", params, pool)
    finally:
        if pool is not None:
            pool.shutdown()
    return summary


def _row(rows: list[dict], test: str, controller: str) -> dict | None:
    return next((r for r in rows if r["test"] == test and r["controller"] == controller), None)


def _measured(rows: list[dict], test: str, keys: tuple[str, ...]) -> dict | None:
    """The paper controller's row of a test if it ran and every value asked for is a finite
    number; None otherwise (a refused or aborted session, a NaN metric)."""
    r = _row(rows, test, "paper")
    if r is None or r.get("ended") != "completed":
        return None
    values = [r.get(k) for k in keys]
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        return None
    return r


def _not_measured(rows: list[dict], test: str, statement: str, criterion: str) -> dict:
    r = _row(rows, test, "paper")
    how = "not run" if r is None else (f"session {r.get('ended')}" + (f": {r['reason']}" if r.get("reason") else "")
                                       if r.get("ended") != "completed" else "a metric is not a finite number")
    return {"statement": statement, "measured": f"no measurement ({how})", "criterion": criterion, "agrees": False}


def paper_verdicts(rows: list[dict], params: OrthosisParams) -> list[dict]:
    """Where the simulated paper controller agrees with the paper's statements (section 5).

    A statement whose session was refused, aborted or gave a non-finite metric does not agree
    (it is listed, saying why): a verdict is never computed from a missing value or a NaN."""
    out = []
    tau = params.pneumatics.time_constant_s
    checks = [
        ("sine_1hz", ("delay_hip_s", "delay_knee_s", "amplitude_ratio_hip", "amplitude_ratio_knee"),
         "at 1 Hz the orthosis follows with a delay but reaches the sine's minima and maxima",
         "delay within 0.5..2 x the regulator lag, amplitude >= 90 %"),
        ("square_0.5hz", ("time_to_reach_s",), "square 0.5 Hz: mean time to reach the input 0.1 s",
         "within a factor 2 of 0.1 s"),
        ("walk_2s", ("rmse_hip_rad", "rmse_knee_rad", "delay_hip_s", "delay_knee_s"),
         "the recorded walk (2 s cycle) is followed with good accuracy", "joint RMSE <= 3 deg"),
        ("walk_2s", ("ankle_path_deviation_m", "ankle_rmse_m"), "the ankle path of the walk is well followed",
         "RMS distance to the input path <= 10 mm"),
        ("sine_0.1hz", ("rmse_hip_rad", "rmse_knee_rad"),
         "(project requirement) paper controller at 0.1 Hz within 0.02 rad RMSE per joint", "<= 0.02 rad"),
    ]
    ran = {r["test"] for r in rows}
    for test, keys, statement, criterion in checks:
        if test in ran and _measured(rows, test, keys) is None:
            out.append(_not_measured(rows, test, statement, criterion))
    r = _measured(rows, "sine_1hz", checks[0][1])
    if r:
        delay = max(r["delay_hip_s"], r["delay_knee_s"])
        amp = min(r["amplitude_ratio_hip"], r["amplitude_ratio_knee"])
        ok = 0.5 * tau <= delay <= 2.0 * tau and amp >= 0.9
        out.append({"statement": "at 1 Hz the orthosis follows with a delay but reaches the sine's minima and maxima",
                    "measured": f"delay hip {r['delay_hip_s']:.3f} s, knee {r['delay_knee_s']:.3f} s "
                                f"(regulator lag {tau} s); amplitude {100 * amp:.0f} % of the input",
                    "criterion": "delay within 0.5..2 x the regulator lag, amplitude >= 90 %", "agrees": ok})
    r = _measured(rows, "square_0.5hz", checks[1][1])
    if r:
        reach = r["time_to_reach_s"]
        ok = math.isfinite(reach) and 0.05 <= reach <= 0.2
        out.append({"statement": "square 0.5 Hz: mean time to reach the input 0.1 s",
                    "measured": f"{reach:.3f} s after the shaped input reaches 90 % of its step",
                    "criterion": "within a factor 2 of 0.1 s", "agrees": ok})
    r = _measured(rows, "walk_2s", checks[2][1])
    if r:
        ok = max(r["rmse_hip_rad"], r["rmse_knee_rad"]) <= math.radians(3.0)
        out.append({"statement": "the recorded walk (2 s cycle) is followed with good accuracy",
                    "measured": f"RMSE hip {math.degrees(r['rmse_hip_rad']):.2f} deg, knee "
                                f"{math.degrees(r['rmse_knee_rad']):.2f} deg (delay hip "
                                f"{1000 * r['delay_hip_s']:.0f} ms, knee {1000 * r['delay_knee_s']:.0f} ms)",
                    "criterion": "joint RMSE <= 3 deg", "agrees": ok})
    r = _measured(rows, "walk_2s", checks[3][1])
    if r:
        ok = r["ankle_path_deviation_m"] <= 0.01
        out.append({"statement": "the ankle path of the walk is well followed",
                    "measured": f"path deviation {1000 * r['ankle_path_deviation_m']:.1f} mm RMS from the input path "
                                f"(time-aligned error {1000 * r['ankle_rmse_m']:.1f} mm)",
                    "criterion": "RMS distance to the input path <= 10 mm", "agrees": ok})
    r = _measured(rows, "sine_0.1hz", checks[4][1])
    if r:
        ok = max(r["rmse_hip_rad"], r["rmse_knee_rad"]) <= 0.02
        out.append({"statement": "(project requirement) paper controller at 0.1 Hz within 0.02 rad RMSE per joint",
                    "measured": f"hip {r['rmse_hip_rad']:.4f} rad, knee {r['rmse_knee_rad']:.4f} rad",
                    "criterion": "<= 0.02 rad", "agrees": ok})
    return out


def markdown_report(summary: dict) -> str:
    rows = summary["rows"]
    controllers = summary["controllers"]
    lines = ["# Validation: the paper's section 5 on the simulator", "",
             f"{len(rows)} sessions, {summary['simulated_s']:.0f} s simulated in {summary['simulation_wall_s']:.1f} s.", ""]
    lines += ["## Agreement with the paper", ""]
    for v in summary["verdicts"]:
        lines.append(f"- **{'agrees' if v['agrees'] else 'DIFFERS'}**: {v['statement']}. Measured: {v['measured']} "
                     f"(criterion: {v['criterion']}).")
    lines += ["", "## Worst joint RMSE [mrad] by test and controller", "",
              "| test | " + " | ".join(controllers) + " |", "|---|" + "---|" * len(controllers)]
    for t in summary["tests"]:
        cells = []
        best = min((max(r["rmse_hip_rad"], r["rmse_knee_rad"]) for r in rows
                    if r["test"] == t["key"] and "rmse_hip_rad" in r), default=math.nan)
        for c in controllers:
            r = _row(rows, t["key"], c)
            if r is None or "rmse_hip_rad" not in r:
                cells.append(r["ended"] if r else "-")
                continue
            v = max(r["rmse_hip_rad"], r["rmse_knee_rad"])
            cell = f"{1000 * v:.1f}"
            if r["ended"] != "completed":
                cell += f" ({r['ended']})"
            cells.append(f"**{cell}**" if v == best else cell)
        lines.append(f"| {t['title']} | " + " | ".join(cells) + " |")
    lines += ["", "## All metrics", "",
              "| test | controller | RMSE hip [mrad] | RMSE knee [mrad] | delay hip [ms] | delay knee [ms] | "
              "ankle RMSE [mm] | ankle path dev. [mm] | saturated [%] | reach [ms] | ended |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "rmse_hip_rad" not in r:
            lines.append(f"| {r['title']} | {r['controller']} | - | - | - | - | - | - | - | - | {r['ended']} |")
            continue
        reach = r.get("time_to_reach_s")
        lines.append(
            f"| {r['title']} | {r['controller']} | {1000 * r['rmse_hip_rad']:.1f} | {1000 * r['rmse_knee_rad']:.1f} | "
            f"{1000 * r['delay_hip_s']:.0f} | {1000 * r['delay_knee_s']:.0f} | {1000 * r['ankle_rmse_m']:.1f} | "
            f"{1000 * r['ankle_path_deviation_m']:.1f} | "
            f"{100 * r['saturation_fraction']:.1f} | {'-' if reach is None else f'{1000 * reach:.0f}'} | {r['ended']} |")
    lines += ["", "Metrics skip the first second (start-up). Delay: cross-correlation, positive = measured lags. "
              "Reach: time from the shaped square input reaching 90 % of its step to the measured angle reaching it. "
              "Ankle path deviation: RMS distance from the ankle to the nearest point of the input's ankle path "
              "(the path's shape, whatever the timing). "
              "Saturated: share of control periods in which some muscle could not deliver the wanted force.", ""]
    refused = [r for r in rows if r["ended"] == "refused"]
    if refused:
        lines += ["## Refused before the run", "",
                  f"{len(refused)} of {len(rows)} sessions were refused by the checks every session passes first "
                  "(nothing to measure or draw for them):", ""]
        lines += [f"- {r['title']}, {r['controller']}: {r.get('reason', 'no reason given')}" for r in refused]
        lines.append("")
    return "\n".join(lines)


def make_figures(summary: dict, folder: Path, params: OrthosisParams, pool=None) -> None:
    """The paper's figures for every controller: input red dashed, measured blue.

    ``pool``: an executor to draw each controller's figures in (they are independent)."""
    rows = summary["rows"]
    # A controller whose every session was refused has nothing to draw (its rows say why).
    jobs = [(controller, mine, folder, params.links) for controller in summary["controllers"]
            if (mine := [r for r in rows if r["controller"] == controller and "session" in r])]
    if not jobs:
        return
    if pool is not None:
        pending = [pool.submit(_controller_figures, *job) for job in jobs]
        _overview_figure(summary, folder)
        for future in pending:
            future.result()
    else:
        for job in jobs:
            _controller_figures(*job)
        _overview_figure(summary, folder)


# Fixed margins instead of tight_layout (which draws every figure once more to measure it: a
# third of the figures' time): room for the long angle label, the titles and the time axis.
_ONE_AXES = dict(left=0.08, right=0.98, bottom=0.12, top=0.91)
_FOUR_AXES = dict(left=0.07, right=0.98, bottom=0.08, top=0.91, wspace=0.25, hspace=0.35)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _controller_figures(controller: str, rows: list[dict], folder: Path, links) -> None:
    """One controller's figures (sine.png, square.png, walk.png, mismatch.png, stiff_mismatch.png,
    ankle.png), each log read once."""
    plt = _pyplot()
    out = folder / controller.replace("+", "_")
    out.mkdir(parents=True, exist_ok=True)
    mine = {r["test"]: r for r in rows}
    logs = {k: read_log(r["session"]) for k, r in mine.items() if "session" in r}
    sines = [k for k in mine if k.startswith("sine_") and k in logs]
    if sines:
        fig, axes = plt.subplots(2, 2, figsize=(11, 7), squeeze=False)
        for ax, key, letter in zip(axes.ravel(), sines, "abcd"):
            _plot_joints(ax, logs[key], mine[key]["title"], letter)
        fig.suptitle(f"Sine trajectories, {controller} controller")
        fig.subplots_adjust(**_FOUR_AXES)
        fig.savefig(out / "sine.png", dpi=110)
        plt.close(fig)
    for key, name in (("square_0.5hz", "square"), ("walk_2s", "walk"), ("mismatch_0.5hz", "mismatch"),
                      ("stiff_mismatch_0.5hz", "stiff_mismatch")):
        if key in logs:
            fig, ax = plt.subplots(figsize=(9, 4.5))
            _plot_joints(ax, logs[key], f"{mine[key]['title']}, {controller}", None)
            fig.subplots_adjust(**_ONE_AXES)
            fig.savefig(out / f"{name}.png", dpi=110)
            plt.close(fig)
    if "walk_2s" in logs:
        log = logs["walk_2s"]
        keep = log.time_s >= 1.0
        ref = ankle_path_m(links, log["hip_ref_rad"][keep], log["knee_ref_rad"][keep])
        meas = ankle_path_m(links, log["hip_rad"][keep], log["knee_rad"][keep])
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(ref[:, 0], ref[:, 1], "r--", label="input")
        ax.plot(meas[:, 0], meas[:, 1], "b-", lw=1, label="measured")
        ax.set_xlabel("x (forward) [m]")
        ax.set_ylabel("y (up) [m]")
        ax.set_aspect("equal")
        ax.set_title(f"Ankle path, walk at 2 s cycle, {controller}")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "ankle.png", dpi=110)
        plt.close(fig)


def _overview_figure(summary: dict, folder: Path) -> None:
    """One overview: worst joint RMSE per test and controller."""
    plt = _pyplot()
    rows = summary["rows"]
    tests = summary["tests"]
    controllers = summary["controllers"]
    fig, ax = plt.subplots(figsize=(11, 4.5))
    width = 0.8 / len(controllers)
    drawn = 0
    for j, c in enumerate(controllers):
        vals = []
        for t in tests:
            r = _row(rows, t["key"], c)
            vals.append(1000 * max(r["rmse_hip_rad"], r["rmse_knee_rad"]) if r and "rmse_hip_rad" in r else np.nan)
        ax.bar(np.arange(len(tests)) + j * width, vals, width, label=c)
        drawn += int((np.asarray(vals) > 0).sum())  # log scale: positive bars only
    if not drawn:  # no session ran: no bar to draw (make_figures returns before; kept safe alone)
        plt.close(fig)
        return
    ax.set_xticks(np.arange(len(tests)) + 0.4 - width / 2, [t["title"] for t in tests], rotation=15)
    ax.set_ylabel("worst joint RMSE [mrad]")
    ax.set_yscale("log")
    ax.legend(ncol=3, fontsize=8)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    fig.savefig(folder / "rmse_by_controller.png", dpi=110)
    plt.close(fig)


def _plot_joints(ax, log, title: str, letter: str | None) -> None:
    t = log.time_s
    ax.plot(t, log["hip_ref_rad"], "r--", lw=1.2, label="input")
    ax.plot(t, log["hip_rad"], "b-", lw=0.9, label="measured")
    ax.plot(t, log["knee_ref_rad"], "r--", lw=1.2)
    ax.plot(t, log["knee_rad"], "b-", lw=0.9)
    ax.text(0.01, 0.97, "hip", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [rad] (hip th1 above, knee th2 below)")
    ax.set_title(f"({letter}) {title}" if letter else title, fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
