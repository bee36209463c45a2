"""``airgait diagnose LOG.csv``: what the simulation gets wrong, the cause, the extended model.

    airgait diagnose LOG.csv [--params FILE] [--json OUT.json] [--report DIR] [--write-params FILE]

Prints the verdict sentence and the findings; writes diagnosis.json (docs/formats.md), a
markdown report with figures and the extended parameter file on request. A log it cannot use is
refused with one line and exit status 2.
"""

from __future__ import annotations

import argparse
import sys


def cmd_diagnose(args: argparse.Namespace) -> int:
    import numpy as np

    from app.cli import CliError, _params
    from controller.analysis.diagnosis import DiagnosisError, check_log, diagnose
    from controller.analysis.diagnosis.report import diagnosis_json, write_json, write_params, write_report
    from controller.runtime.logs import LogError, read_log

    params = _params(args.params)
    try:
        log = read_log(args.log)
    except LogError as error:
        raise CliError(str(error)) from None
    source = str(log.path)
    try:
        data = check_log(log.time_s, np.stack([log["hip_rad"], log["knee_rad"]], 1),
                         np.stack([log["hip_ref_rad"], log["knee_ref_rad"]], 1), log.commands_mpa,
                         log.measured_pressures_mpa)
        progress = None if args.quiet else (lambda msg: print(f"  ... {msg}", file=sys.stderr, flush=True))
        diag = diagnose(data, params, progress=progress)
    except DiagnosisError as error:
        raise CliError(f"{source}: {error}") from None
    try:
        if args.json:
            write_json(diag, args.json, source)
        if args.report:
            path = write_report(diag, args.report, source)
        if args.write_params:
            write_params(diag, params, args.write_params, source)
    except OSError as error:
        raise CliError(f"cannot write output: {error.strerror or error}: {error.filename}") from None
    if args.print_json:
        sys.stdout.write(diagnosis_json(diag, source))
        return 0
    print(f"verdict   {diag.verdict}")
    print(f"          {diag.sentence}")
    for f in diag.findings:
        k, v = next(iter(f.estimate.items()))
        print(f"finding   {f.cause} at {f.where}: {k} = {v:g} (held-out gain {f.gain_percent:.0f} %)")
    for note in diag.notes:
        print(f"note      {note}")
    if args.json:
        print(f"json      {args.json}")
    if args.report:
        print(f"report    {path}")
    if args.write_params:
        print(f"params    {args.write_params} (use with --params)")
    print(f"time      {diag.timing_s['total']:.1f} s ({diag.timing_s['candidate_fits']} candidate fits, "
          f"{diag.timing_s['replayed_variants']} replayed variants)")
    return 0


def register(sub, with_params) -> None:
    p = with_params(sub.add_parser("diagnose", help="what the simulation gets wrong on a log, why, the extended model"))
    p.add_argument("log", metavar="LOG", help="session log (log.csv or its folder), measured data from any source")
    p.add_argument("--json", metavar="OUT.json", help="write diagnosis.json here")
    p.add_argument("--report", metavar="DIR", help="write diagnosis.md, figures and diagnosis.json in this folder")
    p.add_argument("--write-params", metavar="FILE", help="write the extended parameter file (TOML)")
    p.add_argument("--print-json", action="store_true", help="print diagnosis.json instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=cmd_diagnose)
