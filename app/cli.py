"""The ``airgait`` command line: the engineer's and researcher's entry point.

    airgait model --q 1.57 0.4 [--qd ..] [--qdd ..] [--force N] [--json]
    airgait params [--out FILE | --check FILE]
    airgait simulate --trajectory sine --frequency 0.5 --controller paper --out DIR
    airgait replay SESSION_DIR [--effects ...]
    airgait validate [--out DIR]

Every command takes ``--params FILE``. A bad input gets one line on stderr naming the problem
and exit status 2; a traceback means a bug.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from controller.model.facts import CONTROLLER_NAMES, flatten_validation_error

EXIT_USAGE = 2


class CliError(Exception):
    """A bad input: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _number(text: str, ok, requirement: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {requirement}, got {text}")
    return value


def _positive(text: str) -> float:
    return _number(text, lambda v: v > 0, "a positive number")


def _non_negative(text: str) -> float:
    return _number(text, lambda v: v >= 0, "zero or a positive number")


def _finite(text: str) -> float:
    return _number(text, lambda v: True, "a finite number")


def _params(path: str | None):
    from controller.model.params import ParameterError
    from controller.runtime.files import load_params

    try:
        return load_params(path)
    except ParameterError as error:
        raise CliError(str(error)) from None


# ----------------------------------------------------------------------------- model
def cmd_model(args: argparse.Namespace) -> int:
    from controller.model.orthosis import OrthosisModel

    model = OrthosisModel.from_params(_params(args.params))
    hip, knee = args.q
    if args.clinical:  # clinical flexion angles in, orthosis angles used
        hip, knee = math.pi / 2 - hip, knee
    qd = args.qd or (0.0, 0.0)
    qdd = args.qdd or (0.0, 0.0)
    if args.clinical:
        qd, qdd = (-qd[0], qd[1]), (-qdd[0], qdd[1])
    look = model.quick_look(hip, knee, *qd, *qdd, force_n=args.force)
    if args.json:
        print(json.dumps(look, indent=2))
        return 0
    p, t = look["posture"], look["torque"]
    print(f"posture  hip {p['hip_rad']:.4f} rad (flexion {math.degrees(p['hip_flexion_rad']):.1f} deg)   "
          f"knee {p['knee_rad']:.4f} rad (flexion {math.degrees(p['knee_flexion_rad']):.1f} deg)")
    print(f"ankle    x {p['ankle_position_m'][0]:+.4f} m  y {p['ankle_position_m'][1]:+.4f} m")
    print(f"torque   hip {t['tau_hip_nm']:+.3f} N m  knee {t['tau_knee_nm']:+.3f} N m (rigid body)   "
          f"with joint damping: hip {t['tau_hip_with_damping_nm']:+.3f}, knee {t['tau_knee_with_damping_nm']:+.3f}")
    force = look["muscles"][0]["force_n"]
    print(f"\n{'muscle':14s} {'length m':>9s} {'contr.':>7s} {'r_hip m':>8s} {'r_knee m':>8s} "
          f"{'F range N':>15s} {f'p@{force:g}N MPa':>12s}  status")
    for m in look["muscles"]:
        lo, hi = m["force_range_n"]
        print(f"{m['name']:14s} {m['length_m']:9.4f} {m['contraction']:7.4f} {m['moment_arm_hip_m']:+8.4f} "
              f"{m['moment_arm_knee_m']:+8.4f} {lo:7.1f}..{hi:6.1f} {m['pressure_mpa']:12.4f}  {m['pressure_status']}")
    return 0


# ---------------------------------------------------------------------------- params
def cmd_params(args: argparse.Namespace) -> int:
    from controller.model.params import default_params_text

    if args.check:
        params = _params(args.check)
        print(f"{args.check}: valid ({params.name})")
        return 0
    text = default_params_text()
    if args.out:
        out = Path(args.out)
        if out.exists() and not args.force:
            raise CliError(f"{out} exists; pass --force to overwrite it")
        out.write_text(text, encoding="utf-8")
        print(f"wrote the default parameters to {out}; edit it and pass --params {out}")
        return 0
    sys.stdout.write(text)
    return 0


# -------------------------------------------------------------------------- simulate
def _session_config(args: argparse.Namespace):
    from pydantic import ValidationError

    from controller.runtime.session import SessionConfig, TrajectorySpec

    try:
        spec = TrajectorySpec(
            kind=args.trajectory,
            frequency_hz=args.frequency if args.frequency is not None else (0.1 if args.trajectory != "recorded" else None),
            hip_mean_rad=args.hip_mean, hip_amplitude_rad=args.hip_amplitude,
            knee_mean_rad=args.knee_mean, knee_amplitude_rad=args.knee_amplitude,
            transition_s=args.transition, file=args.file, period_s=args.period,
        )
        return SessionConfig(
            trajectory=spec, controller=args.controller, lag_compensation=args.lag_compensation,
            base_force_n=args.base_force, rate_hz=args.rate, duration_s=args.duration, seed=args.seed,
            effects=args.effects or [], params_file=args.params, scale_to_fit=args.scale_to_fit, name=args.name,
        )
    except ValidationError as error:
        raise CliError(flatten_validation_error(error)[0]) from None


def cmd_simulate(args: argparse.Namespace) -> int:
    from controller.runtime.session import SessionError, run_session

    config = _session_config(args)
    params = _params(args.params)
    try:
        result = run_session(config, args.out, params=params)
    except SessionError as error:
        raise CliError(str(error)) from None
    m = result.metrics
    print(f"session   {result.session_id}  ({result.loop.ended}{': ' + result.loop.reason if result.loop.reason else ''})")
    print(f"log       {result.folder / 'log.csv'}")
    if m is not None:
        print(f"RMSE      hip {m.rmse_hip_rad:.4f} rad   knee {m.rmse_knee_rad:.4f} rad   (after {config.settle_s:g} s)")
        print(f"delay     hip {m.delay_hip_s * 1000:.0f} ms   knee {m.delay_knee_s * 1000:.0f} ms   (cross-correlation)")
        print(f"ankle     error RMSE {m.ankle_rmse_m * 1000:.1f} mm   max {m.ankle_max_m * 1000:.1f} mm   "
              f"deviation from the input path {m.ankle_path_deviation_m * 1000:.1f} mm")
        print(f"saturated {m.saturation_s:.2f} s ({100 * m.saturation_fraction:.1f} % of the time)")
    reach = result.extra_metrics.get("time_to_reach_s")
    if reach:
        print(f"reach     {reach['mean'] * 1000:.0f} ms mean time to reach the input ({reach['unreached']} transitions missed)")
    return 0 if result.loop.ended == "completed" else 1


# ---------------------------------------------------------------------------- replay
def cmd_replay(args: argparse.Namespace) -> int:
    from controller.sim.effects import EffectError, parse_effects
    from controller.runtime.logs import LogError, read_log
    from controller.analysis.replay import replay_log

    params = _params(args.params)
    try:
        log = read_log(args.session)
        effects = parse_effects(args.effects or [])
    except (LogError, EffectError) as error:
        raise CliError(str(error)) from None
    result = replay_log(log, params, [effects])
    r = result.rmse_rad[0]
    print(f"replayed  {len(log)} commands of {log.path} open loop on the simulator"
          f"{' with ' + ', '.join(e.spec() for e in effects) if effects else ''}")
    print(f"RMSE      simulated vs logged: hip {r[0]:.4f} rad   knee {r[1]:.4f} rad")
    return 0


# -------------------------------------------------------------------------- validate
def cmd_validate(args: argparse.Namespace) -> int:
    from controller.analysis.validation import run_validation

    _params(args.params)
    summary = run_validation(args.out, params_file=args.params, seed=args.seed, workers=args.workers,
                             figures=not args.no_figures)
    print(f"validation: {len(summary['rows'])} sessions, {summary['simulated_s']:.0f} s simulated in "
          f"{summary['simulation_wall_s']:.1f} s; table {Path(args.out) / 'validation.md'}")
    for v in summary["verdicts"]:
        print(f"  [{'agrees ' if v['agrees'] else 'DIFFERS'}] {v['statement']}: {v['measured']}")
    print("\nworst joint RMSE [mrad]:")
    header = f"  {'test':30s}" + "".join(f"{c:>16s}" for c in summary["controllers"])
    print(header)
    for t in summary["tests"]:
        cells = []
        for c in summary["controllers"]:
            r = next((r for r in summary["rows"] if r["test"] == t["key"] and r["controller"] == c), None)
            cells.append(f"{1000 * max(r['rmse_hip_rad'], r['rmse_knee_rad']):16.1f}" if r and "rmse_hip_rad" in r
                         else f"{(r['ended'] if r else '-'):>16s}")
        print(f"  {t['title']:30s}" + "".join(cells))
    return 0


# ----------------------------------------------------------------------------- main
# Commands that live in modules of their own: each module has ``register(sub, with_params)``,
# which adds its sub-parser(s) and sets ``func``. Their imports at module level stay light (the
# heavy ones go inside the handlers), so that ``airgait --help`` stays fast.
COMMAND_MODULES: tuple[str, ...] = ("app.diagnose_cli",)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="airgait", description="AIRGAIT control studio: model, controllers and simulator.")
    parser.add_argument("--version", action="version", version="airgait 0.1.0")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def with_params(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--params", metavar="FILE", help="orthosis parameter file (TOML); default: built-in")
        return p

    p = with_params(sub.add_parser("model", help="torques and muscle geometry at one posture"))
    p.add_argument("--q", nargs=2, type=_finite, required=True, metavar=("HIP", "KNEE"), help="angles [rad]")
    p.add_argument("--qd", nargs=2, type=_finite, metavar=("HIP", "KNEE"), help="velocities [rad/s]")
    p.add_argument("--qdd", nargs=2, type=_finite, metavar=("HIP", "KNEE"), help="accelerations [rad/s^2]")
    p.add_argument("--force", type=_non_negative, help="muscle force for the pressure column [N] (default: base force)")
    p.add_argument("--clinical", action="store_true", help="angles are clinical flexion (hip flexion = pi/2 - th1)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_model)

    p = with_params(sub.add_parser("params", help="print, copy or check a parameter file"))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--out", metavar="FILE", help="write the default parameter file here, to edit")
    g.add_argument("--check", metavar="FILE", help="validate a parameter file")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    p.set_defaults(func=cmd_params)

    p = with_params(sub.add_parser("simulate", help="run one session on the simulator"))
    p.add_argument("--trajectory", choices=("sine", "square", "recorded"), default="sine")
    p.add_argument("--frequency", type=_positive, metavar="HZ", help="sine/square frequency (default 0.1)")
    p.add_argument("--file", metavar="CSV", help="recorded: motion-lab export (default: the shipped walk)")
    p.add_argument("--period", type=_positive, metavar="S", help="recorded: cycle period of the replay")
    p.add_argument("--hip-mean", type=_finite, default=1.57, metavar="RAD")
    p.add_argument("--hip-amplitude", type=_non_negative, default=0.4, metavar="RAD")
    p.add_argument("--knee-mean", type=_finite, default=0.4, metavar="RAD")
    p.add_argument("--knee-amplitude", type=_non_negative, default=0.4, metavar="RAD")
    p.add_argument("--transition", type=_positive, default=0.5, metavar="S", help="square: transition time")
    p.add_argument("--duration", type=_positive, default=20.0, metavar="S")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default="paper")
    p.add_argument("--lag-compensation", action="store_true", help="invert the regulators' known lag")
    p.add_argument("--base-force", type=_non_negative, metavar="N", help="co-contraction force R (default 60)")
    p.add_argument("--rate", type=_positive, metavar="HZ", help="control rate (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--effects", nargs="+", metavar="EFFECT", help="rig effects, cause[:where]=value")
    p.add_argument("--scale-to-fit", action="store_true", help="shrink an infeasible trajectory instead of refusing it")
    p.add_argument("--name", help="session folder name (default: time and kind)")
    p.add_argument("--out", required=True, metavar="DIR", help="sessions folder")
    p.set_defaults(func=cmd_simulate)

    p = with_params(sub.add_parser("replay", help="replay a session's commands open loop on the simulator"))
    p.add_argument("session", metavar="SESSION", help="session folder or log.csv")
    p.add_argument("--effects", nargs="+", metavar="EFFECT", help="rig effects, cause[:where]=value")
    p.set_defaults(func=cmd_replay)

    p = with_params(sub.add_parser("validate", help="the paper's section 5 on the simulator"))
    p.add_argument("--out", default="sessions/validation", metavar="DIR")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=cmd_validate)

    import importlib

    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub, with_params)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except CliError as error:
        print(f"airgait {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("airgait: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
