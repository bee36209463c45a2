"""Session reports (app/reports, docs/reports.md): the PDF and the page from a real simulated
session, read back and checked against numbers computed here from its log.csv; sign-off, locking,
addenda, verification and tampering; a crash while signing; the patient's export.

One 10 s session is simulated and diagnosed once (``airgait simulate`` with a hidden 0.5 kg on
the shank, then ``airgait diagnose``: a verdict with a finding); events.jsonl is written by hand
as the server writes it (two adjustments, an alarm and its acknowledgement), and session.json and
the patient's record as the server keeps them, with a display name that must never show. Each
test works on its own copy of the folder.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
import shutil
import threading
import zipfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from app import reports
from app.reports import ReportConflict, ReportError
from controller.runtime.logs import read_log
from tests.cli_helpers import run

pypdf = pytest.importorskip("pypdf", reason="the PDF text is read back with pypdf (the test extra)")

PATIENT = "p-7"
DISPLAY_NAME = "Jens Jensen-Kowalski"
PATIENT_NOTES = "Jens prefers the left side"
SESSION_NOTES = "Jens was tired"
ADJUSTMENTS = [  # as controller/runtime/events.py (issue 17) writes them: one line per field
    {"time_s": 3.2975, "kind": "adjust", "user": "anna", "field": "hip_amplitude_fraction", "old": 1.0, "new": 0.7,
     "unit": "fraction of the set hip amplitude", "ramp_s": 0.8, "ramp_end_s": 4.0975, "request_id": 1},
    {"time_s": 6.125, "kind": "adjust", "user": "anna", "field": "base_force_n", "old": 60.0, "new": 80.0,
     "unit": "N (co-contraction)", "ramp_s": 0.8, "ramp_end_s": 6.925, "request_id": 2},
]
ALARM = {"time_s": 7.5, "kind": "alarm", "user": "system", "priority": "medium", "code": "tracking_error",
         "text": "knee tracking error above the limit"}
ACK = {"time_s": 8.25, "kind": "ack", "user": "bob", "code": "tracking_error"}


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A sessions folder with one finished, diagnosed session of patient p-7 (its path)."""
    root = tmp_path_factory.mktemp("sessions")
    code = run_quiet("simulate", "--trajectory", "sine", "--frequency", "0.5", "--duration", "10", "--controller",
                     "feedback", "--effects", "extra_mass:shank=0.5", "--out", root, "--name", "s1")
    assert code == 0
    folder = root / "s1"
    assert run_quiet("diagnose", folder, "--json", folder / "diagnosis.json", "--quiet") == 0
    (folder / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in [ADJUSTMENTS[0], ADJUSTMENTS[1],
                                                                                ALARM, ACK]))
    (folder / "session.json").write_text(json.dumps({"format": "airgait-server-session/1", "patient_id": PATIENT,
                                                     "notes": SESSION_NOTES, "request": {
                                                         "duration_s": 10, "patient_id": PATIENT,
                                                         "notes": SESSION_NOTES}}))
    (root / "_patients").mkdir()
    (root / "_patients" / f"{PATIENT}.json").write_text(json.dumps(
        {"id": PATIENT, "display_name": DISPLAY_NAME, "notes": PATIENT_NOTES, "settings": {}, "created": "2026"}))
    return root


def run_quiet(*argv) -> int:
    from app.cli import main

    import contextlib

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main([str(a) for a in argv])


@pytest.fixture
def session(made, tmp_path) -> Path:
    """A fresh copy of the sessions folder; the session's folder in it."""
    root = tmp_path / "sessions"
    shutil.copytree(made, root)
    return root / "s1"


@pytest.fixture(scope="module")
def made_signed(made, tmp_path_factory):
    """The sessions folder with s1's report signed (reviewed, Anna Berg) and one addendum (bob)."""
    root = tmp_path_factory.mktemp("signed") / "sessions"
    shutil.copytree(made, root)
    reports.sign_report(root / "s1", ("anna", "Anna Berg"), "reviewed")
    reports.add_addendum(root / "s1", ("bob", ""), "Seen.")
    return root


@pytest.fixture
def signed(made_signed, tmp_path) -> Path:
    """A fresh copy of the signed session's folder (v1 signed, v2 its addendum)."""
    root = tmp_path / "sessions"
    shutil.copytree(made_signed, root)
    return root / "s1"


def pdf_text(pdf: bytes) -> str:
    text = "\n".join(page.extract_text() for page in pypdf.PdfReader(io.BytesIO(pdf)).pages)
    return " ".join(text.split())


class _Text(HTMLParser):
    def __init__(self):
        super().__init__()
        self.parts: list[str] = []
        self.tags: set[str] = set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)

    def handle_data(self, data):
        self.parts.append(data)


def html_text(page: bytes) -> tuple[str, set[str]]:
    parser = _Text()
    parser.feed(page.decode("utf-8"))
    return " ".join(" ".join(parser.parts).split()), parser.tags


def expected_numbers(folder: Path) -> list[str]:
    """What the report must say, computed here from log.csv and the hand-written files."""
    log = read_log(folder / "log.csv")
    t = log.time_s
    settled = t >= t[0] + 1.0  # the metrics' settling interval (controller/control/metrics.py)
    texts = []
    for joint in ("hip", "knee"):
        err = log[f"{joint}_ref_rad"][settled] - log[f"{joint}_rad"][settled]
        rmse = float(np.sqrt(np.mean(err ** 2)))
        texts.append(f"{joint} {1000 * rmse:.1f} mrad ({math.degrees(rmse):.2f}\u00b0)")  # the RMSE row
        lo, hi = float(np.min(log[f"{joint}_rad"])), float(np.max(log[f"{joint}_rad"]))
        if joint == "hip":  # clinical hip flexion = 90 deg - th1
            flex = sorted((90 - math.degrees(hi), 90 - math.degrees(lo)))
        else:
            flex = [math.degrees(lo), math.degrees(hi)]
        texts.append(f"{lo:.3f} .. {hi:.3f} rad (flexion {flex[0]:.1f} .. {flex[1]:.1f}\u00b0)")
    first, second = ADJUSTMENTS
    texts += [f"A1 {first['time_s']:.2f} s anna hip amplitude",
              f"{100 * first['old']:.0f} % \u2192 {100 * first['new']:.0f} %",
              f"A2 {second['time_s']:.2f} s anna base (co-contraction) force",
              f"{second['old']:.2f} N \u2192 {second['new']:.2f} N",
              f"!1 {ALARM['time_s']:.2f} s medium tracking_error {ALARM['text']}", f"bob at {ACK['time_s']:.2f} s"]
    diagnosis = json.loads((folder / "diagnosis.json").read_text())
    assert diagnosis["verdict"] in ("explained", "partly_explained")  # a hidden mass the diagnosis finds
    texts.append(f"Verdict {diagnosis['verdict'].replace('_', ' ')}:")
    finding = diagnosis["findings"][0]
    assert finding["cause"] == "extra_mass" and abs(finding["estimate"]["mass_kg"] - 0.5) < 0.1
    texts.append(f"extra_mass shank mass {finding['estimate']['mass_kg']:.4f} kg")
    texts.append(f"{finding['gain_percent']:.1f} %")
    texts.append(f"Patient (pseudonymous id) {PATIENT}")
    return texts


def test_the_pdf_text_says_the_sessions_numbers(session):
    pdf = reports.report_pdf(session)
    assert pdf.startswith(b"%PDF-")
    text = pdf_text(pdf)
    for expected in expected_numbers(session):
        assert expected in text, (expected, text)
    assert "DRAFT: not signed" in text
    assert DISPLAY_NAME.split()[0] not in text and SESSION_NOTES not in text
    meta = json.loads((session / "meta.json").read_text())
    assert meta["model"]["hash"] in text and "feedback" in text and "extra_mass:shank=0.5" in text
    assert re.search(r"page 1 of [3-9]", text)


def test_the_page_is_print_ready_self_contained_and_says_the_same(session):
    page = reports.report_html(session)
    text, tags = html_text(page)
    for expected in expected_numbers(session):
        assert expected in text, expected
    source = page.decode()
    assert "@media print" in source and "size: A4" in source and "break-before: page" in source
    assert "script" not in tags and "<script" not in source.lower()
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", source)  # nothing fetched
    assert source.count('src="data:image/png;base64,') == 3
    assert DISPLAY_NAME.split()[0] not in source


def test_text_from_the_files_is_escaped_and_any_script_prints(session):
    note = "Knee < 5\u00b0 & hip > 10\u00b0 <script>alert(1)</script> <b>bold?</b>"
    author = "Zo\u00eb \u0141ukasiewicz-\u0394\u03b7\u03bc\u03b7\u03c4\u03c1\u03af\u03bf\u03c5"  # Latin, Polish, Greek
    reports.set_note(session, note, ("zoe", author))
    page = reports.report_html(session).decode()
    assert "<script" not in page.lower() and "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    text = pdf_text(reports.report_pdf(session))
    assert note in text  # markup printed as text, not interpreted
    assert author in text


def test_a_findings_interval_and_units_are_printed(session):
    diagnosis = json.loads((session / "diagnosis.json").read_text())
    diagnosis["findings"] = [{"cause": "passive_stiffness", "where": "knee", "estimate": {"stiffness_nm_per_rad": 1.25},
                              "interval": {"stiffness_nm_per_rad": [1.1, 1.4]}, "gain_percent": 41.0},
                             {"cause": "sensor_offset", "where": "hip", "estimate": {"offset_rad": 0.0125},
                              "gain_percent": 12.5}]
    (session / "diagnosis.json").write_text(json.dumps(diagnosis))
    from app.reports.layout import document

    cells = " | ".join(" ".join(map(str, row)) for section in document(reports.build_report(session))
                       for block in section.blocks if block[0] == "table" for row in block[2])
    nm_per_rad = "N\u00b7m/rad"
    assert (f"passive_stiffness knee stiffness 1.250 {nm_per_rad} 1.100 {nm_per_rad} .. 1.400 {nm_per_rad} "
            f"41.0 %") in cells
    assert "sensor_offset hip offset 12.5 mrad (0.72\u00b0) not estimated 12.5 %" in cells


def test_metrics_come_from_the_log_when_meta_json_has_none(session):
    before = reports.build_report(session)
    meta = json.loads((session / "meta.json").read_text())
    del meta["metrics"]
    (session / "meta.json").write_text(json.dumps(meta))
    after = reports.build_report(session)
    assert before["metrics"]["source"] == "meta.json" and after["metrics"]["source"] == "log.csv"
    for joint in ("hip", "knee"):  # the same metric over the log's angles, printed to ~1e-8 rad
        assert after["metrics"]["rmse_rad"][joint] == pytest.approx(before["metrics"]["rmse_rad"][joint], abs=1e-7)


def test_sign_lock_addendum_and_verify(session):
    calls = []
    audit = lambda action, target, detail: calls.append((action, target, detail))  # noqa: E731
    reports.set_note(session, "Walked with less effort.\nNext: more knee.", ("anna", "Anna Berg"), audit)
    entry = reports.sign_report(session, ("anna", "Anna Berg"), "reviewed", audit=audit)
    stored = session / "reports" / "report-v1.pdf"
    v1 = stored.read_bytes()
    assert entry["sha256"] == hashlib.sha256(v1).hexdigest() and entry["file"] == "report-v1.pdf"
    text = pdf_text(v1)
    assert "Signed by Anna Berg (user anna)" in text and "meaning: reviewed" in text
    assert "Walked with less effort. Next: more knee." in text and "SIGNED (reviewed) by Anna Berg" in text
    assert reports.report_pdf(session) == v1  # a signed report's PDF is the stored one
    record = (session / "reports" / "record.json").read_bytes()

    with pytest.raises(ReportConflict, match="locked"):
        reports.sign_report(session, ("bob", "Bob Chen"), "approved", audit=audit)
    with pytest.raises(ReportConflict, match="locked"):
        reports.set_note(session, "changed", ("anna", ""), audit)
    assert (session / "reports" / "record.json").read_bytes() == record and stored.read_bytes() == v1

    add = reports.add_addendum(session, ("bob", "Dr Bob Chen"), "Agreed. Raise the knee amplitude.", "approved",
                               audit)
    assert add["version"] == 2 and add["prev_hash"] == entry["hash"] and stored.read_bytes() == v1
    v2 = (session / "reports" / "report-v2.pdf").read_bytes()
    text2 = pdf_text(v2)
    assert "Agreed. Raise the knee amplitude." in text2 and "Signed by Dr Bob Chen (user bob)" in text2
    assert "Signed by Anna Berg" in text2 and "1 addendum" in text2
    assert reports.report_pdf(session) == v2

    result = reports.verify_report(session)
    assert result["ok"], result["problems"]
    assert any("v1 signed (reviewed) by Anna Berg" in line for line in result["lines"])
    assert any("v2 addendum (approved) by Dr Bob Chen" in line for line in result["lines"])
    one = reports.verify_report(session / "reports" / "report-v1.pdf")
    assert one["ok"] and one["version"] == 1 and "superseded by v2" in one["lines"][0]
    assert [c[0] for c in calls] == ["report.note", "report.sign", "report.addendum"]
    assert all(c[1] == "s1" for c in calls) and calls[1][2]["hash"] == entry["hash"]
    assert calls[2][2]["sha256"] == add["sha256"]
    page = reports.report_html(session).decode()
    assert "Dr Bob Chen" in page and "report-v2.pdf" in page and add["sha256"] in page


def test_an_addendum_needs_a_signed_report_and_text(session):
    with pytest.raises(ReportConflict, match="not signed yet"):
        reports.add_addendum(session, ("bob", ""), "text")
    reports.sign_report(session, ("anna", ""), "approved")
    with pytest.raises(ReportError, match="text: empty"):
        reports.add_addendum(session, ("bob", ""), "  \n ")
    with pytest.raises(ReportError, match="meaning"):
        reports.add_addendum(session, ("bob", ""), "x", meaning="signed")


def test_a_changed_pdf_or_an_edited_record_does_not_verify(signed, tmp_path):
    session = signed
    folder = session / "reports"
    copy = tmp_path / "copy.pdf"
    shutil.copy(folder / "report-v1.pdf", copy)
    assert reports.verify_report(copy, session.parent)["ok"]  # a copy elsewhere, found by its hash

    changed = bytearray(copy.read_bytes())
    at = changed.index(b"Anna Berg")
    changed[at:at + 4] = b"Emma"
    copy.write_bytes(bytes(changed))
    assert not reports.verify_report(copy, session.parent)["ok"]
    (folder / "report-v2.pdf").write_bytes(bytes(changed))
    result = reports.verify_report(session)
    assert not result["ok"] and any("report-v2.pdf: changed since it was signed" in p for p in result["problems"])
    one = reports.verify_report(folder / "report-v2.pdf")
    assert not one["ok"] and "changed since it was signed" in one["problems"][0]


def test_a_signed_report_stays_as_signed_when_the_session_files_change(signed):
    with open(signed / "events.jsonl", "a") as handle:
        handle.write(json.dumps({"time_s": 9.0, "kind": "alarm", "user": "system", "priority": "high",
                                 "code": "late", "text": "added after signing"}) + "\n")
    page = reports.report_html(signed).decode()
    assert "events.jsonl changed since signing" in page and "added after signing" not in page
    assert len(reports.report_data(signed)["alarms"]) == 1
    assert reports.verify_report(signed)["ok"]  # the signed files themselves are untouched
    frozen = signed / "reports" / "report-v1.json"
    data = json.loads(frozen.read_text())
    data["alarms"] = []
    frozen.write_text(json.dumps(data))
    result = reports.verify_report(signed)
    assert not result["ok"] and any("report-v1.json: changed since it was signed" in p for p in result["problems"])
    with pytest.raises(ReportError, match="report-v1.json: changed since it was signed"):
        reports.report_html(signed)


@pytest.mark.parametrize("edit, needle", [
    (lambda r: r["entries"][0].update(meaning="approved"), "hash does not match its content"),
    (lambda r: r["entries"][0].update(time_utc="2020-01-01T00:00:00+00:00"), "hash does not match its content"),
    (lambda r: r["entries"].reverse(), "seq/version"),
    (lambda r: r["entries"].pop(), "report-v2.pdf: no entry in the record"),
    (lambda r: r["entries"][1].update(prev_hash="f" * 64), "prev_hash does not match"),
])
def test_an_edited_signature_record_fails_verify(signed, edit, needle):
    session = signed
    path = session / "reports" / "record.json"
    record = json.loads(path.read_text())
    edit(record)
    if "hash does not match" in needle:  # a careful editor also rehashes the entry: the chain still breaks
        from app.reports.record import entry_hash

        record["entries"][0]["hash"] = entry_hash(record["entries"][0])
        needle = "prev_hash does not match"
    path.write_text(json.dumps(record))
    result = reports.verify_report(session)
    assert not result["ok"] and any(needle in p for p in result["problems"]), result["problems"]
    assert not reports.verify_report(session / "reports" / "report-v1.pdf")["ok"]
    if "no entry" not in needle:
        with pytest.raises(ReportError, match="does not verify"):
            reports.add_addendum(session, ("bob", ""), "More.")


def test_a_signing_cut_short_leaves_the_report_unsigned_and_the_record_whole(session, monkeypatch):
    from app.reports import signing

    def crash(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(signing, "append_entry", crash)  # the PDF is on disk, the record is not
    with pytest.raises(OSError):
        reports.sign_report(session, ("anna", ""), "reviewed")
    assert not reports.report_status(session)["signed"]
    result = reports.verify_report(session)
    assert not result["ok"]
    assert any("report-v1.pdf: no entry in the record" in p for p in result["problems"]) or result["problems"]
    monkeypatch.undo()
    first = reports.sign_report(session, ("anna", ""), "reviewed")

    import app.reports.record as record_module

    real_replace = record_module.os.replace

    def replace_fails_for_the_record(src, dst):
        if Path(dst).name == "record.json":
            raise OSError(5, "Input/output error")
        return real_replace(src, dst)

    monkeypatch.setattr(record_module.os, "replace", replace_fails_for_the_record)
    with pytest.raises(OSError):
        reports.add_addendum(session, ("bob", ""), "Seen.")
    monkeypatch.undo()
    entries = json.loads((session / "reports" / "record.json").read_text())["entries"]
    assert entries == [first]  # the old record, whole; no temporary file left beside it
    assert not list((session / "reports").glob(".*.tmp"))
    assert reports.add_addendum(session, ("bob", ""), "Seen.")["version"] == 2
    assert reports.verify_report(session)["ok"]


def test_two_signers_at_once_one_signs(session):
    results: list = []

    def sign(user):
        try:
            results.append(reports.sign_report(session, (user, ""), "reviewed")["user"])
        except ReportConflict as error:
            results.append(error)

    threads = [threading.Thread(target=sign, args=(u,)) for u in ("anna", "bob")]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    signed = [r for r in results if isinstance(r, str)]
    assert len(signed) == 1 and len(results) == 2 and "locked" in str(next(r for r in results if r not in signed))
    assert len(json.loads((session / "reports" / "record.json").read_text())["entries"]) == 1


def test_a_running_session_and_bad_signers_are_refused(session):
    with pytest.raises(ReportError, match="user name"):
        reports.sign_report(session, ("", "x"), "reviewed")
    with pytest.raises(ReportError, match="meaning"):
        reports.sign_report(session, ("anna", ""), "ok")
    meta = json.loads((session / "meta.json").read_text())
    meta["ended"] = "running"
    (session / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(ReportConflict, match="running"):
        reports.sign_report(session, ("anna", ""), "reviewed")
    assert not (session / "reports" / "record.json").exists()


def test_export_without_names_and_with_them(signed, tmp_path):
    session = signed
    root = session.parent
    plain = zipfile.ZipFile(io.BytesIO(reports.export_patient_zip(root, PATIENT)))
    names = set(plain.namelist())
    for name in ("manifest.json", "SHA256SUMS", "patient.json", "sessions/s1/log.csv", "sessions/s1/meta.json",
                 "sessions/s1/events.jsonl", "sessions/s1/diagnosis.json", "sessions/s1/session.json",
                 "sessions/s1/reports/record.json", "sessions/s1/reports/report-v1.pdf"):
        assert name in names, name
    for name in names:  # no display name, no free-text notes, anywhere in the zip
        body = plain.read(name)
        assert DISPLAY_NAME.encode() not in body and PATIENT_NOTES.encode() not in body, name
        assert SESSION_NOTES.encode() not in body, name
    manifest = json.loads(plain.read("manifest.json"))
    assert manifest["patient_id"] == PATIENT and not manifest["with_names"] and manifest["sessions"][0]["id"] == "s1"
    assert {f["path"] for f in manifest["files"]} == names - {"manifest.json", "SHA256SUMS"}
    for f in manifest["files"]:
        assert hashlib.sha256(plain.read(f["path"])).hexdigest() == f["sha256"], f["path"]
    assert plain.read("sessions/s1/log.csv") == (session / "log.csv").read_bytes()
    sums = dict(reversed(line.split("  ", 1)) for line in plain.read("SHA256SUMS").decode().splitlines())
    assert sums["manifest.json"] == hashlib.sha256(plain.read("manifest.json")).hexdigest()
    assert "display_name" not in json.loads(plain.read("patient.json"))

    unpacked = tmp_path / "unpacked"
    plain.extractall(unpacked)
    assert reports.verify_report(unpacked / "sessions" / "s1")["ok"]  # the other lab can verify

    named = zipfile.ZipFile(io.BytesIO(reports.export_patient_zip(root, PATIENT, with_names=True)))
    assert json.loads(named.read("patient.json"))["display_name"] == DISPLAY_NAME
    assert json.loads(named.read("sessions/s1/session.json"))["notes"] == SESSION_NOTES
    assert json.loads(named.read("sessions/s1/session.json"))["request"]["notes"] == SESSION_NOTES
    assert json.loads(plain.read("sessions/s1/session.json"))["request"]["patient_id"] == PATIENT
    assert json.loads(named.read("manifest.json"))["with_names"]

    with pytest.raises(ReportError, match="no patient record"):
        reports.export_patient_zip(root, "p-0")
    with pytest.raises(ReportError, match="not a patient id"):
        reports.export_patient_zip(root, "../p-7")


def test_damaged_optional_files_are_said_and_left_out(session):
    with open(session / "events.jsonl", "a") as handle:
        handle.write('{"time_s": 9.0, "kind": "alarm", "prio')  # a line cut short by a crash
    (session / "diagnosis.json").write_text("{not json")
    data = reports.build_report(session)
    assert len(data["adjustments"]) == 2 and len(data["alarms"]) == 1 and data["diagnosis"] is None
    assert any("events.jsonl line 5: cut short" in p for p in data["problems"])
    assert any(p.startswith("diagnosis.json: not JSON") for p in data["problems"])
    (session / "meta.json").write_text("[]")
    with pytest.raises(ReportError, match="meta.json: not a JSON object"):
        reports.build_report(session)


# ------------------------------------------------------------------------------------- CLI
def one_line(capsys, *argv, code=2, needles=()):
    status, out, err = run(capsys, *argv)
    assert status == code, (status, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def test_cli_report_sign_addendum_verify(session, capsys, tmp_path):
    html, pdf = tmp_path / "r.html", tmp_path / "r.pdf"
    status, out, err = run(capsys, "report", session, "--html", html, "--pdf", pdf, "--note", "Fine.", "--as", "anna")
    assert status == 0, err
    assert "DRAFT" in out and html.read_bytes().startswith(b"<!DOCTYPE html>") and pdf.read_bytes().startswith(b"%PDF")
    assert "Fine." in pdf_text(pdf.read_bytes())
    status, out, err = run(capsys, "report", "sign", session, "--as", "anna", "--display-name", "Anna Berg",
                           "--meaning", "approved")
    assert status == 0, err
    sha = hashlib.sha256((session / "reports" / "report-v1.pdf").read_bytes()).hexdigest()
    assert f"sha256    {sha}" in out
    one_line(capsys, "report", "sign", session, "--as", "bob", "--meaning", "reviewed", needles=("locked",))
    status, out, err = run(capsys, "report", "addendum", session, "--as", "bob", "--text", "Seen.")
    assert status == 0, err
    status, out, _ = run(capsys, "report", "verify", session)
    assert status == 0 and "v1 signed (approved) by Anna Berg" in out and "v2 addendum" in out
    status, out, _ = run(capsys, "report", "verify", session / "reports" / "report-v1.pdf")
    assert status == 0 and f"SHA-256 {sha}" in out
    (session / "reports" / "report-v1.pdf").write_bytes(b"%PDF-1.4 not the one")
    status, out, _ = run(capsys, "report", "verify", session)
    assert status == 1 and "NOT VERIFIED" in out and "report-v1.pdf: changed since it was signed" in out


def test_cli_export(session, capsys, tmp_path):
    out_zip = tmp_path / "p7.zip"
    status, out, err = run(capsys, "export", "--patient", PATIENT, "--sessions-dir", session.parent, "--out", out_zip)
    assert status == 0, err
    assert "1 sessions" in out and "left out" in out
    assert "patient.json" in zipfile.ZipFile(out_zip).namelist()
    one_line(capsys, "export", "--patient", "nobody", "--sessions-dir", session.parent, "--out", out_zip,
             needles=("nobody",))
    one_line(capsys, "export", "--patient", PATIENT, "--sessions-dir", session.parent, "--out", tmp_path,
             needles=("--out",))
    one_line(capsys, "export", "--patient", PATIENT, "--sessions-dir", tmp_path / "none", "--out", out_zip,
             needles=("none",))


@pytest.mark.parametrize("argv, needles", [
    (["report", "{missing}"], ("missing", "no such session folder")),
    (["report", "sign", "{s}", "--meaning", "reviewed"], ("--as",)),
    (["report", "sign", "{s}", "--as", "anna"], ("--meaning",)),
    (["report", "{s}", "--meaning", "reviewed"], ("--meaning", "report sign")),
    (["report", "addendum", "{s}", "--as", "anna"], ("--text",)),
    (["report", "addendum", "{s}", "--as", "anna", "--text", "x"], ("not signed yet",)),
    (["report", "{s}", "--pdf", "{tmp}"], ("--pdf", "folder")),
    (["report", "{s}", "--html", "{tmp}/no/such.html"], ("--html", "no such folder")),
    (["report", "sign", "{s}", "extra"], ("expected SESSION",)),
    (["report", "verify", "{tmp}/none.pdf"], ("none.pdf",)),
    (["report", "{s}/log.csv/x"], ("no such session folder",)),
])
def test_cli_bad_inputs_are_one_line(session, capsys, tmp_path, argv, needles):
    argv = [a.format(s=session, tmp=tmp_path, missing=tmp_path / "missing") for a in argv]
    one_line(capsys, *argv, needles=needles)


def test_approach_and_retreat_are_the_shaded_spans():
    from app.reports.figures import _phase_spans

    t = np.arange(10) * 0.5
    phase = np.array(["approach"] * 3 + ["run"] * 5 + ["retreat"] * 2)
    assert _phase_spans(t, phase) == [(0.0, 1.0, "approach"), (4.0, 4.5, "retreat")]
    assert _phase_spans(t, np.array(["run"] * 10)) == [] and _phase_spans(t, None) == []
