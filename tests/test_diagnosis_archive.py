"""The diagnosis over an archive of sessions, on Dask (an in-process local cluster here): every
session diagnosed, a patient's passive knee stiffness followed across sessions, refusals as rows."""

from __future__ import annotations

import json

import pytest

distributed = pytest.importorskip("dask.distributed")

from app.cli import main  # noqa: E402
from controller.analysis.diagnosis.archive import (  # noqa: E402
    archive_markdown, causes_table_csv, diagnose_archive, find_sessions,
)
from controller.runtime.session import SessionConfig, run_session  # noqa: E402
from tests.diagnosis_cases import TRAJECTORIES  # noqa: E402

# A patient whose passive knee stiffness grows over three weeks, and one clean session.
WEEKS = {"week1": 0.9, "week2": 1.3, "week3": 1.8}


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    root = tmp_path_factory.mktemp("sessions")
    for i, (name, k) in enumerate(WEEKS.items()):
        run_session(SessionConfig(trajectory=TRAJECTORIES["walk"], duration_s=16.0, seed=60 + i, name=name,
                                  effects=[f"passive_stiffness:knee={k}"]), root)
        (root / name / "session.json").write_text(json.dumps({"patient_id": "p-7"}))
    run_session(SessionConfig(trajectory=TRAJECTORIES["sine"], duration_s=16.0, seed=70, name="clean"), root)
    (root / "clean" / "session.json").write_text(json.dumps({"patient_id": "p-8"}))
    short = root / "short"  # a log the diagnosis refuses (under 10 s): a row, not a failure
    run_session(SessionConfig(trajectory=TRAJECTORIES["sine"], duration_s=3.0, seed=71, name="short"), root)
    return root


@pytest.fixture(scope="module")
def client():
    with distributed.Client(processes=False, n_workers=1, threads_per_worker=2,
                            dashboard_address="127.0.0.1:0") as c:
        yield c


def test_every_session_is_diagnosed_and_the_stiffness_followed_across_weeks(archive, client):
    folders = find_sessions(archive)
    assert {f.name for f in folders} == {*WEEKS, "clean", "short"}
    rows = {r.session: r for r in diagnose_archive(folders, client=client)}
    assert rows["clean"].verdict == "no_discrepancy" and rows["clean"].findings == []
    assert rows["short"].verdict is None and "10 s" in rows["short"].error
    for name, k in WEEKS.items():
        first = rows[name].findings[0]
        assert (first["cause"], first["where"]) == ("passive_stiffness", "knee"), rows[name].findings
        assert first["estimate"]["stiffness_nm_per_rad"] == pytest.approx(k, rel=0.25)
    table = archive_markdown(list(rows.values()))
    assert "| passive_stiffness | knee | stiffness_nm_per_rad | 3 |" in table
    lines = causes_table_csv(list(rows.values())).splitlines()
    assert lines[0].startswith("session,start_time,patient_id,verdict,cause")
    assert sum(",passive_stiffness,knee," in line for line in lines) == 3


def test_a_patients_sessions_only(archive):
    assert [f.name for f in find_sessions(archive, "p-7")] == list(WEEKS)  # oldest first
    assert [f.name for f in find_sessions(archive, "p-8")] == ["clean"]
    assert find_sessions(archive, "nobody") == []


def test_the_command_line_writes_the_tables_and_refuses_one_log_flags(archive, tmp_path, capsys):
    assert main(["diagnose", str(archive), "--all", "--patient", "p-8", "--workers", "1", "--quiet",
                 "--out", str(tmp_path / "out")]) == 0
    assert "no_discrepancy" in (tmp_path / "out" / "archive.md").read_text()
    assert (tmp_path / "out" / "archive_causes.csv").read_text().count("\n") == 2
    capsys.readouterr()
    for argv in (["--all", "--write-params", "x.toml"], ["--all", "--patient", "nobody"], ["--out", "x"],
                 ["--all", "--workers", "0"]):
        assert main(["diagnose", str(archive), *argv]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
