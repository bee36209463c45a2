"""``airgait characterize static|dynamic`` and ``airgait bench simulate``: the PAM bench workflows.

    airgait characterize static BENCH.csv [--degrees 1-2,1-4] [--out DIR] [--write-params FILE]
    airgait characterize dynamic BENCH.csv [--out DIR] [--params FILE] [--rest-length-m 0.4]
    airgait bench simulate --static|--dynamic [--seed N] --out FILE

Module-level imports stay light; the numerics load inside the handlers.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.cli import CliError, _number, _params, _positive


def _errors():
    from controller.analysis.bench.cycles import CycleError
    from controller.analysis.bench.files import BenchFileError
    from controller.analysis.bench.surface import SurfaceError
    from controller.model.params import ParameterError

    return (BenchFileError, SurfaceError, CycleError, ParameterError)


def _gain(text: str) -> float:
    return _number(text, lambda v: 0.0 <= v < 1.0, "a fraction in [0, 1)")


def _refuse_overwrite(path: str | None, force: bool) -> None:
    if path is not None and Path(path).exists() and not force:
        raise CliError(f"{path} exists; pass --force to overwrite it")


def _progress(k: int, total: int, m: int, n: int) -> None:
    print(f"fitting {k}/{total}: degree {m}-{n}", file=sys.stderr, flush=True)


def cmd_characterize_static(args: argparse.Namespace) -> int:
    from controller.analysis.bench.surface import PAPER_DEGREES, parse_degrees
    from controller.analysis.bench.workflow import run_static

    _refuse_overwrite(args.write_params, args.force)
    try:
        pairs = parse_degrees(args.degrees) if args.degrees else PAPER_DEGREES
        base = Path(args.params).read_text(encoding="utf-8") if args.params else None
        if args.params:
            _params(args.params)  # a bad base file: its own clear line
        result = run_static(args.bench, pairs, out=args.out, write_params=args.write_params,
                            base_params_text=base, min_gain=args.min_gain, figures=not args.no_figures,
                            progress=None if args.quiet else _progress)
    except _errors() as error:
        raise CliError(str(error)) from None
    except OSError as error:
        raise CliError(f"cannot read {args.params}: {error.strerror or error}") from None
    sys.stdout.write(result.report)
    for path in result.written:
        print(f"wrote {path}")
    if result.params_file is not None:
        print(f"wrote parameters {result.params_file}: use them with --params {result.params_file}")
    return 0 if result.choice.chosen is not None else 1


def cmd_characterize_dynamic(args: argparse.Namespace) -> int:
    from controller.analysis.bench.workflow import run_dynamic

    _refuse_overwrite(args.write_effects, args.force)
    params = _params(args.params)
    try:
        result = run_dynamic(args.bench, params, surface_name=args.params or "built-in parameters (the paper's fit)",
                             out=args.out, rest_length_m=args.rest_length_m, effects_file=args.write_effects,
                             figures=not args.no_figures)
    except _errors() as error:
        raise CliError(str(error)) from None
    sys.stdout.write(result.report)
    for path in result.written:
        print(f"wrote {path}")
    if result.effects_file is not None:
        print(f"wrote hysteresis {result.effects_file}")
    return 0 if result.analysis.hysteresis_n is not None else 1


def cmd_bench_simulate(args: argparse.Namespace) -> int:
    from controller.analysis.bench.workflow import simulate_bench

    _refuse_overwrite(args.out, args.force)
    kind = "static" if args.static else "dynamic"
    try:
        path, summary = simulate_bench(kind, args.out, seed=args.seed, hysteresis_n=args.hysteresis)
    except OSError as error:
        raise CliError(f"cannot write {args.out}: {error.strerror or error}") from None
    m = summary["muscle"]
    print(f"wrote {path}: simulated {kind} bench, {summary['rows']} rows (seed {args.seed})")
    print(f"muscle    Tondu-Lopez McKibben, r0 {1000 * m['radius_m']:.2f} mm, braid angle "
          f"{m['braid_angle_rad'] * 57.29577951308232:.0f} deg, rest length {m['rest_length_m']:g} m, "
          f"braid friction half-width {m['hysteresis_n']:g} N")
    if kind == "dynamic":
        missed = [c for c in summary["cycles"] if not c["completed"]]
        print(f"cycles    {len(summary['cycles'])}; not completed in the cycle time: "
              + (", ".join(f"{c['peak_mpa']:g} MPa / {c['cycle_s']:g} s" for c in missed) or "none"))
    return 0


def register(sub, with_params) -> None:
    p = sub.add_parser("characterize", help="PAM bench characterization: static fit, hysteresis cycles")
    kinds = p.add_subparsers(dest="kind", required=True, parser_class=type(p))

    s = with_params(kinds.add_parser("static", help="fit force surfaces to a static bench file (the paper's Table 1)"))
    s.add_argument("bench", metavar="BENCH.csv", help="static layout: pressure_mpa, contraction, force_n")
    s.add_argument("--degrees", metavar="PAIRS",
                   help="degree pairs PRESSURE-CONTRACTION, comma-separated (default: the paper's Table 1)")
    s.add_argument("--min-gain", type=_gain, default=0.15, metavar="FRACTION",
                   help="RMSE gain a bigger fit must bring to be preferred (default 0.15)")
    s.add_argument("--out", default="sessions/bench", metavar="DIR", help="tables and figures (default sessions/bench)")
    s.add_argument("--write-params", metavar="FILE",
                   help="write a parameter file with the chosen fit (base: --params, or the built-in orthosis)")
    s.add_argument("--force", action="store_true", help="overwrite --write-params")
    s.add_argument("--no-figures", action="store_true")
    s.add_argument("--quiet", action="store_true", help="no progress lines")
    s.set_defaults(func=cmd_characterize_static)

    d = with_params(kinds.add_parser("dynamic", help="hysteresis cycles of a dynamic bench file"))
    d.add_argument("bench", metavar="BENCH.csv", help="dynamic layout: time_s, pressure_mpa, contraction, load_kg")
    d.add_argument("--out", default="sessions/bench", metavar="DIR", help="tables, figures, hysteresis.toml")
    d.add_argument("--rest-length-m", type=_positive, default=0.40, metavar="M",
                   help="the tested muscle's rest length (default 0.40 m, the simulated bench's)")
    d.add_argument("--write-effects", metavar="FILE", help="where to write the fitted hysteresis (default DIR/hysteresis.toml)")
    d.add_argument("--force", action="store_true", help="overwrite --write-effects")
    d.add_argument("--no-figures", action="store_true")
    d.set_defaults(func=cmd_characterize_dynamic)

    b = sub.add_parser("bench", help="the simulated PAM bench")
    actions = b.add_subparsers(dest="action", required=True, parser_class=type(b))
    m = actions.add_parser("simulate", help="write a simulated bench file (static or dynamic layout)")
    g = m.add_mutually_exclusive_group(required=True)
    g.add_argument("--static", action="store_true", help="the static test: pressure swept at fixed contractions")
    g.add_argument("--dynamic", action="store_true", help="the dynamic test: pressure cycles, free end and loads")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--hysteresis", type=lambda t: _number(t, lambda v: 0 <= v <= 200, "0 to 200 N"),
                   metavar="N", help="braid friction half-width (default 12 N)")
    m.add_argument("--out", required=True, metavar="FILE", help="bench CSV to write")
    m.add_argument("--force", action="store_true", help="overwrite --out")
    m.set_defaults(func=cmd_bench_simulate)
