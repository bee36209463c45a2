"""A patient's sessions as one zip, for another lab or a study.

Layout of the zip::

    manifest.json            what it holds: patient id, sessions, every file with its size and SHA-256
    SHA256SUMS               the same hashes (manifest.json's too), for ``sha256sum -c``
    patient.json             the patient's record (``_patients/<id>.json``); without names: no
                             ``display_name`` and no ``notes`` (free text that may name the patient)
    sessions/<id>/log.csv, meta.json, events.jsonl, diagnosis.json, session.json (without names: no
                             ``notes``, its own or its request's), reports/ (the signed PDFs, their
                             record, the frozen data and figures: ``airgait report verify`` works on
                             the unpacked folder)

Display names and free-text notes only when asked (``with_names``). The signed reports go as they
were signed (a report never holds the patient's display name; its therapist's note is part of
what was signed). Sessions are the patient's by the server's ``session.json``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import json
import re
import zipfile
from pathlib import Path
from typing import BinaryIO

from .data import SERVER_FILE, ReportError, ReportNotFound, read_json_object
from .record import RECORD_NAME, REPORTS_DIR, atomic_file
from .signing import Audit, no_audit

EXPORT_FORMAT = "airgait-export/1"
SESSION_FILES = ("log.csv", "meta.json", "events.jsonl", "diagnosis.json", SERVER_FILE)
PATIENT_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,95}")  # the server's ID_PATTERN
NAME_FIELDS = ("display_name", "notes")


def _json_bytes(value) -> bytes:
    return (json.dumps(value, indent=2, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8")


def _without_names(value):
    """``value`` without any ``display_name`` or ``notes`` key, at any depth (session.json holds the
    notes twice: its own and its request's)."""
    if isinstance(value, dict):
        return {k: _without_names(v) for k, v in value.items() if k not in NAME_FIELDS}
    if isinstance(value, list):
        return [_without_names(v) for v in value]
    return value


def _report_files(folder: Path) -> list[Path]:
    reports = folder / REPORTS_DIR
    if not (reports / RECORD_NAME).is_file():
        return []
    return sorted(p for p in reports.rglob("*") if p.is_file() and not p.name.startswith("."))


def patient_sessions(sessions_dir: str | Path, patient_id: str) -> list[Path]:
    """The patient's session folders, oldest first (the diagnosis archive's own search)."""
    from controller.analysis.diagnosis.archive import ArchiveError, find_sessions

    try:
        return find_sessions(sessions_dir, patient_id)
    except ArchiveError as error:
        raise ReportNotFound(f"sessions folder: {error}") from None


def export_patient(sessions_dir: str | Path, patient_id: str, out: BinaryIO, with_names: bool = False,
                   audit: Audit = no_audit) -> dict:
    """Write the zip of ``patient_id``'s sessions to ``out``; returns its manifest. Refused: an id
    that is not a plain id, a patient with neither a record nor a session."""
    if not isinstance(patient_id, str) or not PATIENT_ID.fullmatch(patient_id):
        raise ReportError(f"patient {str(patient_id)[:40]!r}: not a patient id (letters, digits, _ . -)")
    root = Path(sessions_dir)
    if not root.is_dir():
        raise ReportNotFound(f"sessions folder {root}: no such folder")
    folders = patient_sessions(root, patient_id)
    record_path = root / "_patients" / f"{patient_id}.json"
    patient = read_json_object(record_path, problems := [])
    if patient is None and not folders:
        raise ReportNotFound(f"patient {patient_id}: no patient record ({record_path}) and no session of this patient "
                             f"under {root}")
    left_out = [] if with_names else [f"patient.json: {', '.join(NAME_FIELDS)}",
                                      f"{SERVER_FILE}: {', '.join(NAME_FIELDS)} (its request's too)"]
    entries: list[tuple[str, bytes | Path]] = []
    if patient is not None:
        if not with_names:
            patient = _without_names(patient)
        entries.append(("patient.json", _json_bytes(patient)))
    sessions = []
    for folder in folders:
        prefix = f"sessions/{folder.name}/"
        for name in SESSION_FILES:
            path = folder / name
            if not path.is_file():
                continue
            if name == SERVER_FILE and not with_names:
                server = read_json_object(path, problems)
                if server is None:
                    continue
                entries.append((prefix + name, _json_bytes(_without_names(server))))
            else:
                entries.append((prefix + name, path))
        reports = _report_files(folder)
        entries += [(prefix + p.relative_to(folder).as_posix(), p) for p in reports]
        meta = read_json_object(folder / "meta.json", problems) or {}
        record = read_json_object(folder / REPORTS_DIR / RECORD_NAME, problems) or {}
        signed = len(record.get("entries") or []) if reports else 0
        sessions.append({"id": folder.name, "start_time": meta.get("start_time"), "ended": meta.get("ended"),
                         "report": f"signed, {signed} version{'s' if signed != 1 else ''}" if signed else "not signed"})
    files = []
    sums = []
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for arcname, source in entries:
            digest = hashlib.sha256()
            size = 0
            if isinstance(source, Path):
                info = zipfile.ZipInfo.from_file(source, arcname)
                info.compress_type = zipfile.ZIP_DEFLATED
                with open(source, "rb") as src, archive.open(info, "w") as dst:
                    for chunk in iter(lambda: src.read(1 << 20), b""):
                        digest.update(chunk)
                        size += len(chunk)
                        dst.write(chunk)
            else:
                archive.writestr(arcname, source)
                digest.update(source)
                size = len(source)
            files.append({"path": arcname, "bytes": size, "sha256": digest.hexdigest()})
            sums.append(f"{digest.hexdigest()}  {arcname}")
        manifest = {"format": EXPORT_FORMAT, "patient_id": patient_id, "with_names": bool(with_names),
                    "left_out": left_out,
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
                    "software": _version(), "sessions": sessions, "files": files, "problems": problems}
        manifest_bytes = _json_bytes(manifest)
        archive.writestr("manifest.json", manifest_bytes)
        sums.append(f"{hashlib.sha256(manifest_bytes).hexdigest()}  manifest.json")
        archive.writestr("SHA256SUMS", "\n".join(sums) + "\n")
    audit("patient.export", patient_id,
          {"sessions": len(sessions), "files": len(files), "with_names": bool(with_names)})
    return manifest


def _version() -> str:
    from controller import __version__

    return __version__


def export_patient_zip(sessions_dir: str | Path, patient_id: str, with_names: bool = False,
                       audit: Audit = no_audit) -> bytes:
    """The zip as bytes (``GET /api/patients/{id}/export.zip``)."""
    buffer = io.BytesIO()
    export_patient(sessions_dir, patient_id, buffer, with_names, audit)
    return buffer.getvalue()


def write_patient_export(sessions_dir: str | Path, patient_id: str, out_path: str | Path, with_names: bool = False,
                         audit: Audit = no_audit) -> dict:
    """The zip written to ``out_path`` (whole or not at all: a temporary file renamed); its manifest."""
    out_path = Path(out_path)
    if out_path.is_dir():
        raise ReportError(f"--out {out_path}: is a folder; give the zip's file name")
    if not out_path.parent.is_dir():
        raise ReportError(f"--out {out_path}: no such folder {out_path.parent}")
    with atomic_file(out_path) as handle:
        return export_patient(sessions_dir, patient_id, handle, with_names, audit)


__all__ = ["export_patient", "export_patient_zip", "patient_sessions", "write_patient_export"]
