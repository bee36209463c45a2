"""Sign-off: a therapist signs a session's report; a signed report is locked; addenda; verification.

One function per thing the server's routes do, each taking paths and plain values and returning
bytes or a dict:

- :func:`report_html` / :func:`report_pdf`: the page and the PDF (``GET .../report``, ``.pdf``).
  Before signing they are drawn from the session's files and the draft note; once signed they are
  the signed report: the stored PDF itself, and the page drawn from the data and figures frozen at
  signing, with every signature and addendum.
- :func:`set_note`: the therapist's note of a draft (refused once signed).
- :func:`sign_report` (``POST .../report/sign``): the signed PDF ``reports/report-v1.pdf``, its
  data ``report-v1.json`` and figures, and the record's first entry (app/reports/record.py).
  A second signature is refused: the report is locked.
- :func:`add_addendum` (``POST .../report/addenda``): a dated, signed addendum; it makes the next
  version, ``report-v<n>.pdf``: the locked report with every addendum so far, signed by its author.
- :func:`verify_report`: is this file the one signed (its SHA-256 against the record, the record's
  chain intact), and who signed what when.

A signer is a plain ``(user_name, display_name)``; ``audit(action, target, detail)`` is called
once per change (``report.note``, ``report.sign``, ``report.addendum``; target: the session id),
after the change is on disk and before the function returns, so the server can pass its audit
trail in (the CLI passes :func:`no_audit`). An exception from ``audit`` propagates.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import re
from pathlib import Path
from typing import Any, Callable

from . import fmt
from .data import (ReportConflict, ReportError, ReportNotFound, build_report, content_sha256, json_safe,
                   session_folder, sha256_file)
from .record import (RECORD_NAME, REPORTS_DIR, append_entry, locked, pdf_name, read_record, reports_dir,
                     write_atomic)

MEANINGS = ("reviewed", "approved")
Audit = Callable[[str, str, dict], Any]
Signer = tuple[str, str]
DRAFT_NAME = "draft.json"
FIGURES_DIR = "figures"
MAX_NOTE_CHARS = 20000
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


def no_audit(action: str, target: str, detail: dict) -> None:
    """The CLI's audit: nothing (a machine without the server has no audit trail)."""


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def check_signer(signer: Signer) -> tuple[str, str]:
    """(user name, display name), checked: a user name of 1..100 characters without spaces or
    control characters; a display name of at most 200 without control characters (empty: the
    user name)."""
    if not isinstance(signer, (tuple, list)) or len(signer) != 2:
        raise ReportError("signer: give (user name, display name)")
    user, display = signer
    if not isinstance(user, str) or not user or len(user) > 100 or _CONTROL.search(user) or " " in user:
        raise ReportError(f"signer: user name {str(user)[:40]!r} must be 1..100 characters, no spaces or control "
                          f"characters")
    display = display if isinstance(display, str) and display.strip() else user
    if len(display) > 200 or _CONTROL.search(display):
        raise ReportError("signer: the display name must be at most 200 characters, no control characters")
    return user, display.strip()


def _check_text(text: Any, what: str, allow_empty: bool) -> str:
    if not isinstance(text, str):
        raise ReportError(f"{what}: must be text")
    text = text.replace("\r\n", "\n").strip()
    if not text and not allow_empty:
        raise ReportError(f"{what}: empty; write what the addendum says")
    if len(text) > MAX_NOTE_CHARS:
        raise ReportError(f"{what}: {len(text)} characters, at most {MAX_NOTE_CHARS}")
    if re.search(r"[\x00-\x08\x0b-\x1f\x7f]", text):
        raise ReportError(f"{what}: holds control characters")
    return text


def _signed(entries: list[dict]) -> bool:
    return bool(entries)


def _locked_message(entries: list[dict]) -> str:
    first = entries[0]
    return (f"the report is signed ({first['meaning']} by {first['display_name']} on {fmt.clock(first['time_utc'])}) "
            f"and locked: add a dated addendum instead")


def _remove_orphans(folder: Path, entries: list[dict]) -> None:
    """PDFs of versions the record has no entry for (a signing cut short by a crash) are unsigned
    leftovers: removed before the next version is written."""
    for path in folder.glob("report-v*.pdf"):
        match = re.fullmatch(r"report-v(\d+)\.pdf", path.name)
        if match and int(match.group(1)) > len(entries):
            path.unlink()


def read_note(session_dir: Path) -> dict | None:
    try:
        note = json.loads((reports_dir(session_dir) / DRAFT_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return note if isinstance(note, dict) and isinstance(note.get("text"), str) and note["text"] else None


def set_note(session_dir: str | Path, text: str, signer: Signer, audit: Audit = no_audit) -> dict:
    """Set the draft's therapist's note (empty text clears it); refused once the report is signed.
    Returns the note as stored."""
    folder = session_folder(session_dir)
    user, display = check_signer(signer)
    text = _check_text(text, "note", allow_empty=True)
    with locked(folder) as reports:
        entries, _ = read_record(folder)
        if _signed(entries):
            raise ReportConflict(f"note: {_locked_message(entries)}")
        note = {"text": text, "user": user, "display_name": display, "updated_utc": _now()}
        write_atomic(reports / DRAFT_NAME, (json.dumps(note, indent=2, ensure_ascii=False) + "\n").encode("utf-8"))
    audit("report.note", folder.name, {"chars": len(text)})
    return note


def draft_report(session_dir: str | Path, fallback_links=None) -> tuple[dict, dict[str, bytes]]:
    """(data, figures) of the unsigned report: built from the session's files and the draft note
    (the log is read twice: once for the numbers, once for the figures)."""
    from .figures import draw_figures

    folder = session_folder(session_dir)
    data = build_report(folder, note=read_note(folder), fallback_links=fallback_links)
    return data, draw_figures(folder, data, fallback_links)


def _frozen(folder: Path, entries: list[dict]) -> tuple[dict, dict[str, bytes]]:
    """The data and figures frozen at signing (``report-v1.json``, ``figures/``), checked against
    the hashes the first entry holds."""
    from .figures import FIGURES

    reports = reports_dir(folder)
    try:
        data = json.loads((reports / "report-v1.json").read_text(encoding="utf-8"))
        figures = {name: (reports / FIGURES_DIR / f"{name}.png").read_bytes() for name in FIGURES}
    except (OSError, ValueError) as error:
        raise ReportError(f"{reports}: the signed report's data cannot be read ({error})") from None
    if not isinstance(data, dict) or content_sha256(data) != entries[0].get("content_sha256"):
        raise ReportError(f"{reports / 'report-v1.json'}: changed since it was signed (its content fingerprint does "
                          f"not match the record)")
    if _figure_hashes(figures) != entries[0].get("figures_sha256"):
        raise ReportError(f"{reports / FIGURES_DIR}: the figures changed since they were signed")
    return data, figures


def _figure_hashes(figures: dict[str, bytes]) -> dict[str, str]:
    return {name: hashlib.sha256(png).hexdigest() for name, png in sorted(figures.items())}


def _store_version(reports: Path, version: int, pdf: bytes) -> str:
    write_atomic(reports / pdf_name(version), pdf)
    return hashlib.sha256(pdf).hexdigest()


def sign_report(session_dir: str | Path, signer: Signer, meaning: str, note: str | None = None,
                audit: Audit = no_audit, expect_content_sha256: str | None = None, fallback_links=None) -> dict:
    """Sign a session's report: returns the record's entry (``version`` 1, ``file``, ``sha256``,
    ``time_utc`` ...). ``note`` (when given) becomes the therapist's note first;
    ``expect_content_sha256``: the fingerprint of the draft the signer read, refused if the report
    changed since. Refused: an unfinished session, a second signature (locked), a broken record."""
    from .pdf import render_pdf

    folder = session_folder(session_dir)
    user, display = check_signer(signer)
    if meaning not in MEANINGS:
        raise ReportError(f"meaning: {str(meaning)[:40]!r} is not one of {', '.join(MEANINGS)}")
    with locked(folder) as reports:
        entries, _ = read_record(folder)
        if _signed(entries):
            raise ReportConflict(_locked_message(entries))
        if note is not None:
            text = _check_text(note, "note", allow_empty=True)
            note_record = {"text": text, "user": user, "display_name": display, "updated_utc": _now()} if text else None
        else:
            note_record = read_note(folder)
        data = build_report(folder, note=note_record, fallback_links=fallback_links)
        if not data["session"]["finished"]:
            raise ReportConflict(f"{folder / 'meta.json'}: the session is {data['session']['status']}; "
                                 f"sign its report when it has ended")
        if expect_content_sha256 is not None and expect_content_sha256 != data["content_sha256"]:
            raise ReportConflict(f"content_sha256: the report changed since it was read (now "
                                 f"{data['content_sha256'][:12]}..., read {str(expect_content_sha256)[:12]}...); "
                                 f"read it again before signing")
        from .figures import draw_figures

        figures = draw_figures(folder, data, fallback_links)
        entry = {"kind": "signature", "user": user, "display_name": display, "meaning": meaning,
                 "time_utc": _now(), "content_sha256": data["content_sha256"],
                 "figures_sha256": _figure_hashes(figures)}
        pdf = render_pdf(data, figures, [entry])
        _remove_orphans(reports, entries)
        (reports / FIGURES_DIR).mkdir(exist_ok=True)
        for name, png in figures.items():
            write_atomic(reports / FIGURES_DIR / f"{name}.png", png)
        write_atomic(reports / "report-v1.json",
                     (json.dumps(data, indent=1, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8"))
        entry["sha256"] = _store_version(reports, 1, pdf)
        stored = append_entry(folder, entries, entry)
    audit("report.sign", folder.name, _audit_detail(stored))
    return stored


def add_addendum(session_dir: str | Path, signer: Signer, text: str, meaning: str | None = None,
                 audit: Audit = no_audit) -> dict:
    """A dated, signed addendum to a signed report: returns its record entry (``version`` n >= 2,
    ``file`` report-v<n>.pdf: the locked report with every addendum up to this one). ``meaning``:
    None (its author's), or ``reviewed`` / ``approved`` to sign the whole report so too (an
    approval after a review). Refused: a report not signed yet, empty text, a broken record."""
    from .pdf import render_pdf

    folder = session_folder(session_dir)
    user, display = check_signer(signer)
    text = _check_text(text, "text", allow_empty=False)
    if meaning is not None and meaning not in MEANINGS:
        raise ReportError(f"meaning: {str(meaning)[:40]!r} is not one of {', '.join(MEANINGS)}")
    with locked(folder) as reports:
        entries, _ = read_record(folder)
        if not _signed(entries):
            raise ReportConflict("the report is not signed yet: an addendum adds to a signed report (sign it, or "
                                 "change the draft's note)")
        data, figures = _frozen(folder, entries)
        entry = {"kind": "addendum", "user": user, "display_name": display, "meaning": meaning or "author",
                 "time_utc": _now(), "text": text, "content_sha256": data["content_sha256"]}
        pdf = render_pdf(data, figures, [*entries, entry])
        _remove_orphans(reports, entries)
        entry["sha256"] = _store_version(reports, len(entries) + 1, pdf)
        stored = append_entry(folder, entries, entry)
    audit("report.addendum", folder.name, _audit_detail(stored))
    return stored


def _audit_detail(entry: dict) -> dict:
    return {k: entry.get(k) for k in ("version", "file", "sha256", "meaning", "user", "hash")}


def report_status(session_dir: str | Path) -> dict:
    """Whether the report is signed, its versions and entries (for the dashboard), and the draft note."""
    folder = session_folder(session_dir)
    entries, problems = read_record(folder, strict=False)
    return json_safe({"session_id": folder.name, "signed": _signed(entries), "versions": len(entries),
                      "latest": pdf_name(len(entries)) if entries else None, "entries": entries,
                      "note": read_note(folder), "problems": problems})


def _source_changes(folder: Path, data: dict) -> list[str]:
    changed = []
    for name, digest in (data.get("sources") or {}).items():
        path = folder / name
        if not path.is_file() or sha256_file(path) != digest:
            changed.append(name)
    return changed


def report_data(session_dir: str | Path, fallback_links=None) -> dict:
    """The report's data as JSON (the draft's, or the signed report's frozen data) with its status."""
    folder = session_folder(session_dir)
    entries, _ = read_record(folder, strict=False)
    data = _frozen(folder, entries)[0] if entries else build_report(folder, read_note(folder), fallback_links)
    return {**data, "record": report_status(folder)}


def report_html(session_dir: str | Path, fallback_links=None) -> bytes:
    """The report page (UTF-8 HTML bytes): the draft, or the signed report with its addenda."""
    from .html import render_html

    folder = session_folder(session_dir)
    entries, problems = read_record(folder, strict=False)
    if not entries:
        data, figures = draft_report(folder, fallback_links)
        return render_html(data, figures)
    data, figures = _frozen(folder, entries)
    lines = [f"This is the signed report with {len(entries) - 1} addend{'um' if len(entries) == 2 else 'a'}; "
             f"the signed document is {pdf_name(len(entries))} (SHA-256 {entries[-1].get('sha256')})."]
    changed = _source_changes(folder, data)
    if changed:
        lines.append(f"The session's {', '.join(changed)} changed since signing; the report shows them as signed.")
    lines += problems
    return render_html(data, figures, entries, " ".join(lines))


def report_pdf(session_dir: str | Path, fallback_links=None) -> bytes:
    """The report's PDF (bytes): the latest signed version as stored (refused if it no longer matches
    the record), or a draft drawn now."""
    from .pdf import render_pdf

    folder = session_folder(session_dir)
    entries, _ = read_record(folder)
    if not entries:
        data, figures = draft_report(folder, fallback_links)
        return render_pdf(data, figures)
    path = reports_dir(folder) / entries[-1]["file"]
    try:
        pdf = path.read_bytes()
    except OSError as error:
        raise ReportError(f"{path}: {error.strerror or error} (the signed report is missing)") from None
    if hashlib.sha256(pdf).hexdigest() != entries[-1]["sha256"]:
        raise ReportError(f"{path}: changed since it was signed (its SHA-256 does not match the record)")
    return pdf


# ------------------------------------------------------------------------------------ verify
def _describe(entry: dict) -> str:
    what = "signed" if entry["kind"] == "signature" else "addendum"
    meaning = f" ({entry.get('meaning')})" if entry.get("meaning") else ""
    return (f"v{entry['version']} {what}{meaning} by {entry.get('display_name')} (user {entry.get('user')}) on "
            f"{fmt.clock(entry.get('time_utc'))}")


def _records_under(sessions_dir: Path) -> list[Path]:
    return sorted(p.parent.parent for p in sessions_dir.glob(f"*/{REPORTS_DIR}/{RECORD_NAME}"))


def _verify_session(folder: Path) -> dict:
    entries, problems = read_record(folder, strict=False)
    result = {"ok": False, "target": str(folder), "session_id": folder.name, "entries": entries, "problems": problems,
              "lines": []}
    if not entries and not problems:
        result["problems"] = [f"{folder}: the report is not signed (no {REPORTS_DIR}/{RECORD_NAME})"]
        return result
    reports = reports_dir(folder)
    for entry in entries:
        path = reports / str(entry.get("file"))
        if not path.is_file():
            result["problems"].append(f"{path}: missing (signed as {_describe(entry)})")
        elif sha256_file(path) != entry.get("sha256"):
            result["problems"].append(f"{path}: changed since it was signed (SHA-256 {sha256_file(path)}, the record "
                                      f"says {entry.get('sha256')})")
        else:
            result["lines"].append(f"{entry['file']}: SHA-256 matches; {_describe(entry)}")
    if entries and not problems:
        try:
            _frozen(folder, entries)
        except ReportError as error:
            result["problems"].append(str(error))
    for path in sorted(reports.glob("report-v*.pdf")):
        if path.name not in {e.get("file") for e in entries}:
            result["problems"].append(f"{path}: no entry in the record (a signing cut short, or an entry removed)")
    result["ok"] = not result["problems"]
    return result


def verify_report(target: str | Path, sessions_dir: str | Path | None = None) -> dict:
    """Verify a session's signed report (``target``: the session folder) or one PDF (``target``: a
    file, looked up in the record beside it, else in every record under ``sessions_dir``).

    Returns ``{"ok", "target", "session_id", "version", "sha256", "entries", "lines", "problems"}``:
    ``ok`` when every file checked is the one signed and the record's chain holds; ``lines`` say
    who signed what when; ``problems`` what does not verify. Raises ReportError for a target that
    is neither a PDF file nor a session folder.
    """
    target = Path(target)
    if target.is_dir():
        return _verify_session(session_folder(target))
    if not target.is_file():
        raise ReportNotFound(f"{target}: no such file or session folder")
    digest = sha256_file(target)
    result: dict[str, Any] = {"ok": False, "target": str(target), "sha256": digest, "session_id": None,
                              "version": None, "entries": [], "lines": [], "problems": []}
    candidates: list[Path] = []
    if target.parent.name == REPORTS_DIR and (target.parent / RECORD_NAME).is_file():
        candidates.append(target.parent.parent)
    if sessions_dir is not None:
        root = Path(sessions_dir)
        if not root.is_dir():
            raise ReportNotFound(f"sessions folder {root}: no such folder")
        candidates += [c for c in _records_under(root) if c.resolve() not in {x.resolve() for x in candidates}]
    if not candidates:
        result["problems"].append(f"{target}: no signature record beside it ({REPORTS_DIR}/{RECORD_NAME}); give the "
                                  f"sessions folder to search")
        return result
    for folder in candidates:
        entries, problems = read_record(folder, strict=False)
        for entry in entries:
            if entry.get("sha256") == digest:
                result.update(session_id=folder.name, version=entry.get("version"),
                              entries=[e for e in entries if e.get("version", 0) <= entry.get("version", 0)])
                later = f" (superseded by v{len(entries)})" if entry.get("version") != len(entries) else ""
                result["lines"] = [f"{target.name} is {entry.get('file')} of session {folder.name}{later}"]
                result["lines"] += [_describe(e) for e in result["entries"]]
                # The file is one signed; it verifies only if its session's record and files do too
                # (an edit anywhere in the record, or a removed entry, leaves nothing to trust).
                result["problems"] = problems or _verify_session(folder)["problems"]
                result["ok"] = not result["problems"]
                return result
    own = candidates[0] if target.parent.name == REPORTS_DIR else None
    signed_as = [e for e in read_record(own, strict=False)[0] if e.get("file") == target.name] if own else []
    if signed_as:
        result["session_id"] = own.name
        result["problems"].append(f"{target}: changed since it was signed (SHA-256 {digest}, the record says "
                                  f"{signed_as[0].get('sha256')})")
    else:
        where = f" under {sessions_dir}" if sessions_dir is not None else " beside it"
        result["problems"].append(f"{target}: not a signed report: no signature record{where} holds its SHA-256 "
                                  f"{digest}")
    return result
