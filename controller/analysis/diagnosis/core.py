"""The diagnosis of one log: replay, residuals, candidate causes, selection, verdict (numbers only).

:func:`diagnose` takes the log's arrays and the nominal parameters and returns a
:class:`Diagnosis` (plain data, JSON-ready through :meth:`Diagnosis.as_dict`). It reads and writes
no files; controller/analysis/diagnosis/report.py writes the report.

Method (docs/diagnosis.md):

1. The log is checked (rate, gaps, excitation); the first seconds are left out of every judgement
   (a transient from a state the log does not record); the rest is split into a training part and
   a held-out part (the last 40 %).
2. Residual-torque regression (regression.py) fits every catalogue cause, and pairs of the best,
   on the training part of the measured motion, and ranks them on the held-out part.
3. One batched replay of the logged commands (controller/sim/plant.py) through the nominal model
   and the best candidates (each at its estimate and at +-10 %) gives the angles each model
   predicts; the estimate is refined on the training part, the gain judged on the held-out part.
4. Selection prefers the simplest set: a pair only when its second cause removes a real part of
   what the single one leaves. The verdict compares what remains with the sensor noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from controller.model.dynamics import LegDynamics
from controller.model.facts import HANGING_POSTURE_RAD, JOINT_NAMES, MUSCLE_NAMES
from controller.model.geometry import MuscleGeometry
from controller.model.pam import PamModel
from controller.model.params import OrthosisParams
from controller.sim.effects import Effect, ESTIMATE_KEYS, make_effect
from controller.sim.plant import BatchPlant, Plant, PlantModel

from controller.analysis.diagnosis import regression as rg
from controller.analysis.diagnosis.residuals import characterize, noise_rad, systematic_rad

SETTLE_S = 2.0  # left out at the start: the transient from an unrecorded initial state
# The replay starts from the measured state this long before the part it is judged on (its own
# transient, from a state measured only approximately, dies out) and plays this much of the
# training part before the held-out one (where the estimates are refined).
REPLAY_LEAD_S = 3.0
REPLAY_TRAIN_S = 6.0
HELD_OUT_FRACTION = 0.4
HELD_OUT_MAX_S = 20.0  # a long log's held-out part stops growing (the replay's cost grows with it)
MIN_DURATION_S = 8.0
# A discrepancy is real when the systematic residual exceeds the sensor noise on some joint.
NOISE_MULTIPLE = 1.0
ABS_FLOOR_RAD = 0.5e-3
# "Explained": what remains is within the noise, or a small part (this fraction) of what the
# nominal model missed (the estimates carry error too).
REMAINDER_FRACTION = 0.08
PARTLY_GAIN = 0.3  # below this held-out gain nothing is a finding
PAIR_MIN_EXTRA_GAIN = 0.35  # a second cause must remove this part of what the first leaves
MAX_EXTRA_REPLAYS = 2
REPLAY_PAIRS_WITH_LEAD = 3
REFINE_STEP = 0.1  # the sensitivity step: a tenth of the estimated change from nominal
REFINE_LIMIT = 0.5  # a refinement moves an estimate by at most half its change from nominal
REFINED_SETS = 3
AMBIGUOUS_RATIO = 1.15  # two sets whose held-out RMSE is within this ratio explain equally well

# What separates two causes that explain a log equally well.
_SEPARATE = {
    frozenset({"extra_mass", "passive_stiffness"}):
        "a second frequency or a recorded walk: a mass's torque grows with the acceleration and follows "
        "cos(angle), a spring's does not",
    frozenset({"muscle_weakness"}):
        "a run with another co-contraction (base force) or a pressure step on one muscle at a time",
    frozenset({"pneumatic_lag", "pneumatic_delay"}):
        "a pressure step with the regulator output measured (p_meas): a delay shows a flat start, a lag an "
        "exponential one",
    frozenset({"coulomb_friction", "hysteresis"}):
        "a slow sine with and without co-contraction: muscle hysteresis scales with the muscles that move, "
        "joint friction does not",
    frozenset({"coulomb_friction", "viscous_friction"}):
        "sines at two speeds: Coulomb friction does not grow with speed, viscous friction does",
}


class DiagnosisError(ValueError):
    """A log the diagnosis cannot use; the message says why in one line."""


@dataclass
class LogData:
    time_s: np.ndarray
    angles_rad: np.ndarray  # (N, 2) measured hip, knee
    ref_rad: np.ndarray  # (N, 2)
    commands_mpa: np.ndarray  # (N, 6)
    measured_pressure_mpa: np.ndarray | None
    notes: list[str] = field(default_factory=list)

    @property
    def period_s(self) -> float:
        return float(np.median(np.diff(self.time_s)))


def check_log(time_s, angles_rad, ref_rad, commands_mpa, measured_pressure_mpa=None) -> LogData:
    """Validate a log's arrays; keep the longest evenly sampled stretch. Raises DiagnosisError."""
    t = np.asarray(time_s, dtype=float)
    y = np.asarray(angles_rad, dtype=float)
    ref = np.asarray(ref_rad, dtype=float)
    cmd = np.asarray(commands_mpa, dtype=float)
    pm = None if measured_pressure_mpa is None else np.asarray(measured_pressure_mpa, dtype=float)
    notes: list[str] = []
    if len(t) < 10:
        raise DiagnosisError(f"the log has {len(t)} rows: too short to diagnose (needs >= {MIN_DURATION_S:g} s)")
    bad = ~(np.isfinite(t) & np.all(np.isfinite(y), 1) & np.all(np.isfinite(cmd), 1))
    if np.any(bad):
        raise DiagnosisError(f"the log has NaN or infinite values in {int(bad.sum())} row(s) of time, angles or "
                             f"commands (first at row {int(np.argmax(bad))})")
    dt = np.diff(t)
    if np.any(dt <= 0):
        raise DiagnosisError(f"time_s does not increase at row {int(np.argmax(dt <= 0)) + 1}")
    period = float(np.median(dt))
    uneven = np.abs(dt - period) > 0.05 * period
    if np.any(uneven):
        # Split at the gaps and jitter; keep the longest evenly sampled stretch.
        cuts = np.flatnonzero(uneven)
        starts = np.concatenate([[0], cuts + 1])
        stops = np.concatenate([cuts + 1, [len(t)]])
        k = int(np.argmax(stops - starts))
        a, b = int(starts[k]), int(stops[k])
        if (b - a) * period < MIN_DURATION_S:
            raise DiagnosisError(
                f"the log's rate is not uniform ({int(uneven.sum())} uneven step(s), e.g. {dt[cuts[0]]:.4f} s at row "
                f"{int(cuts[0]) + 1} against a {period:.4f} s period) and no even stretch lasts {MIN_DURATION_S:g} s")
        notes.append(f"rows {a}..{b - 1} used: the log has {int(uneven.sum())} gap(s) or uneven step(s) "
                     f"(the longest evenly sampled stretch, {(b - a) * period:.1f} s)")
        t, y, ref, cmd = t[a:b], y[a:b], ref[a:b], cmd[a:b]
        pm = None if pm is None else pm[a:b]
    duration = t[-1] - t[0]
    if duration < MIN_DURATION_S + SETTLE_S:
        raise DiagnosisError(f"the log lasts {duration:.1f} s; the diagnosis needs at least "
                             f"{MIN_DURATION_S + SETTLE_S:g} s ({SETTLE_S:g} s settling + {MIN_DURATION_S:g} s)")
    if pm is not None and not np.all(np.isfinite(pm)):
        pm = None
        notes.append("measured pressures ignored: they hold NaN")
    return LogData(t - t[0], y, ref, cmd, pm, notes)


def check_session_log(log) -> LogData:
    """:func:`check_log` of a session log read back (controller.runtime.logs.SessionLog)."""
    return check_log(log.time_s, np.stack([log["hip_rad"], log["knee_rad"]], 1),
                     np.stack([log["hip_ref_rad"], log["knee_ref_rad"]], 1), log.commands_mpa,
                     log.measured_pressures_mpa)


@dataclass
class Finding:
    cause: str
    where: str
    estimate: dict
    gain_percent: float

    def effect(self) -> Effect:
        return make_effect(self.cause, self.where, float(next(iter(self.estimate.values()))))

    def as_dict(self) -> dict:
        return {"cause": self.cause, "where": self.where, "estimate": self.estimate,
                "gain_percent": round(self.gain_percent, 2)}


@dataclass
class Diagnosis:
    verdict: str
    findings: list[Finding]
    rmse_nominal_rad: dict
    rmse_extended_rad: dict
    sentence: str
    noise_rad: dict
    systematic_nominal_rad: dict
    systematic_extended_rad: dict
    residual: dict  # characterization of the nominal residual (held-out + training)
    remaining: dict  # characterization of what the extended model leaves
    candidates: list[dict]  # table: every candidate set tried
    ambiguity: list[dict]
    notes: list[str]
    split: dict
    timing_s: dict
    series: dict  # arrays for the report: time, measured, nominal, extended

    def effects(self) -> list[Effect]:
        return [f.effect() for f in self.findings]

    def as_dict(self) -> dict:
        return {
            "format": "airgait-diagnosis/1",
            "verdict": self.verdict,
            "findings": [f.as_dict() for f in self.findings],
            "rmse_nominal_rad": self.rmse_nominal_rad,
            "rmse_extended_rad": self.rmse_extended_rad,
            "summary": self.sentence,
            "noise_rad": self.noise_rad,
            "systematic_nominal_rad": self.systematic_nominal_rad,
            "systematic_extended_rad": self.systematic_extended_rad,
            "residual": self.residual,
            "remaining_residual": self.remaining,
            "ambiguity": self.ambiguity,
            "candidates": self.candidates,
            "notes": self.notes,
            "split": self.split,
            "timing_s": self.timing_s,
        }


def _round_estimate(cause: str, value: float) -> float:
    return float(f"{value:.4g}")


def _effects_for(fit: rg.Fit, thetas) -> tuple[Effect, ...]:
    out = []
    for c, v in zip(fit.candidates, thetas):
        lo, hi = c.bounds
        v = min(max(float(v), lo), hi)
        if c.cause == "supply_limit":
            v = min(v, c.nominal)
        out.append(make_effect(c.cause, c.where, v))
    return tuple(out)


def _is_null(fit: rg.Fit) -> bool:
    return all(abs(t - c.nominal) <= 1e-9 * max(1.0, abs(c.nominal)) for c, t in zip(fit.candidates, fit.thetas))


def diagnose(data: LogData, params: OrthosisParams, progress: Callable[[str], None] | None = None,
             replay_top: int = 4) -> Diagnosis:
    import time as _time

    say = progress or (lambda _msg: None)
    clock = {"start": _time.perf_counter()}
    t, y, cmd = data.time_s, data.angles_rad, data.commands_mpa
    period = data.period_s
    rate = 1.0 / period
    n = len(t)
    dyn = LegDynamics.from_params(params)
    geo = MuscleGeometry.from_params(params)
    pam = PamModel.from_params(params)
    base_model = PlantModel.build(params)
    nominal = {"time_constant_s": np.asarray(base_model.time_constant_s), "dead_time_s": np.asarray(base_model.dead_time_s),
               "supply_mpa": float(base_model.supply_mpa), "damping": np.asarray(base_model.damping_nms_per_rad)}
    # Parts: settle | training | held-out; the smoothing's edge rows out of every part.
    edge = rg.smoothing_window(rate)
    settle = t >= SETTLE_S
    split_t = t[-1] - min(HELD_OUT_FRACTION * (t[-1] - SETTLE_S), HELD_OUT_MAX_S)
    inner = np.zeros(n, dtype=bool)
    inner[edge:n - edge] = True
    train = settle & (t < split_t) & inner
    held = (t >= split_t) & inner
    sigma = np.array([noise_rad(y[:, j]) for j in range(2)])
    sigma_floor = np.maximum(sigma, 1e-4)
    # Excitation: the leg must move well beyond the noise, the commands must vary.
    motion_span = np.ptp(y[settle], axis=0)
    if np.max(motion_span) < 20 * np.max(sigma_floor) or np.max(np.ptp(cmd[settle], axis=0)) < 0.01:
        raise DiagnosisError(
            f"too little excitation: the joints move {1e3 * motion_span[0]:.1f} / {1e3 * motion_span[1]:.1f} mrad "
            f"(hip / knee) against {1e3 * np.max(sigma):.1f} mrad sensor noise and the commands span "
            f"{np.max(np.ptp(cmd[settle], axis=0)):.3f} MPa: nothing to diagnose")

    # ---- residual-torque regression
    say("regression: fitting the candidate causes on the measured motion")
    motion = rg.motion_from_angles(y, rate, dyn, geo)
    p0 = None if data.measured_pressure_mpa is None else data.measured_pressure_mpa[0]
    stride = max(1, int(round(rate / rg.FIT_RATE_HZ)))
    sparse = (np.arange(n) % stride) == 0
    prob = rg.build_problem(motion, cmd, period, pam, nominal, train & sparse, held & sparse, p0)

    def residual_at(j, theta, rows):
        shift = np.zeros(2)
        shift[j] = theta
        m2 = rg.motion_from_state(motion.q[rows] - shift, motion.qd[rows], motion.qdd[rows], dyn, geo)
        p = rg.regulator_pressure(cmd, period, nominal["time_constant_s"], nominal["dead_time_s"],
                                  nominal["supply_mpa"], p0)[rows]
        f = pam.force_array(p, m2.contraction)
        tau = np.stack([np.sum(m2.arm_hip_m * f, 1), np.sum(m2.arm_knee_m * f, 1)], 1)
        return tau - nominal["damping"] * m2.qd - m2.id_nm

    rg.add_offset_candidates(prob, residual_at)
    singles, pairs, nom_tr, nom_ho = rg.screen(prob)
    clock["regression"] = _time.perf_counter()

    # ---- batched replay: nominal and the best candidate sets
    say("replay: the nominal model and the best candidates through the simulator")
    sets: list[tuple[str, rg.Fit | None, tuple[Effect, ...]]] = [("nominal", None, ())]
    # A dead time or a sensor offset needs a replay of its own (other commands, another start):
    # at most MAX_EXTRA_REPLAYS of those, the best ranked; the rest share one batched replay.
    extra = 0

    def own_replay(f: rg.Fit) -> bool:
        return any(c.cause in ("pneumatic_delay", "sensor_offset") for c in f.candidates)

    chosen_fits, chosen_pairs = [], []
    for f in [f for f in singles if not _is_null(f) and f.held_sse < nom_ho]:
        if len(chosen_fits) >= replay_top:
            break
        if own_replay(f):
            if extra >= MAX_EXTRA_REPLAYS:
                continue
            extra += 1
        chosen_fits.append(f)
    lead = chosen_fits[0].candidates[0].name if chosen_fits else None
    with_lead = [f for f in pairs if lead in f.names]
    others = [f for f in pairs if lead not in f.names]
    # Pairs with the leading single (a second fault behind the first) and the best other pair.
    ranked = with_lead[:REPLAY_PAIRS_WITH_LEAD] + others[:1]
    for f in [f for f in ranked if not _is_null(f) and f.held_sse < nom_ho]:
        if own_replay(f):
            if extra >= MAX_EXTRA_REPLAYS + 1:
                continue
            extra += 1
        chosen_pairs.append(f)
    start = int(np.searchsorted(t, max(SETTLE_S, split_t - REPLAY_LEAD_S - REPLAY_TRAIN_S)))
    lead_end = t[start] + REPLAY_LEAD_S
    train_r = train & (t >= lead_end)
    if not np.any(train_r):
        train_r = train
    # Round 1: each set at its regression estimate and, per refinable member, one step away (the
    # replay's sensitivity to it); round 2: the best sets at their Gauss-Newton refinement.
    chosen = chosen_fits + chosen_pairs
    # The nominal model first: when it explains the data to the noise, no candidate is replayed.
    err = {"nominal": _replay(params, sets, data, period, motion, start)["nominal"] - y}
    sets = []
    nominal_sys = systematic_rad(np.sqrt(np.mean(err["nominal"][held] ** 2, axis=0)), sigma)
    if not np.any(nominal_sys > np.maximum(NOISE_MULTIPLE * sigma, ABS_FLOOR_RAD)):
        chosen = []
    steps: dict[int, list[tuple[int, float]]] = {}
    for k, f in enumerate(chosen):
        sets.append((f"set{k}", f, _effects_for(f, f.thetas)))
        steps[k] = []
        if own_replay(f):
            continue
        for i, (c, th) in enumerate(zip(f.candidates, f.thetas)):
            h = REFINE_STEP * (th - c.nominal)
            if abs(h) < 1e-9:
                continue
            thetas = list(f.thetas)
            thetas[i] = th + h
            sets.append((f"set{k}/{i}", f, _effects_for(f, thetas)))
            steps[k].append((i, h))
    sims = _replay(params, sets, data, period, motion, start) if sets else {}
    err.update({name: sim - y for name, sim in sims.items()})  # (N, 2) simulated sensor minus measured

    def total(name, rows):
        return float(np.sqrt(np.mean(err[name][rows] ** 2)))

    refined = []
    for k, f in enumerate(chosen):
        base = err[f"set{k}"][train_r].ravel()
        thetas = list(f.thetas)
        if steps[k]:
            jac = np.stack([(err[f"set{k}/{i}"][train_r].ravel() - base) / h for i, h in steps[k]], axis=1)
            delta, *_ = np.linalg.lstsq(jac, -base, rcond=None)
            for (i, h), d in zip(steps[k], delta):
                span = abs(thetas[i] - f.candidates[i].nominal)
                thetas[i] = float(np.clip(thetas[i] + d, thetas[i] - REFINE_LIMIT * span, thetas[i] + REFINE_LIMIT * span))
            predicted = float(np.sqrt(np.mean((base + jac @ delta) ** 2)))
        else:
            predicted = total(f"set{k}", train_r)
        refined.append((predicted, k, thetas))
    refined.sort(key=lambda r: r[0])
    finals = {f"final{k}": th for _p, k, th in refined[:REFINED_SETS] if steps[k]}
    if finals:
        second = [(name, chosen[int(name[5:])], _effects_for(chosen[int(name[5:])], th)) for name, th in finals.items()]
        sims2 = _replay(params, second, data, period, motion, start)
        err.update({name: sim - y for name, sim in sims2.items()})
    clock["replay"] = _time.perf_counter()

    def rmse(name, rows):
        return np.sqrt(np.mean(err[name][rows] ** 2, axis=0))

    def sysm(name, rows):
        return systematic_rad(rmse(name, rows), sigma)

    nom_held = rmse("nominal", held)
    nom_sys = sysm("nominal", held)
    threshold = np.maximum(NOISE_MULTIPLE * sigma, ABS_FLOOR_RAD)
    rows_report = (t >= lead_end) & inner
    residual_info = characterize(err["nominal"], y, data.ref_rad, motion, sigma, rows_report, rate, dyn)

    table: list[dict] = []
    replayed: list[dict] = []
    for k, f in enumerate(chosen):
        options = [(f"set{k}", list(f.thetas))]
        if f"final{k}" in finals:
            options.append((f"final{k}", finals[f"final{k}"]))
        # the better on the training part; the held-out part judges it
        name, thetas = min(options, key=lambda o: total(o[0], train_r))
        replayed.append({"fit": f, "name": name, "thetas": thetas, "held": total(name, held),
                         "train": total(name, train_r)})
    nominal_total = total("nominal", held)
    for f in singles + pairs:
        entry = {"causes": [{"cause": c.cause, "where": c.where, "estimate": {c.key: _round_estimate(c.cause, th)}}
                            for c, th in zip(f.candidates, f.thetas)],
                 "regression_gain_percent": round(100.0 * (1.0 - math.sqrt(f.held_sse / nom_ho)) if nom_ho > 0 else 0.0, 2)}
        for r in replayed:
            if r["fit"] is f and nominal_total > 0:
                entry["replay_gain_percent"] = round(100.0 * (1.0 - r["held"] / nominal_total), 2)
                entry["held_out_rmse_rad"] = r["held"]
        table.append(entry)
    table.sort(key=lambda e: -e.get("replay_gain_percent", -1e9 + e["regression_gain_percent"]))

    # ---- selection and verdict
    discrepancy = bool(np.any(nom_sys > threshold))
    findings: list[Finding] = []
    ambiguity: list[dict] = []
    ext_name = "nominal"
    if discrepancy and replayed:
        singles_r = sorted([r for r in replayed if len(r["fit"].candidates) == 1], key=lambda r: r["held"])
        pairs_r = sorted([r for r in replayed if len(r["fit"].candidates) == 2], key=lambda r: r["held"])
        best = singles_r[0] if singles_r else pairs_r[0]
        if pairs_r and singles_r:
            p = pairs_r[0]
            # what the best single leaves above the noise, and what the pair removes of it
            left_single = float(np.sqrt(np.mean(sysm(best["name"], held) ** 2)))
            left_pair = float(np.sqrt(np.mean(sysm(p["name"], held) ** 2)))
            noise_part = float(np.sqrt(np.mean(threshold ** 2)))
            if left_single > noise_part and left_pair < (1.0 - PAIR_MIN_EXTRA_GAIN) * left_single:
                best = p
        gain = 1.0 - best["held"] / nominal_total
        if gain >= PARTLY_GAIN:
            ext_name = best["name"]
            fit = best["fit"]
            effects = _effects_for(fit, best["thetas"])
            # each finding's own gain: the set without it
            for i, e in enumerate(effects):
                own = gain if len(effects) == 1 else _own_gain(i, fit, best, err, held, nominal_total, pairs_r, singles_r)
                findings.append(Finding(e.cause, e.where, {e.estimate_key: _round_estimate(e.cause, e.value)},
                                        100.0 * own))
            findings.sort(key=lambda f: -f.gain_percent)
            # equally good alternatives
            listed: list[set] = []
            for r in sorted(singles_r + pairs_r, key=lambda r: (len(r["fit"].candidates), r["held"])):
                mine, chosen_names = set(r["fit"].names), set(best["fit"].names)
                if mine <= chosen_names or chosen_names <= mine or any(x <= mine for x in listed):
                    continue  # the chosen set itself, more of it, or an alternative already named
                if r["held"] <= AMBIGUOUS_RATIO * best["held"]:
                    listed.append(mine)
                    causes = {c.cause for c in r["fit"].candidates} | {c.cause for c in fit.candidates}
                    ambiguity.append({
                        "alternative": [{"cause": c.cause, "where": c.where, "estimate": {c.key: _round_estimate(c.cause, th)}}
                                        for c, th in zip(r["fit"].candidates, r["thetas"])],
                        "held_out_rmse_rad": r["held"],
                        "chosen_held_out_rmse_rad": best["held"],
                        "experiment": _experiment(causes),
                    })
    ext_held = rmse(ext_name, held)
    ext_sys = sysm(ext_name, held)
    remaining = characterize(err[ext_name], y, data.ref_rad, motion, sigma, held, rate, dyn)
    if not discrepancy:
        verdict = "no_discrepancy"
    elif not findings:
        verdict = "unexplained"
    else:
        allowed = np.maximum(threshold, REMAINDER_FRACTION * nom_sys)
        verdict = "explained" if np.all(ext_sys <= allowed) else "partly_explained"
    sentence = _sentence(verdict, findings, nom_held, ext_held, sigma, residual_info, remaining, ambiguity)
    clock["end"] = _time.perf_counter()
    j = {k: v for k, v in zip(JOINT_NAMES, (0, 1))}
    series = {"replay_from_s": float(t[start]), "time_s": t, "measured_rad": y, "nominal_rad": err["nominal"] + y, "extended_rad": err[ext_name] + y,
              "ref_rad": data.ref_rad, "held": held, "train": train}
    return Diagnosis(
        verdict=verdict,
        findings=findings,
        rmse_nominal_rad={jn: float(nom_held[i]) for jn, i in j.items()},
        rmse_extended_rad={jn: float(ext_held[i]) for jn, i in j.items()},
        sentence=sentence,
        noise_rad={jn: float(sigma[i]) for jn, i in j.items()},
        systematic_nominal_rad={jn: float(nom_sys[i]) for jn, i in j.items()},
        systematic_extended_rad={jn: float(ext_sys[i]) for jn, i in j.items()},
        residual=residual_info,
        remaining=remaining,
        candidates=table,
        ambiguity=ambiguity,
        notes=list(data.notes),
        split={"settle_s": SETTLE_S, "held_out_from_s": float(split_t), "end_s": float(t[-1]),
               "train_rows": int(train.sum()), "held_out_rows": int(held.sum())},
        timing_s={"regression": clock["regression"] - clock["start"], "replay": clock["replay"] - clock["regression"],
                  "total": clock["end"] - clock["start"], "candidate_fits": len(singles) + len(pairs),
                  "replayed_variants": len(err)},
        series=series,
    )


def _own_gain(i, fit, best, err, held, nominal_total, pairs_r, singles_r) -> float:
    """Held-out gain of finding i in a pair: the pair's gain minus that of the other cause alone."""
    other = fit.candidates[1 - i].name
    alone = [r for r in singles_r if r["fit"].names == (other,)]
    pair_gain = 1.0 - best["held"] / nominal_total
    if alone:
        return max(pair_gain - (1.0 - alone[0]["held"] / nominal_total), 0.0)
    return pair_gain / 2.0


def _experiment(causes: set[str]) -> str:
    for key, text in _SEPARATE.items():
        if key <= causes:
            return text
    return ("a run with another trajectory (a second frequency, a square or a walk) that excites the two "
            "causes differently")


def _replay(params, sets, data: LogData, period: float, motion: rg.Motion, start: int) -> dict[str, np.ndarray]:
    """Replay every set of effects under the log's commands from row ``start`` on (batched).

    The replay starts from the measured state there (smoothed posture and velocity; regulator
    outputs measured, or the regulator model's), minus a variant's sensor offset. A dead time is
    played as the equivalent commands of the exact regulator discretization (one command
    sequence per dead time), so that every group runs the plant's fast path. Rows before
    ``start`` are NaN."""
    out: dict[str, np.ndarray] = {}
    groups: dict[tuple, list] = {}
    n = len(data.time_s)
    for name, _fit, effects in sets:
        model = PlantModel.build(params, effects)
        dead = tuple(float(d) for d in model.dead_time_s)
        tau = tuple(float(x) for x in model.time_constant_s) if any(dead) else ()
        groups.setdefault((dead, tau, tuple(model.sensor_offset_rad)), []).append((name, effects))
    cmd = data.commands_mpa
    for (dead, tau, offset), members in groups.items():
        if any(dead):
            tau_all = np.asarray(tau)
            equivalent = rg.equivalent_commands(cmd, period, tau_all, np.asarray(dead))
            commands = equivalent[start:]
            members = [(nm, tuple(effects) + (make_effect("pneumatic_delay", "all", 0.0),)) for nm, effects in members]
        else:
            tau_all = np.asarray(PlantModel.build(params).time_constant_s)
            commands = cmd[start:]
        if data.measured_pressure_mpa is not None:
            p0 = data.measured_pressure_mpa[start]
        else:
            p0 = rg.regulator_pressure(cmd, period, tau_all, np.asarray(dead))[start]
        models = [PlantModel.build(params, effects) for _n, effects in members]
        q = motion.q[start] - np.asarray(offset)
        qd = motion.qd[start]
        sensors = replay_models(models, commands, period, (float(q[0]), float(q[1]), float(qd[0]), float(qd[1])), p0)
        for b, (name, _effects) in enumerate(members):
            sim = np.full((n, 2), np.nan)
            sim[start:] = sensors[b]
            out[name] = sim
    return out


# From this many variants in a group on, the batched plant replays them (all of them together).
# With the compiled kernel (controller/sim/kernel.py) the batch costs about what one scalar Plant
# costs for one variant and half of it per variant from two on (benchmarks/bench_diagnosis.py);
# the plain-Python fallback runs the same kernel either way. The scalar path stays as the
# cross-check: tests/test_diagnosis.py holds the two equal to 1e-9.
BATCH_MIN_VARIANTS = 1


def replay_models(models, commands: np.ndarray, period: float, state, p0, batched: bool | None = None) -> np.ndarray:
    """Sensor angles without noise (true + offset), (B, N, 2), of each model under ``commands``
    (N, 6), all from one state (hip_rad, knee_rad, hip_rad_s, knee_rad_s) and regulator outputs.
    ``batched`` chooses the path (default: by :data:`BATCH_MIN_VARIANTS`)."""
    n = len(commands)
    if batched is None:
        batched = len(models) >= BATCH_MIN_VARIANTS
    if batched:
        res = BatchPlant(PlantModel.stack(models), period).replay(commands, *state, pressure_mpa=p0)
        return np.stack([res.hip_sensor_rad, res.knee_sensor_rad], axis=-1)
    out = np.empty((len(models), n, 2))
    rows = commands.tolist()
    for b, model in enumerate(models):
        plant = Plant(model, period)
        plant.reset(*state, pressure_mpa=p0)
        o1, o2 = model.sensor_offset_rad
        st = plant.state
        res = out[b]
        for k in range(n):
            res[k, 0] = st.hip_rad + o1
            res[k, 1] = st.knee_rad + o2
            plant.command(rows[k])
            plant.advance_to((k + 1) * period)
            st = plant.state
    return out


def _fmt_mrad(x: float) -> str:
    return f"{1e3 * x:.1f} mrad"


def _sentence(verdict, findings, nom, ext, sigma, residual, remaining, ambiguity) -> str:
    noise = f"sensor noise {1e3 * sigma[0]:.1f} / {1e3 * sigma[1]:.1f} mrad"
    if verdict == "no_discrepancy":
        return (f"No discrepancy: the nominal model reproduces the held-out data to the noise "
                f"(RMSE {1e3 * nom[0]:.1f} / {1e3 * nom[1]:.1f} mrad hip / knee, {noise}).")
    causes = ", ".join(f"{f.cause} ({f.where}, {next(iter(f.estimate))} = {next(iter(f.estimate.values())):g})"
                       for f in findings)
    gains = (f"held-out RMSE {1e3 * nom[0]:.1f} / {1e3 * nom[1]:.1f} -> {1e3 * ext[0]:.1f} / {1e3 * ext[1]:.1f} mrad "
             f"(hip / knee; {noise})")
    amb = ""
    if ambiguity:
        alt = ", ".join(" + ".join(f"{c['cause']} ({c['where']})" for c in a["alternative"]) for a in ambiguity[:2])
        amb = f" Equally good: {alt}; to separate them: {ambiguity[0]['experiment']}."
    if verdict == "explained":
        return f"Explained by {causes}: {gains}.{amb}"
    if verdict == "partly_explained":
        return f"Partly explained by {causes}: {gains}; what remains: {remaining['description']}.{amb}"
    return f"Unexplained: no candidate removes the residual; {residual['description']} ({noise})."
