"""Session logs in the layout of docs/formats.md: ``log.csv`` and ``meta.json``.

The writer appends one row per control period. In a paced (real-time) session rows go through
a queue to a writer thread, so the control loop never waits on the disk; the thread flushes to
the operating system at least every 50 ms (a crash of the process loses at most that) and syncs
to disk every few seconds and at the end. In a batch run the writer is inline and flushes every
few hundred rows. Memory stays bounded either way: rows leave as they are written.

A session log ends with a ``phase`` column (``approach``, ``run``, ``retreat``: an optional
column of the format); :func:`read_log` returns it as ``SessionLog.phase`` when present.

``meta.json`` is written when the session starts (``ended: "running"``) and replaced
atomically when it ends; a log whose meta still says running was interrupted.

The reader accepts any log in the layout, written by anyone: columns in any order, optional
and unknown columns, and reports a bad file with one line naming what is wrong.
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from controller.model.facts import MUSCLE_NAMES

REQUIRED_COLUMNS: tuple[str, ...] = (
    "time_s",
    "hip_ref_rad",
    "knee_ref_rad",
    "hip_rad",
    "knee_rad",
    *(f"p_cmd_{m}_mpa" for m in MUSCLE_NAMES),
)
MEASURED_PRESSURE_COLUMNS: tuple[str, ...] = tuple(f"p_meas_{m}_mpa" for m in MUSCLE_NAMES)
TORQUE_COLUMNS: tuple[str, ...] = ("tau_ref_hip_nm", "tau_ref_knee_nm")
SATURATION_COLUMN = "saturation_mask"  # bit i: muscle i could not deliver its force
LOG_COLUMNS: tuple[str, ...] = REQUIRED_COLUMNS + MEASURED_PRESSURE_COLUMNS + TORQUE_COLUMNS + (SATURATION_COLUMN,)
ROW_FORMAT = ",".join(["%.6f"] + ["%.9g"] * (len(LOG_COLUMNS) - 2) + ["%d"]) + "\n"
PHASE_COLUMN = "phase"  # approach | run | retreat (text)
PHASE_ROW_FORMAT = ROW_FORMAT[:-1] + ",%s\n"
FLUSH_INTERVAL_S = 0.05  # the threaded writer's longest wait before it hands rows to the OS


class LogError(ValueError):
    """A session log that cannot be read; the message names the file and the problem."""


def log_header(phase: bool = False) -> str:
    """The header line (with its newline) a :class:`LogWriter` writes first."""
    return ",".join(LOG_COLUMNS + ((PHASE_COLUMN,) if phase else ())) + "\n"


class LogWriter:
    """Append rows of ``LOG_COLUMNS`` (then the phase, with ``phase=True``) to a CSV file,
    inline or from a writer thread."""

    def __init__(self, path: str | Path, threaded: bool = False, flush_interval_s: float = FLUSH_INTERVAL_S,
                 sync_interval_s: float = 2.0, rows_per_flush: int = 400, phase: bool = False) -> None:
        if not 0 < flush_interval_s <= FLUSH_INTERVAL_S:
            raise ValueError(f"flush_interval_s must be within (0, {FLUSH_INTERVAL_S}] s, got {flush_interval_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "w", encoding="utf-8", newline="")
        self.phase = bool(phase)
        self.columns = LOG_COLUMNS + ((PHASE_COLUMN,) if phase else ())
        self._format = PHASE_ROW_FORMAT if phase else ROW_FORMAT
        self._file.write(log_header(phase))
        self._file.flush()
        self.rows_written = 0
        self._threaded = threaded
        self._error: BaseException | None = None
        if threaded:
            self._queue: queue.SimpleQueue = queue.SimpleQueue()
            self._flush_interval_s = flush_interval_s
            self._sync_interval_s = sync_interval_s
            self._thread = threading.Thread(target=self._run, name="airgait-log-writer", daemon=True)
            self._thread.start()
        else:
            self._buffer: list[str] = []
            self._rows_per_flush = rows_per_flush

    def append(self, row: Sequence[float]) -> None:
        """Queue or buffer one row (never blocks on the disk in threaded mode)."""
        if self._threaded:
            self._queue.put(row)
        else:
            self._buffer.append(self._format % tuple(row))
            if len(self._buffer) >= self._rows_per_flush:
                self._write_buffer()

    def _write_buffer(self) -> None:
        self._file.write("".join(self._buffer))
        self.rows_written += len(self._buffer)
        self._buffer.clear()
        self._file.flush()

    def _run(self) -> None:
        last_sync = time.monotonic()
        done = False
        fmt = self._format
        try:
            while not done:
                lines: list[str] = []
                try:
                    item = self._queue.get(timeout=self._flush_interval_s)
                    while True:
                        if item is None:
                            done = True
                            break
                        lines.append(fmt % tuple(item))
                        item = self._queue.get_nowait()
                except queue.Empty:
                    pass
                if lines:
                    self._file.write("".join(lines))
                    self.rows_written += len(lines)
                    self._file.flush()
                if time.monotonic() - last_sync > self._sync_interval_s:
                    os.fsync(self._file.fileno())
                    last_sync = time.monotonic()
        except BaseException as error:  # surfaced by close(): a log failure must not pass silently
            self._error = error

    def close(self) -> None:
        """Write everything still queued, sync to disk and close. Raises a writer-thread error."""
        if self._file.closed:
            return
        try:
            if self._threaded:
                self._queue.put(None)
                self._thread.join()
            else:
                self._write_buffer()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        finally:  # a failed write (a full disk) must not leave the file open
            if not self._file.closed:
                try:
                    self._file.close()
                except OSError:
                    pass
        if self._error is not None:
            raise LogError(f"writing {self.path} failed: {self._error}")


def write_meta(path: str | Path, meta: dict) -> None:
    """Write meta.json atomically (a reader never sees half a file)."""
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(meta, indent=2, default=_json_default) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


@dataclass
class SessionLog:
    """A log read back: every numeric column by name, plus the meta data if present."""

    path: Path
    columns: dict[str, np.ndarray]
    meta: dict | None = None
    phase: np.ndarray | None = None  # per row: approach | run | retreat (when the log says)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return len(self.columns["time_s"])

    @property
    def time_s(self) -> np.ndarray:
        return self.columns["time_s"]

    @property
    def commands_mpa(self) -> np.ndarray:
        """Commanded pressures, shape (N, 6), muscle order."""
        return np.stack([self.columns[f"p_cmd_{m}_mpa"] for m in MUSCLE_NAMES], axis=1)

    @property
    def measured_pressures_mpa(self) -> np.ndarray | None:
        if all(c in self.columns for c in MEASURED_PRESSURE_COLUMNS):
            return np.stack([self.columns[c] for c in MEASURED_PRESSURE_COLUMNS], axis=1)
        return None

    @property
    def has_torque(self) -> bool:
        return all(c in self.columns for c in TORQUE_COLUMNS)


def _ends_with_newline(path: Path) -> bool:
    with open(path, "rb") as raw:
        raw.seek(0, os.SEEK_END)
        if raw.tell() == 0:
            return False
        raw.seek(-1, os.SEEK_END)
        return raw.read(1) in (b"\n", b"\r")


def read_log(path: str | Path) -> SessionLog:
    """Read a session log (log.csv, or a session folder holding one)."""
    path = Path(path)
    try:
        return _read_log(path)
    except UnicodeDecodeError as error:
        raise LogError(f"session log {path} is not UTF-8 text (byte 0x{error.object[error.start]:02x} "
                       f"at position {error.start}): not a log.csv") from None
    except csv.Error as error:
        raise LogError(f"session log {path} is not a valid CSV file: {error}") from None


def _read_log(path: Path) -> SessionLog:
    if path.is_dir():
        path = path / "log.csv"
    try:
        handle = open(path, encoding="utf-8", newline="")
    except OSError as error:
        raise LogError(f"cannot read session log {path}: {error.strerror or error}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise LogError(f"session log {path} is empty") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise LogError(f"session log {path} lacks column(s) {', '.join(missing)}")
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise LogError(f"session log {path} repeats column(s) {', '.join(dup)}")
        known = [c for c in LOG_COLUMNS if c in header]
        index = {c: header.index(c) for c in known}
        columns_i = list(index.values())
        parsed: list[list[float]] = []  # rows of the known columns' values
        line_nos: list[int] = []
        phase_i = header.index(PHASE_COLUMN) if PHASE_COLUMN in header else None
        phases: list[str] = []
        rows = ((n, r) for n, r in enumerate(reader, start=2) if r and any(cell.strip() for cell in r))
        pending = next(rows, None)
        while pending is not None:
            line_no, row = pending
            pending = next(rows, None)
            if len(row) < len(header):
                # A crash can cut the last line short (and leaves no newline after it): keep what
                # came before it. A short line anywhere else is a damaged file.
                if pending is None:
                    break
                raise LogError(f"session log {path}, line {line_no}: {len(row)} cells, the header has {len(header)}")
            try:  # the common case at C speed; a bad cell is looked at below
                parsed.append([float(row[i]) for i in columns_i])
                line_nos.append(line_no)
                if phase_i is not None:
                    phases.append(row[phase_i].strip())
                continue
            except ValueError:
                pass
            if pending is None and not _ends_with_newline(path):
                break  # a number cut short on the last line
            for c, i in index.items():
                try:
                    float(row[i])
                except ValueError:
                    raise LogError(f"session log {path}, line {line_no}: column {c} holds '{row[i].strip()}', "
                                   "not a number") from None
    table = np.asarray(parsed, dtype=float).reshape(len(parsed), len(index))
    required = [j for j, c in enumerate(index) if c in REQUIRED_COLUMNS]
    bad_rows = ~np.all(np.isfinite(table[:, required]), axis=1)
    if np.any(bad_rows):
        k = int(np.argmax(bad_rows))
        j = next(j for j in required if not math.isfinite(table[k, j]))
        c = list(index)[j]
        raise LogError(f"session log {path}, line {line_nos[k]}: column {c} is {table[k, j]!r}")
    data = {c: table[:, j] for j, c in enumerate(index)}
    columns = {c: np.ascontiguousarray(v) for c, v in data.items()}
    if len(columns["time_s"]) == 0:
        raise LogError(f"session log {path} has a header but no rows")
    if np.any(np.diff(columns["time_s"]) <= 0):
        bad = int(np.argmax(np.diff(columns["time_s"]) <= 0)) + 3
        raise LogError(f"session log {path}, line {bad}: time_s does not increase")
    meta = None
    meta_path = path.with_name("meta.json")
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except OSError as error:
            raise LogError(f"cannot read session meta {meta_path}: {error.strerror or error}") from None
        except UnicodeDecodeError as error:
            raise LogError(f"session meta {meta_path} is not UTF-8 text (byte 0x{error.object[error.start]:02x} "
                           f"at position {error.start})") from None
        except (json.JSONDecodeError, RecursionError) as error:
            raise LogError(f"session meta {meta_path} is not valid JSON: {error}") from None
        if not isinstance(meta, dict):
            raise LogError(f"session meta {meta_path} is not a JSON object")
    phase = np.asarray(phases, dtype=str) if phase_i is not None else None
    return SessionLog(path=path, columns=columns, meta=meta, phase=phase)
