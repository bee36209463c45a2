"""``airgait report`` and ``airgait export``: session reports, sign-off, verification, a patient's zip.

    airgait report SESSION [--html FILE] [--pdf FILE] [--note TEXT] [--json]
    airgait report sign SESSION --as NAME [--display-name TEXT] --meaning reviewed|approved [--note TEXT]
    airgait report addendum SESSION --as NAME [--display-name TEXT] --text TEXT [--meaning reviewed|approved]
    airgait report verify FILE.pdf|SESSION [--sessions-dir DIR]
    airgait export --patient ID --sessions-dir DIR --out FILE.zip [--with-names]

SESSION is a session folder (``sessions/<id>``). Without --html/--pdf, ``report`` prints the
report's numbers. A bad input is one line naming the file or field, exit status 2; ``verify``
exits 1 when the file or record does not verify (and says why). docs/reports.md describes it.
The handlers import app.reports (matplotlib, ReportLab) only when they run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ACTIONS = ("sign", "addendum", "verify")
EXPECTED_ERRORS = ("app.reports.data:ReportError",)

# Which options each form of ``airgait report`` takes (an option given to another form is refused).
_OPTIONS = {
    "show": ("html", "pdf", "note", "json", "signer", "display_name"),
    "sign": ("signer", "display_name", "meaning", "note"),
    "addendum": ("signer", "display_name", "meaning", "text"),
    "verify": ("sessions_dir", "json"),
}
_FLAGS = {"html": "--html", "pdf": "--pdf", "note": "--note", "json": "--json", "signer": "--as",
          "display_name": "--display-name", "meaning": "--meaning", "text": "--text", "sessions_dir": "--sessions-dir"}


def _output_path(flag: str, value: str) -> Path:
    from app.cli import CliError

    path = Path(value)
    if path.is_dir():
        raise CliError(f"{flag} {value}: is a folder; give a file name")
    if not path.parent.is_dir():
        raise CliError(f"{flag} {value}: no such folder {path.parent}")
    return path


def _form(args: argparse.Namespace) -> tuple[str, str]:
    """(form, target) from the positional words; refuses options that belong to another form."""
    from app.cli import CliError

    words = args.words
    if len(words) == 1:
        form, target = "show", words[0]
    elif len(words) == 2 and words[0] in ACTIONS:
        form, target = words
    else:
        raise CliError(f"expected SESSION, or one of {', '.join(ACTIONS)} and SESSION; got {' '.join(words)[:80]!r}")
    for dest, flag in _FLAGS.items():
        value = getattr(args, dest)
        if value not in (None, False) and dest not in _OPTIONS[form]:
            where = "`airgait report SESSION`" if form == "show" else f"`airgait report {form}`"
            users = [f for f, opts in _OPTIONS.items() if dest in opts]
            raise CliError(f"{flag} is not an option of {where} (it is for: "
                           f"{', '.join('report SESSION' if u == 'show' else 'report ' + u for u in users)})")
    return form, target


def _signer(args: argparse.Namespace, form: str) -> tuple[str, str]:
    from app.cli import CliError

    if not args.signer:
        raise CliError(f"--as NAME is required: who signs the {'report' if form == 'sign' else 'addendum'}")
    return args.signer, args.display_name or args.signer


def _print_summary(data: dict) -> None:
    from app.reports import fmt
    from app.reports.layout import status_line

    m = data.get("metrics") or {}
    print(f"session   {data['session_id']}  (patient {data.get('patient_id') or 'not recorded'}; "
          f"{data['session']['status']})")
    status = data.get("record") or {}
    print(f"report    {status_line(status.get('entries') or [])}")
    if m:
        print(f"RMSE      hip {fmt.angle_error(m['rmse_rad']['hip'])}   knee {fmt.angle_error(m['rmse_rad']['knee'])}  "
              f"(from {m['source']})")
    for joint, rom in (data.get("rom") or {}).items():
        print(f"ROM       {joint} {fmt.angle_range(joint, rom['reached_rad'])}")
    for adj in data.get("adjustments") or []:
        from app.reports.layout import adjustment_value

        print(f"adjust    A{adj['mark']} {fmt.seconds(adj['time_s'])} {adj['field']}: "
              f"{adjustment_value(adj['field'], adj['old'])} -> {adjustment_value(adj['field'], adj['new'])} "
              f"({adj.get('user') or 'user not recorded'})")
    for n, alarm in enumerate(data.get("alarms") or [], start=1):
        ack = alarm.get("ack")
        print(f"alarm     !{n} {fmt.seconds(alarm['time_s'])} {alarm.get('priority')} {alarm.get('code')}: "
              f"{alarm.get('text')}" + (f" (acknowledged by {ack.get('user')})" if ack else " (not acknowledged)"))
    diag = data.get("diagnosis")
    print(f"diagnosis {diag['verdict'] if diag else 'not run'}")
    for problem in data.get("problems") or []:
        print(f"note      {problem}")
    print(f"content   {data['content_sha256']}")


def cmd_report(args: argparse.Namespace) -> int:
    form, target = _form(args)
    from app import reports
    from app.cli import print_json
    from app.reports import fmt
    from app.reports.signing import no_audit

    if form == "verify":
        result = reports.verify_report(target, args.sessions_dir)
        if args.json:
            print_json(result)
        else:
            for line in result["lines"]:
                print(line)
            for problem in result["problems"]:
                print(f"NOT VERIFIED: {problem}")
            if result["ok"]:
                print("verified: " + ("every signed version is the one signed" if Path(target).is_dir() else
                                      f"{Path(target).name} is the file signed (SHA-256 {result['sha256']})"))
        return 0 if result["ok"] else 1
    if form == "sign":
        if not args.meaning:
            from app.cli import CliError

            raise CliError("--meaning is required: reviewed or approved")
        entry = reports.sign_report(target, _signer(args, form), args.meaning, note=args.note, audit=no_audit)
        print(f"signed    {entry['file']} ({entry['meaning']}) by {entry['display_name']} on "
              f"{fmt.clock(entry['time_utc'])}")
        print(f"sha256    {entry['sha256']}")
        print(f"stored    {Path(target) / 'reports' / entry['file']}")
        return 0
    if form == "addendum":
        if args.text is None:
            from app.cli import CliError

            raise CliError("--text is required: what the addendum says")
        text = sys.stdin.read() if args.text == "-" else args.text
        entry = reports.add_addendum(target, _signer(args, form), text, meaning=args.meaning, audit=no_audit)
        print(f"addendum  {entry['file']} by {entry['display_name']} on {fmt.clock(entry['time_utc'])}")
        print(f"sha256    {entry['sha256']}")
        return 0
    html_path = _output_path("--html", args.html) if args.html else None
    pdf_path = _output_path("--pdf", args.pdf) if args.pdf else None
    if args.note is not None:
        import getpass

        author = (args.signer, args.display_name or args.signer) if args.signer else (getpass.getuser() or "cli", "")
        reports.set_note(target, args.note, author, audit=no_audit)
    status = reports.report_status(target)
    if status["signed"]:  # the signed report: the frozen data, the stored PDF
        data = reports.report_data(target)
        html = reports.report_html(target) if html_path else None
        pdf = reports.report_pdf(target) if pdf_path else None
    else:  # a draft: the log read for its numbers, and (for a page or a PDF) once more for the figures
        from app.reports.signing import read_note

        if html_path or pdf_path:
            from app.reports.html import render_html
            from app.reports.pdf import render_pdf

            data, figures = reports.draft_report(target)
            html = render_html(data, figures) if html_path else None
            pdf = render_pdf(data, figures) if pdf_path else None
        else:
            data = reports.build_report(target, note=read_note(reports.data.session_folder(target)))
        data = {**data, "record": status}
    if args.json:
        print_json(data)
    else:
        _print_summary(data)
    if html_path:
        html_path.write_bytes(html)
        print(f"html      {html_path}")
    if pdf_path:
        pdf_path.write_bytes(pdf)
        print(f"pdf       {pdf_path}" + ("  (the signed version, as stored)" if status["signed"] else "  (draft)"))
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from app.reports import write_patient_export
    from app.reports.signing import no_audit

    if not args.out.endswith(".zip"):
        from app.cli import CliError

        raise CliError(f"--out {args.out}: give a file name ending in .zip")
    _output_path("--out", args.out)
    manifest = write_patient_export(args.sessions_dir, args.patient, args.out, with_names=args.with_names,
                                    audit=no_audit)
    print(f"patient   {manifest['patient_id']}: {len(manifest['sessions'])} sessions, {len(manifest['files'])} files")
    for session in manifest["sessions"]:
        print(f"session   {session['id']}  {session.get('ended')}  report {session['report']}")
    print("names     " + ("included (--with-names)" if manifest["with_names"] else
                          "left out: " + "; ".join(manifest["left_out"])))
    for problem in manifest["problems"]:
        print(f"note      {problem}")
    print(f"zip       {args.out}")
    return 0


def register(sub, with_params) -> None:
    p = sub.add_parser(
        "report", help="a session's report (HTML, PDF), sign it, add addenda, verify a signed PDF",
        usage="airgait report SESSION [--html FILE] [--pdf FILE] [--note TEXT [--as NAME]] [--json]\n"
              "       airgait report sign SESSION --as NAME [--display-name TEXT] --meaning reviewed|approved "
              "[--note TEXT]\n"
              "       airgait report addendum SESSION --as NAME [--display-name TEXT] --text TEXT "
              "[--meaning reviewed|approved]\n"
              "       airgait report verify FILE.pdf|SESSION [--sessions-dir DIR] [--json]",
        description="A session's report (docs/reports.md): its page and PDF, the therapist's sign-off (a signed "
                    "report is locked: changes are signed addenda), and verification of a signed PDF.")
    p.add_argument("words", nargs="+", metavar="[sign|addendum|verify] SESSION",
                   help="a session folder (verify: a signed PDF, or a session folder)")
    p.add_argument("--html", metavar="FILE", help="write the print-ready page here")
    p.add_argument("--pdf", metavar="FILE", help="write the PDF here (a signed report: the signed file, as stored)")
    p.add_argument("--note", metavar="TEXT", help="the therapist's note (a draft's; with sign: set before signing)")
    p.add_argument("--json", action="store_true", help="print the report's data (verify: the result) as JSON")
    p.add_argument("--as", dest="signer", metavar="NAME", help="sign, addendum: the signer's user name (with "
                   "--note: the note's author; default: the system's user)")
    p.add_argument("--display-name", metavar="TEXT", help="sign, addendum: the signer's name as printed "
                   "(default: NAME)")
    p.add_argument("--meaning", choices=("reviewed", "approved"), help="sign: what the signature means; "
                   "addendum: also sign the report so")
    p.add_argument("--text", metavar="TEXT", help="addendum: what it says ('-': read it from stdin)")
    p.add_argument("--sessions-dir", metavar="DIR", help="verify: search every session's record under DIR")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export", help="a patient's sessions as a zip (logs, meta, events, reports, manifest)")
    p.add_argument("--patient", required=True, metavar="ID", help="the patient's pseudonymous id")
    p.add_argument("--sessions-dir", required=True, metavar="DIR", help="the sessions folder (airgait serve's)")
    p.add_argument("--out", required=True, metavar="FILE.zip", help="the zip to write")
    p.add_argument("--with-names", action="store_true", help="include the display name and free-text notes")
    p.set_defaults(func=cmd_export)
