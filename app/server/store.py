"""The sessions folder and its index.

The folders are the truth: ``<root>/<session_id>/{log.csv,meta.json}`` (docs/formats.md),
``<root>/_patients/<patient_id>.json``, ``<root>/_recordings/<recording_id>.{csv,json}``.
``<root>/index.sqlite`` (the standard library's sqlite3, WAL mode) indexes them for listing and
filtering, and :meth:`Store.reindex` rebuilds it from the folders (``airgait reindex``; the server
does so when it is missing). Its ``summaries`` table caches what app/server/progress.py reads from
a finished session's log (keyed by the files' sizes and times): a cache, never the truth. A session whose meta.json still says ``running`` when no loop runs
it was cut short: it is ``interrupted``, and its log stays readable up to the last flush.

No string a client sends becomes a path unchecked: every id matches its pattern (``ID_PATTERN``:
letters, digits, ``_ . -``, not starting with a dot), and :meth:`Store.session_dir` also checks
that the resolved folder is a direct child of the root.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import re
import sqlite3
import threading
from pathlib import Path
from typing import Any

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,95}$"
_ID = re.compile(ID_PATTERN)
INDEX_NAME = "index.sqlite"
PATIENTS_DIR = "_patients"
RECORDINGS_DIR = "_recordings"
PARAMS_DIR = "_params"
SERVER_FILE = "session.json"  # beside log.csv and meta.json: patient, notes, the API request
UNFINISHED = ("pending", "approaching", "running", "retreating")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY, patient_id TEXT, status TEXT NOT NULL, reason TEXT,
    created TEXT, ended_at TEXT, trajectory_kind TEXT, controller TEXT, notes TEXT
);
CREATE INDEX IF NOT EXISTS sessions_patient ON sessions(patient_id);
CREATE INDEX IF NOT EXISTS sessions_status ON sessions(status);
CREATE TABLE IF NOT EXISTS patients (id TEXT PRIMARY KEY, display_name TEXT, created TEXT, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS recordings (id TEXT PRIMARY KEY, name TEXT, created TEXT, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS summaries (id TEXT PRIMARY KEY, file_key TEXT NOT NULL, data TEXT NOT NULL);
"""


class StoreError(ValueError):
    """An id that is not valid or a record that does not exist."""


def valid_id(value: str) -> bool:
    return isinstance(value, str) and _ID.match(value) is not None and "\x00" not in value


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat()


def json_safe(value: Any) -> Any:
    """JSON without NaN or infinity (null instead): strict JSON for every client."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def read_meta(folder: Path) -> dict | None:
    return _read_json(folder / "meta.json")


def write_server_file(folder: Path, data: dict) -> None:
    """The server's part of a session folder: who it was for, the notes, the request as sent."""
    folder.mkdir(parents=True, exist_ok=True)
    _write_json(folder / SERVER_FILE, data)


class Store:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        for sub in (PATIENTS_DIR, RECORDINGS_DIR, PARAMS_DIR):
            (self.root / sub).mkdir(exist_ok=True)
        self._lock = threading.RLock()
        index = self.root / INDEX_NAME
        missing = not index.exists()
        self._db = sqlite3.connect(index, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.executescript(_SCHEMA)
        if missing:
            self.reindex()

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------------------ paths
    def session_dir(self, session_id: str) -> Path:
        if not valid_id(session_id):
            raise StoreError(f"session id '{session_id[:100]}' does not match {ID_PATTERN}")
        folder = (self.root / session_id).resolve()
        if folder.parent != self.root:
            raise StoreError(f"session id '{session_id}' is not a folder of the sessions folder")
        return folder

    def recording_path(self, recording_id: str) -> Path:
        if not valid_id(recording_id):
            raise StoreError(f"recording id '{recording_id[:100]}' does not match {ID_PATTERN}")
        path = (self.root / RECORDINGS_DIR / f"{recording_id}.csv").resolve()
        if path.parent != self.root / RECORDINGS_DIR:
            raise StoreError(f"recording id '{recording_id}' is not a recording")
        return path

    def params_path(self, name: str) -> Path:
        if not valid_id(name) or not name.endswith(".toml"):
            raise StoreError(f"parameter file name '{name[:100]}' must be a plain name ending in .toml")
        path = (self.root / PARAMS_DIR / name).resolve()
        if path.parent != self.root / PARAMS_DIR:
            raise StoreError(f"parameter file '{name}' is not in the parameters folder")
        return path

    # ---------------------------------------------------------------------------- reindex
    def reindex(self, live_ids: frozenset[str] = frozenset()) -> dict:
        """Rebuild the index from the folders. Sessions not live and not finished: interrupted."""
        sessions, patients, recordings = [], [], []
        for folder in sorted(p for p in self.root.iterdir() if p.is_dir() and valid_id(p.name)):
            meta = read_meta(folder)
            if meta is None or not isinstance(meta, dict) or not (folder / "log.csv").exists():
                continue
            status = meta.get("ended") or "interrupted"
            reason = meta.get("reason")
            if status == "running" and folder.name not in live_ids:
                status, reason = self._mark_interrupted(folder, meta)
            request = meta.get("request") or {}
            server = _read_json(folder / SERVER_FILE) or {}
            sessions.append((folder.name, server.get("patient_id"), status, reason, meta.get("start_time"),
                             meta.get("end_time"), (meta.get("trajectory") or {}).get("kind"),
                             (meta.get("controller") or {}).get("name") or request.get("controller"),
                             server.get("notes")))
        for path in sorted((self.root / PATIENTS_DIR).glob("*.json")):
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(data, dict) and data.get("id") == path.stem and valid_id(path.stem):
                patients.append((path.stem, data.get("display_name"), data.get("created"), json.dumps(data)))
        for path in sorted((self.root / RECORDINGS_DIR).glob("*.json")):
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(data, dict) and valid_id(path.stem) and path.with_suffix(".csv").exists():
                recordings.append((path.stem, data.get("name"), data.get("created"), json.dumps(data)))
        with self._lock:
            db = self._db
            db.execute("BEGIN")
            db.execute("DELETE FROM sessions")
            db.execute("DELETE FROM patients")
            db.execute("DELETE FROM recordings")
            db.executemany("INSERT INTO sessions VALUES (?,?,?,?,?,?,?,?,?)", sessions)
            db.executemany("INSERT INTO patients VALUES (?,?,?,?)", patients)
            db.executemany("INSERT INTO recordings VALUES (?,?,?,?)", recordings)
            db.execute("COMMIT")
        return {"sessions": len(sessions), "patients": len(patients), "recordings": len(recordings)}

    def _mark_interrupted(self, folder: Path, meta: dict) -> tuple[str, str]:
        reason = "the server stopped before the session ended; the log holds what was written up to then"
        meta = dict(meta, ended="interrupted", reason=reason)
        try:
            _write_json(folder / "meta.json", meta)
        except OSError:
            pass
        return "interrupted", reason

    def mark_unfinished_interrupted(self) -> int:
        """At start-up no loop runs: every unfinished session in the index was cut short."""
        with self._lock:
            rows = self._db.execute(
                f"SELECT id FROM sessions WHERE status IN ({','.join('?' * len(UNFINISHED))})", UNFINISHED).fetchall()
        for row in rows:
            folder = self.session_dir(row["id"])
            meta = read_meta(folder) or {}
            if meta.get("ended") in (None, "running"):
                _, reason = self._mark_interrupted(folder, meta) if meta else ("interrupted", "no meta.json")
            else:
                reason = meta.get("reason")
            status = meta.get("ended") if meta.get("ended") not in (None, "running") else "interrupted"
            self.update_session(row["id"], status=status, reason=reason)
        return len(rows)

    # --------------------------------------------------------------------------- sessions
    def add_session(self, row: dict) -> None:
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO sessions VALUES (?,?,?,?,?,?,?,?,?)",
                             (row["id"], row.get("patient_id"), row["status"], row.get("reason"), row.get("created"),
                              row.get("ended_at"), row.get("trajectory_kind"), row.get("controller"),
                              row.get("notes")))

    def update_session(self, session_id: str, **fields: Any) -> None:
        allowed = {"status", "reason", "ended_at"}
        sets = [(k, v) for k, v in fields.items() if k in allowed]
        if not sets:
            return
        with self._lock:
            self._db.execute(f"UPDATE sessions SET {', '.join(f'{k} = ?' for k, _ in sets)} WHERE id = ?",
                             [v for _, v in sets] + [session_id])

    def get_session(self, session_id: str) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM sessions WHERE id = ?", (session_id,)).fetchone()
        return dict(row) if row else None

    def list_sessions(self, patient_id: str | None, status: str | None, limit: int, offset: int) -> tuple[list, int]:
        where, args = [], []
        if patient_id is not None:
            where.append("patient_id = ?")
            args.append(patient_id)
        if status is not None:
            where.append("status = ?")
            args.append(status)
        clause = f" WHERE {' AND '.join(where)}" if where else ""
        with self._lock:
            total = self._db.execute(f"SELECT COUNT(*) FROM sessions{clause}", args).fetchone()[0]
            rows = self._db.execute(f"SELECT * FROM sessions{clause} ORDER BY created DESC, id DESC LIMIT ? OFFSET ?",
                                    args + [limit, offset]).fetchall()
        return [dict(r) for r in rows], int(total)

    def patient_sessions(self, patient_id: str, statuses: tuple[str, ...]) -> list[dict]:
        """Every session of a patient with one of ``statuses``, oldest first."""
        with self._lock:
            rows = self._db.execute(
                f"SELECT * FROM sessions WHERE patient_id = ? AND status IN ({','.join('?' * len(statuses))}) "
                "ORDER BY created ASC, id ASC", (patient_id, *statuses)).fetchall()
        return [dict(r) for r in rows]

    # ------------------------------------------------------------- summaries (a cache)
    def get_summary(self, session_id: str, file_key: str) -> dict | None:
        """What app/server/progress.py read from a session's files, if they have not changed since
        (``file_key``: their sizes and modification times). A cache: reindex may drop it."""
        with self._lock:
            row = self._db.execute("SELECT file_key, data FROM summaries WHERE id = ?", (session_id,)).fetchone()
        if row is None or row["file_key"] != file_key:
            return None
        try:
            data = json.loads(row["data"])
        except ValueError:
            return None
        return data if isinstance(data, dict) else None

    def put_summary(self, session_id: str, file_key: str, data: dict) -> None:
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO summaries VALUES (?,?,?)",
                             (session_id, file_key, json.dumps(json_safe(data), allow_nan=False)))

    # --------------------------------------------------------------------------- patients
    def get_patient(self, patient_id: str) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT data FROM patients WHERE id = ?", (patient_id,)).fetchone()
        return json.loads(row["data"]) if row else None

    def put_patient(self, data: dict) -> None:
        if not valid_id(data["id"]):
            raise StoreError(f"patient id '{data['id']}' does not match {ID_PATTERN}")
        _write_json(self.root / PATIENTS_DIR / f"{data['id']}.json", data)
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO patients VALUES (?,?,?,?)",
                             (data["id"], data.get("display_name"), data.get("created"), json.dumps(data)))

    def list_patients(self) -> list[dict]:
        with self._lock:
            rows = self._db.execute("SELECT data FROM patients ORDER BY id").fetchall()
        return [json.loads(r["data"]) for r in rows]

    # ------------------------------------------------------------------------- recordings
    def put_recording(self, recording_id: str, text: str, info: dict) -> None:
        path = self.recording_path(recording_id)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        _write_json(path.with_suffix(".json"), info)
        with self._lock:
            self._db.execute("INSERT OR REPLACE INTO recordings VALUES (?,?,?,?)",
                             (recording_id, info.get("name"), info.get("created"), json.dumps(info)))

    def get_recording(self, recording_id: str) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT data FROM recordings WHERE id = ?", (recording_id,)).fetchone()
        return json.loads(row["data"]) if row else None

    def list_recordings(self) -> list[dict]:
        with self._lock:
            rows = self._db.execute("SELECT data FROM recordings ORDER BY created DESC, id").fetchall()
        return [json.loads(r["data"]) for r in rows]
