"""Session logs (controller/runtime/logs.py) against the contract of the shared FORMATS.md."""

from __future__ import annotations

import csv
import datetime as dt
import json
import os
import random
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import controller
import controller.runtime.logs as logs_module
from controller.runtime.logs import LOG_COLUMNS, LogError, LogWriter, read_log, write_meta
from controller.model.params import params_hash
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

# FORMATS.md, "Session log": required columns, muscles in the order of REFERENCE.md.
MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor", "bi_flexor", "bi_extensor")
REQUIRED = ("time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad",
            *(f"p_cmd_{m}_mpa" for m in MUSCLES))
OPTIONAL = (*(f"p_meas_{m}_mpa" for m in MUSCLES), "tau_ref_hip_nm", "tau_ref_knee_nm")

POLL_TIMEOUT_S = 20.0  # generous: a correctness check with a time-out, not a timing assertion


def _row(k: int, dt_s: float = 0.005) -> tuple:
    """A plausible row of LOG_COLUMNS for period k."""
    rng = random.Random(k)
    values = {c: rng.uniform(-1.0, 1.0) for c in LOG_COLUMNS}
    values["time_s"] = k * dt_s
    for c in LOG_COLUMNS:
        if c.startswith("p_"):
            values[c] = rng.uniform(0.0, 0.5)
    values["saturation_mask"] = rng.randrange(64)
    return tuple(values[c] for c in LOG_COLUMNS)


def _wait_for_lines(path: Path, n_lines: int) -> list[str]:
    """Poll the file (a separate open each time) until it holds n_lines complete lines."""
    deadline = time.monotonic() + POLL_TIMEOUT_S
    while True:
        with open(path, encoding="utf-8", newline="") as handle:
            text = handle.read()
        lines = text.splitlines(keepends=True)
        complete = [line for line in lines if line.endswith("\n")]
        if len(complete) >= n_lines:
            return complete
        if time.monotonic() > deadline:
            pytest.fail(f"{path} holds {len(complete)} complete lines after {POLL_TIMEOUT_S} s, expected {n_lines}")
        time.sleep(0.01)


def _write_by_hand(path: Path, header: list[str], rows: list[list], trailing: str = "") -> Path:
    with open(path, "w", encoding="utf-8", newline="") as handle:
        w = csv.writer(handle, lineterminator="\n")
        w.writerow(header)
        for r in rows:
            w.writerow(r)
        handle.write(trailing)
    return path


def _required_rows(n: int) -> list[list[float]]:
    return [[k * 0.01, 1.5, 0.4, 1.51, 0.41, *(0.1 * (i + 1) / 2 for i in range(6))] for k in range(n)]


def _one_line(error: LogError) -> str:
    message = str(error)
    assert message and "\n" not in message
    return message


# ------------------------------------------------------------------ columns
def test_log_columns_hold_every_required_column_of_the_format_and_the_optional_ones():
    assert len(set(LOG_COLUMNS)) == len(LOG_COLUMNS)
    for c in REQUIRED + OPTIONAL:
        assert c in LOG_COLUMNS, c
    # Pressure columns in the muscle order of REFERENCE.md.
    cmd = [c for c in LOG_COLUMNS if c.startswith("p_cmd_")]
    assert cmd == [f"p_cmd_{m}_mpa" for m in MUSCLES]
    meas = [c for c in LOG_COLUMNS if c.startswith("p_meas_")]
    assert meas == [f"p_meas_{m}_mpa" for m in MUSCLES]
    # Units in the names: every column but the bit mask names one.
    for c in LOG_COLUMNS:
        assert c == "saturation_mask" or c.rsplit("_", 1)[1] in ("s", "rad", "mpa", "nm"), c


def test_the_header_row_is_exactly_the_log_columns(tmp_path):
    path = tmp_path / "log.csv"
    w = LogWriter(path)
    w.append(_row(0))
    w.close()
    with open(path, encoding="utf-8", newline="") as handle:
        header = next(csv.reader(handle))
    assert tuple(header) == LOG_COLUMNS


@pytest.mark.parametrize("threaded", [False, True])
def test_a_written_log_parses_with_csv_numpy_and_read_log(tmp_path, threaded):
    path = tmp_path / "log.csv"
    rows = [_row(k) for k in range(250)]
    # One row without measured pressures, as a device without pressure sensors logs it.
    rows[7] = rows[7][:11] + (float("nan"),) * 6 + rows[7][17:]
    w = LogWriter(path, threaded=threaded)
    for r in rows:
        w.append(r)
    w.close()
    expected = np.asarray(rows, dtype=float)

    with open(path, encoding="utf-8", newline="") as handle:
        parsed = list(csv.reader(handle))
    assert tuple(parsed[0]) == LOG_COLUMNS
    body = np.asarray(parsed[1:], dtype=float)
    assert body.shape == expected.shape

    table = np.genfromtxt(path, delimiter=",", names=True)
    assert tuple(table.dtype.names) == LOG_COLUMNS
    assert len(table) == len(rows)
    via_numpy = np.column_stack([table[c] for c in LOG_COLUMNS])

    log = read_log(path)
    assert len(log) == len(rows)
    for got in (body, via_numpy):
        np.testing.assert_allclose(got[:, 0], expected[:, 0], atol=1e-6)  # time to the microsecond
        np.testing.assert_allclose(got[:, 1:], expected[:, 1:], rtol=1e-8, atol=1e-12, equal_nan=True)
    for i, c in enumerate(LOG_COLUMNS):
        np.testing.assert_allclose(log[c], expected[:, i], rtol=1e-8, atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(log.commands_mpa, expected[:, 5:11], rtol=1e-8)
    assert log.has_torque


# ------------------------------------------------------------------ reading any layout
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), n_extra=st.integers(0, 3), with_optional=st.booleans())
def test_read_log_accepts_any_column_order_and_unknown_columns(tmp_path_factory, seed, n_extra, with_optional):
    rng = random.Random(seed)
    n = 5
    columns = {c: [rng.uniform(-1, 1) for _ in range(n)] for c in REQUIRED}
    columns["time_s"] = [0.1 * k for k in range(n)]
    if with_optional:
        for c in OPTIONAL:
            columns[c] = [rng.uniform(0, 0.5) for _ in range(n)]
    unknown = {}
    for i in range(n_extra):
        # Unknown columns are ignored, whatever they hold.
        unknown[f"operator_note_{i}"] = [rng.choice(["ok", "", "walk 3", "1.5"]) for _ in range(n)]
    header = list(columns) + list(unknown)
    rng.shuffle(header)
    table = {**columns, **unknown}
    rows = [[table[c][k] for c in header] for k in range(n)]
    path = _write_by_hand(tmp_path_factory.mktemp("any") / "log.csv", header, rows)

    log = read_log(path)
    assert len(log) == n
    for c, values in columns.items():
        np.testing.assert_allclose(log[c], values, rtol=1e-12)
    assert (log.measured_pressures_mpa is not None) == with_optional
    assert log.has_torque == with_optional
    np.testing.assert_allclose(log.commands_mpa, np.column_stack([columns[f"p_cmd_{m}_mpa"] for m in MUSCLES]))


def test_read_log_accepts_a_session_folder(tmp_path):
    _write_by_hand(tmp_path / "log.csv", list(REQUIRED), _required_rows(3))
    assert len(read_log(tmp_path)) == 3


@pytest.mark.parametrize("column", REQUIRED)
def test_a_missing_required_column_is_refused_by_name(tmp_path, column):
    header = [c for c in REQUIRED if c != column] + ["extra"]
    rows = [[v for c, v in zip(REQUIRED, r) if c != column] + [0] for r in _required_rows(3)]
    path = _write_by_hand(tmp_path / "log.csv", header, rows)
    with pytest.raises(LogError) as info:
        read_log(path)
    assert column in _one_line(info.value)


@pytest.mark.parametrize("bad", ["abc", "", "0.1.2", "1,5"])
@pytest.mark.parametrize("column", ["time_s", "knee_rad", "p_cmd_bi_extensor_mpa"])
def test_a_non_numeric_cell_is_refused_naming_line_and_column(tmp_path, column, bad):
    rows = _required_rows(4)
    rows[1][REQUIRED.index(column)] = bad  # second data row: line 3 of the file
    path = _write_by_hand(tmp_path / "log.csv", list(REQUIRED), rows)
    with pytest.raises(LogError) as info:
        read_log(path)
    message = _one_line(info.value)
    assert "line 3" in message and "line 30" not in message
    assert column in message


def test_an_empty_file_is_refused(tmp_path):
    path = tmp_path / "log.csv"
    path.write_bytes(b"")
    with pytest.raises(LogError) as info:
        read_log(path)
    assert "empty" in _one_line(info.value)


def test_a_missing_file_is_refused_with_a_log_error(tmp_path):
    with pytest.raises(LogError) as info:
        read_log(tmp_path / "nothing.csv")
    _one_line(info.value)


@pytest.mark.parametrize("times", [[0.0, 0.1, 0.1, 0.3], [0.0, 0.2, 0.1, 0.3], [0.3, 0.2, 0.1, 0.0]])
def test_time_that_does_not_increase_is_refused(tmp_path, times):
    rows = _required_rows(len(times))
    for r, t in zip(rows, times):
        r[0] = t
    path = _write_by_hand(tmp_path / "log.csv", list(REQUIRED), rows)
    with pytest.raises(LogError) as info:
        read_log(path)
    message = _one_line(info.value)
    assert "time_s" in message
    first_bad = next(i for i in range(1, len(times)) if times[i] <= times[i - 1])
    assert f"line {first_bad + 2}" in message


def test_a_short_final_line_is_dropped_and_every_full_row_kept(tmp_path):
    path = _write_by_hand(tmp_path / "log.csv", list(REQUIRED), _required_rows(6), trailing="0.06,1.5,0.4")
    log = read_log(path)
    assert len(log) == 6
    np.testing.assert_allclose(log.time_s, [0.01 * k for k in range(6)])


def test_a_non_numeric_cell_in_a_complete_last_line_is_refused(tmp_path):
    rows = _required_rows(4)
    rows[-1][REQUIRED.index("hip_rad")] = "n/a"
    path = _write_by_hand(tmp_path / "log.csv", list(REQUIRED), rows)
    with pytest.raises(LogError) as info:
        read_log(path)
    message = _one_line(info.value)
    assert "line 5" in message and "hip_rad" in message


def test_a_last_row_without_a_final_newline_is_kept(tmp_path):
    # Written by another program that ends the file without a newline: nothing is cut.
    path = tmp_path / "log.csv"
    lines = [",".join(REQUIRED)] + [",".join(repr(v) for v in r) for r in _required_rows(3)]
    path.write_text("\n".join(lines), encoding="utf-8")
    log = read_log(path)
    assert len(log) == 3
    np.testing.assert_allclose(log.time_s, [0.0, 0.01, 0.02])


def test_a_short_line_before_the_end_is_an_error_not_a_silent_truncation(tmp_path):
    rows = _required_rows(6)
    rows[2] = rows[2][:4]
    path = _write_by_hand(tmp_path / "log.csv", list(REQUIRED), rows)
    with pytest.raises(LogError) as info:
        read_log(path)
    assert "line 4" in _one_line(info.value)


def test_a_log_cut_at_any_byte_after_the_first_row_keeps_every_complete_row(tmp_path):
    # A crash can cut the file anywhere; try every position (the file is small).
    full = tmp_path / "full.csv"
    w = LogWriter(full)
    rows = [_row(k) for k in range(4)]
    rows = [r[:-1] + (37,) for r in rows]  # two-digit saturation masks in the last column
    for r in rows:
        w.append(r)
    w.close()
    data = full.read_bytes()
    first_row_end = data.index(b"\n", data.index(b"\n") + 1) + 1
    cut_path = tmp_path / "log.csv"
    for cut in range(first_row_end, len(data) + 1):
        cut_path.write_bytes(data[:cut])
        complete = data[:cut].count(b"\n") - 1
        log = read_log(cut_path)
        assert complete <= len(log) <= complete + 1, cut
        np.testing.assert_allclose(log.time_s[:complete], [r[0] for r in rows[:complete]], atol=1e-6)
        np.testing.assert_allclose(log.commands_mpa[:complete], np.asarray(rows[:complete])[:, 5:11], rtol=1e-8)
        if len(log) > complete:
            # The unterminated last line was kept (every cell parsed): it is the row as written in
            # every column but the file's last one, whose digits a cut can shorten undetectably
            # (a file from another program may lack its final newline, so such a line is kept).
            for c in LOG_COLUMNS[:-1]:
                np.testing.assert_allclose(log[c][-1], rows[complete][LOG_COLUMNS.index(c)], rtol=1e-8, atol=1e-6)


# ------------------------------------------------------------------ nothing is lost
def test_threaded_rows_reach_the_file_without_close(tmp_path):
    path = tmp_path / "log.csv"
    w = LogWriter(path, threaded=True)
    try:
        for k in range(120):
            w.append(_row(k))
        lines = _wait_for_lines(path, 121)
        assert lines[0].rstrip("\n") == ",".join(LOG_COLUMNS)
        with open(path, encoding="utf-8", newline="") as handle:
            times = [float(r[0]) for r in list(csv.reader(handle))[1:121]]
        np.testing.assert_allclose(times, [k * 0.005 for k in range(120)], atol=1e-6)
        # Later rows follow too.
        for k in range(120, 130):
            w.append(_row(k))
        _wait_for_lines(path, 131)
    finally:
        w.close()
    assert len(read_log(path)) == 130


def test_batch_rows_reach_the_file_every_rows_per_flush_rows_without_close(tmp_path):
    path = tmp_path / "log.csv"
    w = LogWriter(path, threaded=False, rows_per_flush=50)
    for k in range(50):
        w.append(_row(k))
    with open(path, encoding="utf-8") as handle:
        assert len(handle.read().splitlines()) == 51
    w.close()


def test_close_writes_every_queued_row_and_can_be_called_twice(tmp_path):
    for threaded in (False, True):
        path = tmp_path / f"log_{threaded}.csv"
        w = LogWriter(path, threaded=threaded)
        for k in range(1234):
            w.append(_row(k))
        w.close()
        w.close()
        assert len(read_log(path)) == 1234
        assert w.rows_written == 1234


def test_a_writer_thread_failure_is_raised_by_close(tmp_path):
    w = LogWriter(tmp_path / "log.csv", threaded=True)
    w.append(_row(0))
    w.append((1.0, 2.0))  # not a row of LOG_COLUMNS
    with pytest.raises(LogError):
        w.close()


CHILD = textwrap.dedent("""
    import os, signal, sys, time
    sys.path.insert(0, {tests!r})
    from test_logs import _row, _wait_for_lines
    from controller.runtime.logs import LogWriter
    path, n, how = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    w = LogWriter(path, threaded=True)
    for k in range(n):
        w.append(_row(k))
    from pathlib import Path
    try:
        _wait_for_lines(Path(path), n + 1)
    except BaseException:
        os._exit(2)  # the rows never reached the file: not the exit the parent expects
    if how == "exit":
        os._exit(1)
    os.kill(os.getpid(), signal.SIGKILL)
""")


@pytest.mark.parametrize("how", ["exit", "sigkill"])
def test_a_killed_process_keeps_every_flushed_row(tmp_path, how):
    path = tmp_path / "log.csv"
    n = 300
    script = CHILD.format(tests=str(Path(__file__).resolve().parent))
    proc = subprocess.run([sys.executable, "-c", script, str(path), str(n), how],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == (1 if how == "exit" else -9), proc.stderr
    log = read_log(path)
    assert len(log) == n
    expected = np.asarray([_row(k) for k in range(n)])
    np.testing.assert_allclose(log.time_s, expected[:, 0], atol=1e-6)
    np.testing.assert_allclose(log.commands_mpa, expected[:, 5:11], rtol=1e-8)


# ------------------------------------------------------------------ meta.json
def test_write_meta_writes_json_a_reader_parses(tmp_path):
    meta = {"session_id": "s", "values": np.arange(3), "x": np.float64(1.5), "n": np.int64(2),
            "where": tmp_path}
    write_meta(tmp_path / "meta.json", meta)
    back = json.loads((tmp_path / "meta.json").read_text(encoding="utf-8"))
    assert back == {"session_id": "s", "values": [0, 1, 2], "x": 1.5, "n": 2, "where": str(tmp_path)}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["meta.json"]  # no temporary left behind


def test_write_meta_writes_a_temporary_then_replaces(tmp_path, monkeypatch):
    target = tmp_path / "meta.json"
    write_meta(target, {"ended": "running"})
    seen = []
    real_replace = os.replace

    def spying_replace(src, dst):
        # At the moment of the swap the target still holds the old, whole file and the
        # temporary the new, whole one.
        seen.append((json.loads(Path(src).read_text()), json.loads(Path(dst).read_text()), Path(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(logs_module.os, "replace", spying_replace)
    write_meta(target, {"ended": "completed"})
    assert seen == [({"ended": "completed"}, {"ended": "running"}, target)]
    assert json.loads(target.read_text()) == {"ended": "completed"}


def test_a_failed_write_meta_leaves_the_previous_file_intact(tmp_path):
    target = tmp_path / "meta.json"
    write_meta(target, {"ended": "running"})
    with pytest.raises(TypeError):
        write_meta(target, {"ended": object()})
    assert json.loads(target.read_text()) == {"ended": "running"}


def test_a_concurrent_reader_never_sees_half_a_meta_file(tmp_path):
    target = tmp_path / "meta.json"
    big = {"payload": ["x" * 100] * 2000}
    write_meta(target, {**big, "i": -1})
    done = threading.Event()
    errors: list[str] = []

    def reader():
        while not done.is_set():
            try:
                json.loads(target.read_text(encoding="utf-8"))
            except json.JSONDecodeError as error:
                errors.append(str(error))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for i in range(150):
            write_meta(target, {**big, "i": i})
    finally:
        done.set()
        thread.join()
    assert errors == []
    assert json.loads(target.read_text())["i"] == 149


def _iso(text: str) -> dt.datetime:
    stamp = dt.datetime.fromisoformat(text)
    assert stamp.tzinfo is not None  # an unambiguous instant
    return stamp


def test_session_meta_holds_the_fields_of_the_format(tmp_path, params):
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=0.3, seed=4)
    before = dt.datetime.now(dt.timezone.utc)
    result = run_session(config, tmp_path)
    after = dt.datetime.now(dt.timezone.utc)
    meta = json.loads((result.folder / "meta.json").read_text(encoding="utf-8"))
    assert meta == json.loads(json.dumps(result.meta))
    # the layout's version tag, first (readers check it before anything else)
    assert next(iter(meta)) == "format" and meta["format"] == "airgait-session/1"
    # session id
    assert meta["session_id"] == result.session_id == result.folder.name
    # trajectory and its parameters
    traj = meta["trajectory"]
    assert traj["kind"] == "sine"
    assert traj["frequency_hz"] == 0.5
    assert traj["hip_mean_rad"] == 1.57 and traj["hip_amplitude_rad"] == 0.4
    assert traj["knee_mean_rad"] == 0.4 and traj["knee_amplitude_rad"] == 0.4
    # device
    assert meta["device"]["kind"] == "simulator"
    assert meta["device"]["seed"] == 4
    # model parameters, or their file and hash
    model = meta["model"]
    assert model["hash"] == params_hash(params)
    assert model["parameters"]["links"]["thigh_mass_kg"] == 1.34
    assert model["file"]
    # software version
    assert meta["software"]["version"] == controller.__version__
    # start and end time
    start, end = _iso(meta["start_time"]), _iso(meta["end_time"])
    assert before - dt.timedelta(seconds=1) <= start <= end <= after + dt.timedelta(seconds=1)
    # how it ended
    assert meta["ended"] == "completed" and meta["reason"] is None
    assert meta["periods"] == len(read_log(result.folder)) == 61
    assert read_log(result.folder).meta == meta


def test_session_meta_says_running_while_the_session_runs(tmp_path):
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.5), duration_s=0.1, name="live")
    seen = []

    def observer(sample):
        if not seen:
            seen.append(json.loads((tmp_path / "live" / "meta.json").read_text(encoding="utf-8")))

    run_session(config, tmp_path, observer=observer)
    assert seen[0]["ended"] == "running" and seen[0]["end_time"] is None
    assert seen[0]["start_time"]
    assert json.loads((tmp_path / "live" / "meta.json").read_text())["ended"] == "completed"
