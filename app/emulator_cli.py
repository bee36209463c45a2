"""``airgait emulator``: the rig's I/O module emulated, on UDP, in real time (docs/protocol.md).

    airgait emulator [--host 127.0.0.1] [--port P] [--params FILE] [--device-params FILE]
                     [--effects ...] [--seed N] [--record FILE] [--events FILE] [--loss F] [--fault ...] [--start HIP KNEE] [--realtime] [--duration S]

It prints the address it bound (``--port 0``: a free port) and runs until Ctrl-C, SIGTERM or
``--duration``; then a one-line summary.
"""

from __future__ import annotations

import argparse
import sys


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"port must be within 0..65535, got {text}")
    return value


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must be a fraction in [0, 1), got {text}")
    return value


def _realtime_priority() -> str:
    """Ask the operating system for what a real-time I/O module has: a real-time scheduling class
    (SCHED_FIFO, low priority 10), else a higher share (nice -10), else nothing. The emulator
    mostly sleeps (about 5 % of a core), so it takes little from others."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        return "SCHED_FIFO 10"
    except (OSError, AttributeError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (OSError, AttributeError):
        return "normal (no permission)"


def cmd_emulator(args: argparse.Namespace) -> int:
    import signal
    import threading

    from app.cli import CliError, _params
    from controller.devices.device_params import DeviceParamsError, load_device_params
    from controller.devices.emulator import Emulator, parse_emulator_fault
    from controller.sim.effects import EffectError, parse_effects

    params = _params(args.params)
    try:
        dp = load_device_params(args.device_params)
        effects = parse_effects(args.effects or [])
        faults = [parse_emulator_fault(f) for f in args.fault or []]
    except (DeviceParamsError, EffectError, ValueError) as error:
        raise CliError(str(error)) from None
    try:
        emu = Emulator(params, dp, effects, seed=args.seed, host=args.host, port=args.port, record=args.record,
                       events=args.events, loss=args.loss, faults=faults,
                       initial_state=(*args.start, 0.0, 0.0) if args.start else None)
    except OSError as error:
        if error.filename:
            raise CliError(f"cannot write {error.filename}: {error.strerror or error}") from None
        raise CliError(f"cannot bind {args.host}:{args.port}: {error.strerror or error}") from None
    extras = [e.spec() for e in effects] + [f"fault {f.spec()}" for f in faults]
    if args.realtime:
        extras.append(f"scheduling {_realtime_priority()}")
    extras += [f"loss {args.loss:g}"] if args.loss else []
    print(f"emulator listening on {emu.address} (UDP, protocol v1)"
          f"{'; ' + ', '.join(extras) if extras else ''}", flush=True)

    def _term(signum, frame):  # SIGTERM ends it like Ctrl-C
        emu._stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _term)
    try:
        emu.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        emu._close()
    s = emu.stats
    print(f"emulator stopped: {s.commands_valid} valid commands, {s.commands_rejected} rejected, "
          f"{s.states_sent} states sent, {s.resets} resets, {s.watchdog_trips} watchdog vents, "
          f"max set-point {s.max_setpoint_mpa:.3f} MPa, longest cycle {s.max_cycle_s * 1000:.1f} ms", flush=True)
    return 0


def register(sub, with_params) -> None:
    from controller.model.facts import HANGING_POSTURE_RAD

    p = with_params(sub.add_parser("emulator", help="emulate the rig's I/O module on UDP (the simulator, in real time)",
                                   description="Run the simulator's plant in real time behind the rig's UDP protocol "
                                               "(docs/protocol.md), with its watchdog and reset."))
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback)")
    p.add_argument("--port", type=_port, default=None, help="UDP port (default: the device parameter file's; 0: a free one)")
    p.add_argument("--device-params", metavar="FILE", help="device parameter file (TOML); default: built-in")
    p.add_argument("--effects", nargs="+", metavar="EFFECT", help="how the rig differs from the model, cause[:where]=value")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--record", metavar="FILE", help="write the true state, one row per 1 ms cycle, to this CSV")
    p.add_argument("--events", metavar="FILE",
                   help="append its events (reset, vent, watchdog) to this JSON-lines file as they happen, "
                        "stamped on the computer's monotonic clock")
    p.add_argument("--loss", type=_fraction, default=0.0, help="drop this fraction of datagrams, both ways")
    p.add_argument("--fault", nargs="+", metavar="FAULT",
                   help="faults to play, kind[:joint]@seconds after the first reset: stuck:hip@1.5, "
                        "out_of_range:knee@2, silence@1, supply@3")
    p.add_argument("--start", nargs=2, type=float, metavar=("HIP", "KNEE"),
                   help="where the leg is at power-up [rad], at rest (default: hanging, %.2f %.2f)" % HANGING_POSTURE_RAD)
    p.add_argument("--realtime", action="store_true",
                   help="ask for real-time scheduling (SCHED_FIFO, else nice -10), as a rig's I/O module has")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after this long (default: run on)")
    p.set_defaults(func=cmd_emulator)


if __name__ == "__main__":  # pragma: no cover
    from app.cli import main

    sys.exit(main(["emulator", *sys.argv[1:]]))
