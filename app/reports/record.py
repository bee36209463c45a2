"""A session's signature record: ``<session>/reports/record.json``, a hash chain of entries.

Each entry (a signature or an addendum) says who (user name and display name), when (UTC), what it
means (``reviewed``, ``approved``; an addendum's author may add one of them), which file it signed
(``report-v<version>.pdf``) and that file's SHA-256, and holds ``prev_hash`` (the previous
entry's ``hash``; 64 zeros for the first) and its own ``hash``: the SHA-256 of its canonical JSON
without ``hash``. Editing, reordering or removing any entry but the last breaks the chain;
removing the last leaves its PDF without an entry, which verification reports; rewriting the
whole chain is what the server's audit trail (which records each entry's hash) catches.

The record is only ever extended: :func:`append_entry` writes the old entries and one new one to
a temporary file, syncs it to disk, renames it over the record and syncs the folder, so after a
crash the record is the old one or the new one, never a mix. A lock on ``reports/.lock``
serializes writers (two therapists signing at once: one signs, the other is told it is signed).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
from pathlib import Path
from typing import BinaryIO, Iterator

from .data import ReportError, canonical_json

RECORD_FORMAT = "airgait-report-record/1"
REPORTS_DIR = "reports"
RECORD_NAME = "record.json"
ZERO_HASH = "0" * 64
KINDS = ("signature", "addendum")


def reports_dir(session_dir: Path) -> Path:
    return Path(session_dir) / REPORTS_DIR


def pdf_name(version: int) -> str:
    return f"report-v{version}.pdf"


def entry_hash(entry: dict) -> str:
    return hashlib.sha256(canonical_json({k: v for k, v in entry.items() if k != "hash"})).hexdigest()


@contextlib.contextmanager
def atomic_file(path: Path) -> Iterator[BinaryIO]:
    """A binary file that becomes ``path`` whole or not at all: written to a temporary file in the
    same folder, synced, renamed over ``path``, the folder synced. An exception leaves ``path`` as
    it was (and no temporary file)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    folder = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(folder)
    finally:
        os.close(folder)


def write_atomic(path: Path, data: bytes) -> None:
    """``data`` to ``path`` so that a crash leaves the old file or the new one (:func:`atomic_file`)."""
    with atomic_file(path) as handle:
        handle.write(data)


@contextlib.contextmanager
def locked(session_dir: Path) -> Iterator[Path]:
    """The session's reports folder (made if missing), held under an exclusive lock."""
    folder = reports_dir(session_dir)
    folder.mkdir(exist_ok=True)
    with open(folder / ".lock", "a+b") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield folder
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def chain_problems(entries: list, session_id: str) -> list[str]:
    """What is wrong with a record's entries (empty: the chain holds)."""
    problems = []
    prev = ZERO_HASH
    for n, entry in enumerate(entries, start=1):
        where = f"entry {n}"
        if not isinstance(entry, dict):
            problems.append(f"{where}: not a JSON object")
            break
        if entry.get("seq") != n or entry.get("version") != n:
            problems.append(f"{where}: seq/version {entry.get('seq')}/{entry.get('version')}, expected {n}")
        if entry.get("kind") not in KINDS or (n == 1) != (entry.get("kind") == "signature"):
            problems.append(f"{where}: kind {entry.get('kind')!r} (the first entry signs, the others are addenda)")
        if entry.get("session_id") != session_id:
            problems.append(f"{where}: session {entry.get('session_id')!r}, not {session_id!r}")
        if entry.get("file") != pdf_name(n):
            problems.append(f"{where}: file {entry.get('file')!r}, expected {pdf_name(n)}")
        if entry.get("prev_hash") != prev:
            problems.append(f"{where}: prev_hash does not match the entry before it (an entry edited, removed "
                            f"or reordered)")
        try:
            recomputed = entry_hash(entry)
        except (TypeError, ValueError):
            recomputed = None
        if entry.get("hash") != recomputed:
            problems.append(f"{where}: hash does not match its content (the entry was edited)")
        prev = entry.get("hash")
    return problems


def read_record(session_dir: Path, strict: bool = True) -> tuple[list[dict], list[str]]:
    """(entries, problems) of a session's record; no record is no entries. With ``strict`` a
    record that does not verify is a ReportError (nothing is signed on top of a broken chain)."""
    path = reports_dir(session_dir) / RECORD_NAME
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return [], []
    except (UnicodeDecodeError, ValueError) as error:
        problems = [f"{path}: not a JSON record ({error})"]
    else:
        if not isinstance(raw, dict) or raw.get("format") != RECORD_FORMAT or not isinstance(raw.get("entries"), list):
            problems = [f"{path}: not a signature record (format {RECORD_FORMAT} with entries)"]
        else:
            problems = chain_problems(raw["entries"], Path(session_dir).name)
            if not problems:
                return raw["entries"], []
            problems = [f"{path}: {p}" for p in problems]
    if strict:
        raise ReportError(f"{problems[0]}; the record does not verify, so nothing more is signed on it")
    entries = raw.get("entries") if isinstance(raw, dict) and isinstance(raw.get("entries"), list) else []
    return [e for e in entries if isinstance(e, dict)], problems


def append_entry(session_dir: Path, entries: list[dict], entry: dict) -> dict:
    """Extend the record (already read and verified: ``entries``) by ``entry``, chained and
    hashed; written atomically. Returns the entry as stored. Call under :func:`locked`."""
    n = len(entries) + 1
    entry = {"seq": n, "version": n, "session_id": Path(session_dir).name, **entry, "file": pdf_name(n),
             "prev_hash": entries[-1]["hash"] if entries else ZERO_HASH}
    entry["hash"] = entry_hash(entry)
    record = {"format": RECORD_FORMAT, "session_id": Path(session_dir).name, "entries": [*entries, entry]}
    write_atomic(reports_dir(session_dir) / RECORD_NAME,
                 (json.dumps(record, indent=2, ensure_ascii=False, allow_nan=False) + "\n").encode("utf-8"))
    return entry
