"""Diagnosis over an archive of sessions, on Dask: every log, then causes and estimates across them.

    airgait diagnose sessions/ --all [--patient ID] [--scheduler ADDRESS] [--workers N] [--out DIR]

Each session folder (one holding ``log.csv``) is diagnosed on its own, as ``airgait diagnose``
does it, by a task on a ``dask.distributed`` cluster: a local one by default (processes on this
computer), or an existing scheduler when an address is given, so that a lab's archive goes to its
cluster unchanged. The table across sessions (one row per session: verdict, the causes found and
their estimates, held-out RMSE of the nominal and the extended model, time) is what shows, for
example, a patient's passive knee stiffness over weeks.

Dask is an optional extra (``pip install -e '.[archive]'``); the single-log path does not need it.
A log the diagnosis refuses is a row with its one-line reason, never a failed archive.
"""

from __future__ import annotations

import csv
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

LOG_NAME = "log.csv"
SERVER_FILE = "session.json"  # written by the session server beside log.csv: its patient


class ArchiveError(ValueError):
    """An archive that cannot be diagnosed (no sessions, no Dask, a scheduler out of reach)."""


@dataclass
class SessionDiagnosis:
    """One session's row of the archive table."""

    session: str
    folder: str
    start_time: str | None = None
    patient_id: str | None = None
    verdict: str | None = None  # None: refused (see error)
    findings: list[dict] = field(default_factory=list)
    rmse_nominal_rad: dict | None = None
    rmse_extended_rad: dict | None = None
    seconds: float = 0.0
    error: str | None = None

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def find_sessions(root: str | Path, patient_id: str | None = None) -> list[Path]:
    """Session folders under ``root`` (those holding a log.csv), oldest first (by meta.json's
    start time, then name); only the patient's when ``patient_id`` is given (the server's
    session.json says whose a session is)."""
    root = Path(root)
    if not root.is_dir():
        raise ArchiveError(f"{root} is not a folder of sessions")
    folders = sorted({p.parent for p in root.rglob(LOG_NAME)})
    if patient_id is not None:
        folders = [f for f in folders if _read_json(f / SERVER_FILE).get("patient_id") == patient_id]

    def key(folder: Path):
        return (str(_read_json(folder / "meta.json").get("start_time") or ""), folder.name)

    return sorted(folders, key=key)


def diagnose_session(folder: str, params_file: str | None = None) -> SessionDiagnosis:
    """Diagnose one session folder (a Dask task: plain arguments in, a plain record out)."""
    from controller.analysis.diagnosis import DiagnosisError, check_session_log, diagnose
    from controller.model.params import ParameterError
    from controller.runtime.files import load_params
    from controller.runtime.logs import LogError, read_log

    path = Path(folder)
    meta = _read_json(path / "meta.json")
    row = SessionDiagnosis(session=path.name, folder=str(path), start_time=meta.get("start_time"),
                           patient_id=_read_json(path / SERVER_FILE).get("patient_id"))
    t0 = time.perf_counter()
    try:
        params = load_params(params_file)
        log = read_log(path)
        data = check_session_log(log)
        diag = diagnose(data, params)
    except (DiagnosisError, LogError, ParameterError) as error:
        row.error = str(error)
    else:
        row.verdict = diag.verdict
        row.findings = [f.as_dict() for f in diag.findings]
        row.rmse_nominal_rad = dict(diag.rmse_nominal_rad)
        row.rmse_extended_rad = dict(diag.rmse_extended_rad)
    row.seconds = time.perf_counter() - t0
    return row


def _client(scheduler: str | None, workers: int | None):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ArchiveError("the archive mode runs on Dask, which is not installed: "
                           "pip install -e '.[archive]' (the single-log diagnosis does not need it)") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as error:
            raise ArchiveError(f"cannot reach the Dask scheduler at {scheduler}: {error}") from None
    # Loopback only: the scheduler, the workers and the (unused) dashboard listen on this computer.
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                           dashboard_address="127.0.0.1:0")
    return Client(cluster), cluster


def diagnose_archive(folders: Iterable[Path], params_file: str | None = None, *, client=None,
                     scheduler: str | None = None, workers: int | None = None,
                     progress: Callable[[SessionDiagnosis, int, int], None] | None = None) -> list[SessionDiagnosis]:
    """Diagnose every session folder on a Dask cluster; rows in the folders' order.

    ``client``: an existing ``dask.distributed.Client`` (tests pass an in-process one); else one
    is made for ``scheduler`` (an address) or a local cluster of ``workers`` processes, and
    closed afterwards. ``progress(row, done, total)`` is called as each session finishes.
    """
    folders = [str(f) for f in folders]
    if not folders:
        raise ArchiveError("no session folders (folders holding a log.csv) to diagnose")
    own, cluster = (None, None) if client is not None else _client(scheduler, workers)
    client = client if client is not None else own
    try:
        from dask.distributed import as_completed

        futures = {client.submit(diagnose_session, f, params_file, pure=False): i for i, f in enumerate(folders)}
        rows: list[SessionDiagnosis | None] = [None] * len(folders)
        for done, future in enumerate(as_completed(futures), start=1):
            row = future.result()
            rows[futures[future]] = row
            if progress is not None:
                progress(row, done, len(folders))
        return [r for r in rows if r is not None]
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()


# ----------------------------------------------------------------------------- tables
def _estimate(finding: dict) -> tuple[str, float]:
    key, value = next(iter(finding["estimate"].items()))
    return key, float(value)


def causes_table_csv(rows: list[SessionDiagnosis]) -> str:
    """One line per finding (and one per session without any): session, start time, patient,
    verdict, cause, where, estimate key and value, held-out gain; for plotting a cause over time."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["session", "start_time", "patient_id", "verdict", "cause", "where", "estimate_key",
                "estimate", "gain_percent", "error"])
    for r in rows:
        if not r.findings:
            w.writerow([r.session, r.start_time or "", r.patient_id or "", r.verdict or "refused", "", "", "", "",
                        "", r.error or ""])
        for f in r.findings:
            key, value = _estimate(f)
            w.writerow([r.session, r.start_time or "", r.patient_id or "", r.verdict, f["cause"], f["where"], key,
                        f"{value:.6g}", f"{float(f['gain_percent']):.1f}", ""])
    return out.getvalue()


def archive_markdown(rows: list[SessionDiagnosis]) -> str:
    """The table a person reads: per session the verdict and what was found; then per cause and
    place, its estimates across sessions (first, last, range)."""
    lines = ["# Diagnosis across sessions", "",
             f"{len(rows)} sessions; {sum(r.verdict is None for r in rows)} refused.", "",
             "| session | start | verdict | findings | held-out RMSE nominal -> extended [mrad] | time [s] |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if r.verdict is None:
            lines.append(f"| {r.session} | {r.start_time or '-'} | refused | {r.error} | - | {r.seconds:.1f} |")
            continue
        found = "; ".join(f"{f['cause']} at {f['where']}: {_estimate(f)[0]} = {_estimate(f)[1]:.4g}"
                          for f in r.findings) or "none"
        nom, ext = r.rmse_nominal_rad or {}, r.rmse_extended_rad or {}
        rmse = (f"{1000 * max(nom.values()):.1f} -> {1000 * max(ext.values()):.1f}" if nom and ext else "-")
        lines.append(f"| {r.session} | {r.start_time or '-'} | {r.verdict} | {found} | {rmse} | {r.seconds:.1f} |")
    series: dict[tuple[str, str, str], list[float]] = {}
    for r in rows:
        for f in r.findings:
            key, value = _estimate(f)
            series.setdefault((f["cause"], f["where"], key), []).append(value)
    if series:
        lines += ["", "## Causes across sessions", "", "| cause | where | estimate | sessions | first | last | min | max |",
                  "|---|---|---|---|---|---|---|---|"]
        for (cause, where, key), values in sorted(series.items()):
            lines.append(f"| {cause} | {where} | {key} | {len(values)} | {values[0]:.4g} | {values[-1]:.4g} | "
                         f"{min(values):.4g} | {max(values):.4g} |")
    times = [r.seconds for r in rows]
    lines += ["", f"Time per log: median {sorted(times)[len(times) // 2]:.1f} s, max {max(times):.1f} s."]
    return "\n".join(lines) + "\n"
