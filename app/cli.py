"""The ``airgait`` command line: the engineer's and researcher's entry point.

    airgait model --q 1.57 0.4 [--qd ..] [--qdd ..] [--force N] [--json]
    airgait params [--out FILE | --check FILE]
    airgait simulate --trajectory sine --frequency 0.5 --controller paper --out DIR
    airgait replay SESSION_DIR [--effects ...]
    airgait validate [--out DIR]

Every command takes ``--params FILE``. One error boundary (:func:`run_command`) wraps every
command, the ones defined here and the ones of ``COMMAND_MODULES``: an expected failure (a bad
flag or file, an unreadable or unwritable path, text that is not UTF-8, a refused trajectory, an
interrupt) is one line on stderr naming the file or field and the reason, exit status 2; a run
that started and ended badly says how on one line, exit status 1; only a bug is a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from pathlib import Path

# One BLAS thread unless the user says otherwise, set before numpy loads: the vectors here are
# short, a BLAS thread pool costs ~55 ms to start, and on a loaded machine its spinning threads
# can stall a dot product for seconds.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

from controller.model.facts import CONTROLLER_NAMES, flatten_validation_error

EXIT_OK, EXIT_ENDED_BADLY, EXIT_USAGE = 0, 1, 2


class CliError(Exception):
    """A bad input: printed as one line, exit status 2. Command modules raise it too."""


class RunEndedBadly(Exception):
    """A run that started and did not end as asked: printed as one line, exit status 1."""


# The exceptions that mean "the input is wrong", by module and name. They are looked up only in
# modules already imported (an error class whose module was never imported cannot have been
# raised), so the boundary imports nothing and ``airgait --help`` stays fast. A command module
# may add its own in a module-level ``EXPECTED_ERRORS`` tuple of "module:Class" strings.
EXPECTED_ERRORS: list[str] = [
    "controller.model.params:ParameterError",
    "controller.control.trajectories:TrajectoryError",
    "controller.sim.effects:EffectError",
    "controller.runtime.logs:LogError",
    "controller.runtime.session:SessionError",
    "controller.analysis.replay:ReplayError",
    "controller.interface.device:DeviceError",
    "pydantic_core:ValidationError",
]


def _expected_types() -> tuple[type, ...]:
    found: list[type] = [CliError, OSError, UnicodeError]
    for entry in EXPECTED_ERRORS:
        module_name, _, name = entry.partition(":")
        module = sys.modules.get(module_name)
        cls = getattr(module, name, None) if module is not None else None
        if isinstance(cls, type) and issubclass(cls, BaseException):
            found.append(cls)
    return tuple(found)


_LONG_NUMBER = re.compile(r"(?<![\w/.])-?\d[\d.]*(?:[eE][-+]?\d+)?(?![\w/])")


def readable_numbers(text: str) -> str:
    """Numbers of more than 12 characters (a 300-digit integer, a float's 17 digits) shortened
    to 6 significant digits; paths and names are left alone."""

    def shorten(match: re.Match) -> str:
        token = match.group(0)
        if len(token) <= 12:
            return token
        try:
            return f"{float(token):.6g}"
        except (ValueError, OverflowError):
            return token

    return _LONG_NUMBER.sub(shorten, text)


def short_path(path) -> str:
    """A path for a message: long components cut in the middle, the whole kept under ~120 chars."""
    text = os.fsdecode(path) if isinstance(path, (bytes, os.PathLike)) else str(path)
    parts = [p if len(p) <= 40 else f"{p[:18]}...{p[-18:]} ({len(p)} characters)" for p in text.split("/")]
    text = "/".join(parts)
    return text if len(text) <= 160 else "..." + text[-157:]


def describe_error(error: BaseException) -> str:
    """One line for an expected failure, naming the file or field and the reason."""
    if isinstance(error, OSError) and error.filename is not None:
        reason = error.strerror or str(error)
        where = short_path(error.filename)
        if error.filename2 is not None:
            where += f" -> {short_path(error.filename2)}"
        text = f"{where}: {reason}"
    elif isinstance(error, UnicodeDecodeError):
        text = f"input is not UTF-8 text (byte 0x{error.object[error.start]:02x} at position {error.start})"
    elif type(error).__name__ == "ValidationError" and hasattr(error, "errors"):
        text = "; ".join(flatten_validation_error(error))
    else:
        text = str(error) or type(error).__name__
    text = " ".join(text.split())  # one line, whatever the message held
    text = readable_numbers(text)
    return text if len(text) <= 600 else text[:597] + "..."


def _silence_stdout() -> None:
    """After a broken pipe (``airgait ... | head``), point stdout at /dev/null so that the
    interpreter's final flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def run_command(command: str, func, args) -> int:
    """The one error boundary: run a command's handler and map what it raises to an exit status.

    0: done. 1: a run started and ended badly (RunEndedBadly, or the handler returned 1), one line
    saying how. 2: an expected failure (bad input, OSError, decoding, validation, refusal,
    interrupt), one line. A broken pipe (the reader of stdout went away) ends quietly with 1.
    Anything else is a bug and propagates as a traceback.
    """
    try:
        try:
            status = func(args)
            sys.stdout.flush()
        except BrokenPipeError:
            _silence_stdout()
            return EXIT_ENDED_BADLY
    except RunEndedBadly as error:
        print(f"airgait {command}: {describe_error(error)}", file=sys.stderr)
        return EXIT_ENDED_BADLY
    except KeyboardInterrupt:
        print(f"airgait {command}: error: interrupted before the command finished", file=sys.stderr)
        return EXIT_USAGE
    except BaseException as error:
        if isinstance(error, SystemExit) or not isinstance(error, _expected_types()):
            raise
        print(f"airgait {command}: error: {describe_error(error)}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK if status in (None, 0) else (EXIT_ENDED_BADLY if status == 1 else EXIT_USAGE)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage block
        self.exit(EXIT_USAGE, f"{self.prog}: error: {readable_numbers(' '.join(message.split()))}\n")


def _cut(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _number(text: str, ok, requirement: str) -> float:
    shown = _cut(readable_numbers(text))
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{shown}' is not a number") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {requirement}, got {shown}")
    return value


def _positive(text: str) -> float:
    return _number(text, lambda v: v > 0, "a positive number")


def _non_negative(text: str) -> float:
    return _number(text, lambda v: v >= 0, "zero or a positive number")


def _finite(text: str) -> float:
    return _number(text, lambda v: True, "a finite number")


def _integer(low: int, high: int, what: str):
    def parse(text: str) -> int:
        shown = _cut(readable_numbers(text))
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{shown}' is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {what} ({low}..{high}), got {shown}")
        return value

    parse.__name__ = "integer"
    return parse


_seed = _integer(0, 2**32 - 1, "a non-negative whole number")
_workers = _integer(1, 64, "a number of processes")


def _params(path: str | None):
    from controller.model.params import ParameterError
    from controller.runtime.files import load_params

    try:
        return load_params(path)
    except ParameterError as error:
        raise CliError(str(error)) from None


def _finite_json(value):
    """JSON has no NaN or infinity: they become null (the text output says what they mean)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return _finite_json(value.item())
    return value


def print_json(value) -> None:
    """Strict JSON on stdout (never NaN, Infinity)."""
    print(json.dumps(_finite_json(value), indent=2, allow_nan=False))


def warn(command: str, message: str) -> None:
    print(f"airgait {command}: warning: {readable_numbers(message)}", file=sys.stderr)


# ----------------------------------------------------------------------------- model
# What a joint of an orthosis worn by a person can do: well beyond a kick (~20 rad/s, ~1000
# rad/s^2), so a number past these is a typing error, refused; past the first, a warning.
MAX_JOINT_SPEED_RAD_S, PLAUSIBLE_JOINT_SPEED_RAD_S = 100.0, 20.0
MAX_JOINT_ACCEL_RAD_S2, PLAUSIBLE_JOINT_ACCEL_RAD_S2 = 1.0e4, 2.0e3


def _check_posture(model, hip: float, knee: float, typed: tuple[float, float], clinical: bool) -> list[str]:
    """Refuse angles beyond the hard end stops (naming them in the units typed); return warnings
    for angles beyond the software range of motion."""
    joints = model.params.joints
    warnings = []
    for name, value, typed_value, stops, rom in (
        ("hip", hip, typed[0], joints.hip_end_stops_rad, joints.hip_rom_rad),
        ("knee", knee, typed[1], joints.knee_end_stops_rad, joints.knee_rom_rad),
    ):
        if clinical and name == "hip":  # flexion = pi/2 - th1: the limits flip
            shown = (math.pi / 2 - stops[1], math.pi / 2 - stops[0])
            label = "hip flexion"
        else:
            shown, label = stops, ("knee flexion" if clinical else f"{name} angle")
        if not stops[0] <= value <= stops[1]:
            hint = ""
            as_rad = math.radians(typed_value)
            if shown[0] <= as_rad <= shown[1]:
                hint = f"; --q takes radians: {typed_value:g} deg is {as_rad:.4g} rad"
            raise CliError(
                f"--q: {label} {typed_value:.6g} rad ({math.degrees(typed_value):.1f} deg) is outside the orthosis's "
                f"end stops {shown[0]:.3f}..{shown[1]:.3f} rad ({math.degrees(shown[0]):.1f}..{math.degrees(shown[1]):.1f} deg)"
                f"{hint}"
            )
        if not rom[0] <= value <= rom[1]:
            warnings.append(f"{label} {typed_value:.4g} rad is beyond the software range of motion "
                            f"(a session would stop there)")
    return warnings


def _check_motion(flag: str, values, limit: float, plausible: float, unit: str) -> list[str]:
    for v in values:
        if abs(v) > limit:
            raise CliError(f"{flag}: {v:.6g} {unit} is beyond what a joint of the orthosis can do "
                           f"(|value| <= {limit:g} {unit})")
    return [f"{flag} {v:.4g} {unit} is far beyond a human joint (~{plausible:g} {unit})"
            for v in values if abs(v) > plausible]


def cmd_model(args: argparse.Namespace) -> int:
    from controller.model.orthosis import OrthosisModel
    from controller.model.params import MAX_PAM_FORCE_N

    model = OrthosisModel.from_params(_params(args.params))
    hip, knee = args.q
    if args.clinical:  # clinical flexion angles in, orthosis angles used
        hip, knee = math.pi / 2 - hip, knee
    qd = tuple(args.qd or (0.0, 0.0))
    qdd = tuple(args.qdd or (0.0, 0.0))
    warnings = _check_posture(model, hip, knee, tuple(args.q), args.clinical)
    warnings += _check_motion("--qd", qd, MAX_JOINT_SPEED_RAD_S, PLAUSIBLE_JOINT_SPEED_RAD_S, "rad/s")
    warnings += _check_motion("--qdd", qdd, MAX_JOINT_ACCEL_RAD_S2, PLAUSIBLE_JOINT_ACCEL_RAD_S2, "rad/s^2")
    if args.force is not None and args.force > MAX_PAM_FORCE_N:
        raise CliError(f"--force: {args.force:.6g} N is more than any PAM pulls (<= {MAX_PAM_FORCE_N:g} N)")
    if args.clinical:
        qd, qdd = (-qd[0], qd[1]), (-qdd[0], qdd[1])
    look = model.quick_look(hip, knee, *qd, *qdd, force_n=args.force)
    for w in warnings:
        warn("model", w)
    if args.json:
        print_json(look)
        return 0
    p, t = look["posture"], look["torque"]
    print(f"posture  hip {p['hip_rad']:.4f} rad (flexion {math.degrees(p['hip_flexion_rad']):.1f} deg)   "
          f"knee {p['knee_rad']:.4f} rad (flexion {math.degrees(p['knee_flexion_rad']):.1f} deg)")
    print(f"ankle    x {p['ankle_position_m'][0]:+.4f} m  y {p['ankle_position_m'][1]:+.4f} m")
    print(f"torque   hip {t['tau_hip_nm']:+.4g} N m  knee {t['tau_knee_nm']:+.4g} N m (rigid body)   "
          f"with joint damping: hip {t['tau_hip_with_damping_nm']:+.4g}, knee {t['tau_knee_with_damping_nm']:+.4g}")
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

    if args.force and not args.out:
        raise CliError("--force only applies to --out (overwrite that file)")
    if args.check:
        if args.params:
            raise CliError("give the file to check once: --check FILE (not also --params)")
        params = _params(args.check)
        print(f"{args.check}: valid ({params.name})")
        return 0
    text = default_params_text()
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            raise CliError(f"--out {short_path(out)} is a folder; give the name of the file to write")
        if out.exists() and not args.force:
            raise CliError(f"{short_path(out)} exists; pass --force to overwrite it")
        out.write_text(text, encoding="utf-8")
        print(f"wrote the default parameters to {out}; edit it and pass --params {out}")
        return 0
    sys.stdout.write(text)
    return 0


# -------------------------------------------------------------------------- simulate
# Which trajectory each flag means something for: a flag given for another kind is refused
# (nothing is accepted and then silently ignored).
_TRAJECTORY_FLAGS = {
    "frequency": ("--frequency", ("sine", "square")),
    "hip_mean": ("--hip-mean", ("sine", "square")),
    "hip_amplitude": ("--hip-amplitude", ("sine", "square")),
    "knee_mean": ("--knee-mean", ("sine", "square")),
    "knee_amplitude": ("--knee-amplitude", ("sine", "square")),
    "transition": ("--transition", ("square",)),
    "file": ("--file", ("recorded",)),
    "period": ("--period", ("recorded",)),
}
_SPEC_FIELDS = {"frequency": "frequency_hz", "hip_mean": "hip_mean_rad", "hip_amplitude": "hip_amplitude_rad",
                "knee_mean": "knee_mean_rad", "knee_amplitude": "knee_amplitude_rad", "transition": "transition_s",
                "file": "file", "period": "period_s"}


def _check_sine_angles(args: argparse.Namespace) -> None:
    """Means and amplitudes are radians; one that no orthosis joint can reach but that would be
    a sensible number of degrees was typed in degrees: refuse it saying so. (Everything else
    outside the range of motion is refused by the feasibility check, with the times.)"""
    from controller.model.facts import PAPER_SINE_RAD

    full_turn = 2 * math.pi
    for dest, flag in (("hip_mean", "--hip-mean"), ("knee_mean", "--knee-mean"),
                       ("hip_amplitude", "--hip-amplitude"), ("knee_amplitude", "--knee-amplitude")):
        value = getattr(args, dest)
        if value is not None and abs(value) > full_turn:
            hint = f"; {value:g} deg is {math.radians(value):.4g} rad" if abs(value) <= 360 else ""
            raise CliError(f"{flag} {value:.6g} rad ({math.degrees(value):.4g} deg) is more than a full turn: "
                           f"{flag} takes radians (default {PAPER_SINE_RAD[dest + '_rad']}){hint}")


def _session_config(args: argparse.Namespace):
    from pydantic import ValidationError

    from controller.model.facts import DEFAULT_FREQUENCY_HZ
    from controller.runtime.session import SessionConfig, TrajectorySpec

    kind = args.trajectory
    given = {}
    for dest, (flag, kinds) in _TRAJECTORY_FLAGS.items():
        value = getattr(args, dest)
        if value is None:
            continue
        if kind not in kinds:
            hint = "; a recorded walk's speed is set by --period" if dest == "frequency" else ""
            raise CliError(f"{flag} applies to {' and '.join(kinds)} trajectories, not to --trajectory {kind}{hint}")
        given[_SPEC_FIELDS[dest]] = value
    if kind in ("sine", "square"):
        given.setdefault("frequency_hz", DEFAULT_FREQUENCY_HZ)
        _check_sine_angles(args)
    if args.name is not None:
        name = args.name
        if (not name or len(name) > 100 or name.startswith(".") or any(c in name for c in "/\\\0")
                or not name.isprintable()):
            raise CliError(f"--name {short_path(name)!r} must be a plain folder name: 1 to 100 printable characters, "
                           f"no '/' or '\\', not starting with '.'")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {short_path(out)} is a file; give the folder that holds the sessions")
    try:
        spec = TrajectorySpec(kind=kind, **given)
        return SessionConfig(
            trajectory=spec, controller=args.controller, lag_compensation=args.lag_compensation,
            base_force_n=args.base_force, rate_hz=args.rate, duration_s=args.duration, seed=args.seed,
            effects=args.effects or [], params_file=args.params, scale_to_fit=args.scale_to_fit, name=args.name,
            device=getattr(args, "device", "simulator"), realtime_priority=getattr(args, "realtime_priority", None),
        )
    except ValidationError as error:
        raise CliError(flatten_validation_error(error)[0]) from None


def _ms(value_s: float) -> str:
    return "n/a" if not math.isfinite(value_s) else f"{round(value_s * 1000) + 0:.0f} ms"


def cmd_simulate(args: argparse.Namespace) -> int:
    from controller.runtime.session import SessionError, SessionRecordError, run_session

    config = _session_config(args)
    params = _params(args.params)
    device = None
    if config.device == "hardware":
        from controller.devices import make_device
        from controller.interface.device import DeviceError

        if config.effects:
            raise CliError("--effects belong to the rig: give them to `airgait emulator`, not to a hardware session")
        try:
            device = make_device("hardware", params, 1.0 / (config.rate_hz or params.control.rate_hz),
                                 address=args.device_address, device_params=args.device_params)
        except DeviceError as error:
            raise CliError(str(error)) from None
        print(f"rig       {args.device_address or 'the device file'}: waiting for the leg to hang still (up to "
              f"{config.rest_wait_s:g} s), then pre-load and approach", file=sys.stderr, flush=True)
    elif args.device_address or args.device_params:
        raise CliError("--device-address and --device-params need --device hardware")
    try:
        result = run_session(config, args.out, params=params, device=device)
    except SessionError as error:
        raise CliError(str(error)) from None
    except SessionRecordError as error:
        raise RunEndedBadly(str(error)) from None
    m = result.metrics
    loop = result.loop
    print(f"session   {result.session_id}  ({loop.ended}{': ' + loop.reason if loop.reason else ''})")
    print(f"log       {result.folder / 'log.csv'}")
    if m is not None:
        # The metrics skip the first settle_s seconds unless that leaves fewer than 4 samples
        # (controller/control/metrics.py); say which window they cover.
        end_s = loop.duration_s
        rate = result.meta.get("rate_hz") or (params.control.rate_hz if params else 200.0)
        start_s = config.settle_s if (end_s - config.settle_s) * rate >= 3 - 1e-9 else 0.0
        window = f"over {start_s:g}..{end_s:.3g} s"
        print(f"RMSE      hip {m.rmse_hip_rad:.4f} rad   knee {m.rmse_knee_rad:.4f} rad   ({window})")
        if math.isfinite(m.delay_hip_s) or math.isfinite(m.delay_knee_s):
            print(f"delay     hip {_ms(m.delay_hip_s)}   knee {_ms(m.delay_knee_s)}   (cross-correlation)")
        else:
            print("delay     n/a (the reference does not move enough to correlate)")
        print(f"ankle     error RMSE {m.ankle_rmse_m * 1000:.1f} mm   max {m.ankle_max_m * 1000:.1f} mm   "
              f"deviation from the input path {m.ankle_path_deviation_m * 1000:.1f} mm")
        print(f"saturated {m.saturation_s:.2f} s ({100 * m.saturation_fraction:.1f} % of the time)")
    link = result.meta.get("device", {}).get("link")
    if link:
        rtt = link["rtt_ms"]
        rtt_text = f"{rtt['p50']:.2f} / {rtt['p99']:.2f} ms (p50 / p99)" if rtt["samples"] else "none measured"
        loss = link["command_loss"]
        print(f"link      {link['address']}: round trip {rtt_text}; states lost {100 * link['state_loss']:.1f} %, "
              f"commands lost {'-' if loss is None else f'{100 * loss:.1f} %'}, {link['bad_datagrams']} bad datagrams")
    pacer = result.meta.get("pacer") or {}
    if pacer.get("p99_lateness_s") is not None and config.device != "simulator":
        print(f"lateness  p50 {pacer['p50_lateness_s'] * 1000:.2f} ms   p99 {pacer['p99_lateness_s'] * 1000:.2f} ms   "
              f"max {pacer['max_lateness_s'] * 1000:.2f} ms   ({pacer['overruns']} overruns)")
    reach = result.extra_metrics.get("time_to_reach_s")
    if reach:
        mean = reach["mean"]
        shown = "n/a (no transition reached)" if not math.isfinite(mean) else f"{mean * 1000:.0f} ms mean"
        print(f"reach     {shown} time to reach the input ({reach['unreached']} transitions missed)")
    if loop.ended != "completed":
        raise RunEndedBadly(f"the session ended {loop.ended} after {loop.duration_s:.3g} s: "
                            f"{loop.reason or 'no reason given'}; its log is in {short_path(result.folder)}")
    return 0


# ---------------------------------------------------------------------------- replay
def cmd_replay(args: argparse.Namespace) -> int:
    from controller.analysis.replay import replay_log, replay_setup
    from controller.runtime.logs import read_log

    if args.use_params and not args.params:
        raise CliError("--use-params needs --params FILE (the parameters to replay on)")
    log = read_log(args.session)
    setup = replay_setup(log, params_file=args.params, use_params=args.use_params, extra_effects=args.effects or [])
    result = replay_log(log, setup.params, [setup.effects])
    r = result.rmse_rad[0]
    print(f"replayed  {len(log)} commands of {log.path} open loop on the simulator")
    print(f"model     {setup.model_source}")
    print(f"effects   {', '.join(e.spec() for e in setup.effects) or 'none'}  ({setup.effects_source})")
    print(f"RMSE      simulated vs logged: hip {r[0]:.4f} rad   knee {r[1]:.4f} rad")
    return 0


# -------------------------------------------------------------------------- validate
def cmd_validate(args: argparse.Namespace) -> int:
    from controller.analysis.validation import run_validation

    _params(args.params)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {short_path(out)} is a file; give a folder for the validation")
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
    ran = [r for r in summary["rows"] if "session" in r]
    refused = [r for r in summary["rows"] if r["ended"] == "refused"]
    if not ran:
        first = refused[0] if refused else None
        why = f" (first: {first['title']}, {first['controller']}: {first.get('reason')})" if first else ""
        print(f"airgait validate: every session was refused with these parameters{why}; nothing was run, so no "
              f"figures were drawn; {Path(args.out) / 'validation.md'} lists each reason", file=sys.stderr)
        return 1
    if refused:
        print(f"\n{len(refused)} of {len(summary['rows'])} sessions were refused before the run (no figures for "
              f"them); {Path(args.out) / 'validation.md'} says why")
    return 0


# ----------------------------------------------------------------------------- main
# Commands that live in modules of their own: each module has ``register(sub, with_params)``,
# which adds its sub-parser(s) and sets ``func``. Their imports at module level stay light (the
# heavy ones go inside the handlers), so that ``airgait --help`` stays fast.
COMMAND_MODULES: tuple[str, ...] = ("app.bench_cli", "app.serve_cli", "app.emulator_cli", "app.diagnose_cli",
                                    "app.report_cli")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="airgait", description="AIRGAIT control studio: model, controllers and simulator.")
    parser.add_argument("--version", action="version", version="airgait 0.1.0")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def with_params(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
        p.add_argument("--params", metavar="FILE", help="orthosis parameter file (TOML); default: built-in")
        return p

    p = with_params(sub.add_parser("model", help="torques and muscle geometry at one posture"))
    p.add_argument("--q", nargs=2, type=_finite, required=True, metavar=("HIP", "KNEE"),
                   help="angles [rad], within the end stops")
    p.add_argument("--qd", nargs=2, type=_finite, metavar=("HIP", "KNEE"), help="velocities [rad/s]")
    p.add_argument("--qdd", nargs=2, type=_finite, metavar=("HIP", "KNEE"), help="accelerations [rad/s^2]")
    p.add_argument("--force", type=_non_negative, help="muscle force for the pressure column [N] (default: base force)")
    p.add_argument("--clinical", action="store_true",
                   help="angles are clinical flexion in radians (hip flexion = pi/2 - th1)")
    p.add_argument("--json", action="store_true", help="print JSON (strict: a value that is not finite is null)")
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
    p.add_argument("--hip-mean", type=_finite, metavar="RAD", help="sine/square (default 1.57)")
    p.add_argument("--hip-amplitude", type=_non_negative, metavar="RAD", help="sine/square (default 0.4)")
    p.add_argument("--knee-mean", type=_finite, metavar="RAD", help="sine/square (default 0.4)")
    p.add_argument("--knee-amplitude", type=_non_negative, metavar="RAD", help="sine/square (default 0.4)")
    p.add_argument("--transition", type=_positive, metavar="S", help="square: transition time (default 0.5)")
    p.add_argument("--duration", type=_positive, default=20.0, metavar="S")
    p.add_argument("--controller", choices=CONTROLLER_NAMES, default="paper")
    p.add_argument("--lag-compensation", action="store_true", help="invert the regulators' known lag")
    p.add_argument("--base-force", type=_non_negative, metavar="N", help="co-contraction force R (default 60)")
    p.add_argument("--rate", type=_positive, metavar="HZ", help="control rate (default 200)")
    p.add_argument("--seed", type=_seed, default=0, help="noise seed, 0..2^32-1")
    p.add_argument("--effects", nargs="+", action="extend", metavar="EFFECT",
                   help="rig effects, cause[:where]=value; repeated flags add up; a cause sets one value per target")
    p.add_argument("--scale-to-fit", action="store_true", help="shrink an infeasible trajectory instead of refusing it")
    p.add_argument("--name", help="session folder name (default: time and kind)")
    p.add_argument("--out", required=True, metavar="DIR", help="sessions folder")
    p.add_argument("--device", choices=("simulator", "hardware"), default="simulator",
                   help="simulator (batch), or hardware: the rig's I/O module over UDP (or `airgait emulator`)")
    p.add_argument("--device-address", metavar="HOST:PORT", help="hardware: the device's address "
                   "(default: the device parameter file's)")
    p.add_argument("--device-params", metavar="FILE", help="hardware: device parameter file (TOML); default: built-in")
    p.add_argument("--realtime-priority", type=int, metavar="N", help="real-time device: run the loop under "
                   "SCHED_FIFO at this priority (1-99) when the system grants it")
    p.set_defaults(func=cmd_simulate)

    p = with_params(sub.add_parser("replay", help="replay a session's commands open loop on the simulator, on the "
                                                  "parameters and effects its meta.json records"))
    p.add_argument("session", metavar="SESSION", help="session folder or log.csv")
    p.add_argument("--effects", nargs="+", action="extend", metavar="EFFECT",
                   help="effects added to the recorded ones, cause[:where]=value")
    p.add_argument("--use-params", action="store_true",
                   help="replay on --params even if the log records other parameters")
    p.set_defaults(func=cmd_replay)

    p = with_params(sub.add_parser("validate", help="the paper's section 5 on the simulator"))
    p.add_argument("--out", default="sessions/validation", metavar="DIR")
    p.add_argument("--seed", type=_seed, default=0, help="noise seed, 0..2^32-1")
    p.add_argument("--workers", type=_workers, default=None, help="parallel processes (default: all cores)")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=cmd_validate)

    import importlib

    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        module.register(sub, with_params)
        for entry in getattr(module, "EXPECTED_ERRORS", ()):
            if entry not in EXPECTED_ERRORS:
                EXPECTED_ERRORS.append(entry)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit status (argparse's own exits, --help included, too)."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        code = exit_.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_USAGE)
    except KeyboardInterrupt:
        print("airgait: error: interrupted", file=sys.stderr)
        return EXIT_USAGE
    return run_command(args.command, args.func, args)


if __name__ == "__main__":
    sys.exit(main())
