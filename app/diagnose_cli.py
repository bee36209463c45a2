"""``airgait diagnose LOG.csv``: what the simulation gets wrong, the cause, the extended model.

    airgait diagnose LOG.csv [--params FILE] [--json OUT.json] [--report DIR] [--write-params FILE]
    airgait diagnose SESSIONS/ --all [--patient ID] [--scheduler ADDRESS] [--workers N] [--out DIR]

Prints the verdict sentence and the findings; writes diagnosis.json (docs/formats.md), a
markdown report with figures and the extended parameter file on request. A log it cannot use is
refused with one line and exit status 2.
"""

from __future__ import annotations

import argparse
import sys


def cmd_archive(args: argparse.Namespace) -> int:
    """Every session of a folder (or a patient's), on Dask; the table across sessions."""
    from app.cli import CliError
    from controller.analysis.diagnosis.archive import (ArchiveError, archive_markdown, causes_table_csv,
                                                       diagnose_archive, find_sessions)

    for flag in ("json", "report", "write_params", "print_json"):
        if getattr(args, flag):
            raise CliError(f"--{flag.replace('_', '-')} is for one log; with --all the tables go to --out")
    if args.workers is not None and not 1 <= args.workers <= 256:
        raise CliError(f"--workers {args.workers}: must be 1..256")
    if args.params:
        from app.cli import _params

        _params(args.params)  # a bad file is refused here, once, not by every task
    try:
        folders = find_sessions(args.log, args.patient)
        if not folders:
            raise ArchiveError(f"no session folders (with a log.csv) under {args.log}"
                               + (f" for patient {args.patient}" if args.patient else ""))

        def progress(row, done, total) -> None:
            if not args.quiet:
                what = row.verdict or f"refused: {row.error}"
                print(f"  ... {done}/{total} {row.session}: {what} ({row.seconds:.1f} s)", file=sys.stderr, flush=True)

        rows = diagnose_archive(folders, args.params, scheduler=args.scheduler, workers=args.workers,
                                progress=progress)
    except ArchiveError as error:
        raise CliError(str(error)) from None
    table = archive_markdown(rows)
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        try:
            out.mkdir(parents=True, exist_ok=True)
            (out / "archive.md").write_text(table, encoding="utf-8")
            (out / "archive_causes.csv").write_text(causes_table_csv(rows), encoding="utf-8")
        except OSError as error:
            raise CliError(f"cannot write output: {error.strerror or error}: {error.filename}") from None
    sys.stdout.write(table)
    if args.out:
        print(f"\nwrote {args.out}/archive.md and archive_causes.csv")
    return 0


def cmd_diagnose(args: argparse.Namespace) -> int:
    if args.all:
        return cmd_archive(args)
    if args.patient or args.scheduler or args.workers or args.out:
        from app.cli import CliError

        raise CliError("--patient, --scheduler, --workers and --out are for an archive: add --all")
    from app.cli import CliError, _params
    from controller.analysis.diagnosis import DiagnosisError, check_session_log, diagnose
    from controller.analysis.diagnosis.report import diagnosis_json, write_json, write_params, write_report
    from controller.runtime.logs import LogError, read_log

    params = _params(args.params)
    try:
        log = read_log(args.log)
    except LogError as error:
        raise CliError(str(error)) from None
    source = str(log.path)
    try:
        data = check_session_log(log)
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
    p.add_argument("log", metavar="LOG", help="session log (log.csv or its folder), measured data from any source; "
                   "with --all: a folder of sessions")
    p.add_argument("--json", metavar="OUT.json", help="write diagnosis.json here")
    p.add_argument("--report", metavar="DIR", help="write diagnosis.md, figures and diagnosis.json in this folder")
    p.add_argument("--write-params", metavar="FILE", help="write the extended parameter file (TOML)")
    p.add_argument("--print-json", action="store_true", help="print diagnosis.json instead of the summary")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--all", action="store_true", help="diagnose every session under LOG (a folder) on Dask")
    p.add_argument("--patient", metavar="ID", help="--all: only this patient's sessions")
    p.add_argument("--scheduler", metavar="ADDRESS", help="--all: an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=int, metavar="N", help="--all: processes of the local cluster (default: cores)")
    p.add_argument("--out", metavar="DIR", help="--all: write archive.md and archive_causes.csv here")
    p.set_defaults(func=cmd_diagnose)
