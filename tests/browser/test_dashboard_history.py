"""History, session page and progress view in a real browser against a live ``airgait serve``.

Three short sessions of one patient are run over REST (sine 1, 0.5 and 0.8 Hz; the second stopped
by POST /api/sessions/{id}/stop). The page is then checked on its data, never its pixels: the
history table, a log downloaded through the page's own link, the session page's uPlot series
(window.airgait.plots) against the log, the progress view's points against the progress endpoint.
The expected numbers are computed here from the log with numpy (clinical degrees: hip flexion =
pi/2 - hip_rad, knee flexion = knee_rad; the ankle by the double pendulum written out again).
"""

from __future__ import annotations

import csv
import io
import math
import time

import httpx
import numpy as np
import pytest

from tests import serverproc

from tests.browser.conftest import shot

PATIENT = "p-hist"
DEG = 180.0 / math.pi
MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor", "bi_flexor", "bi_extensor")
REQUIRED = ["time_s", "hip_ref_rad", "knee_ref_rad", "hip_rad", "knee_rad"] + [f"p_cmd_{m}_mpa" for m in MUSCLES]
SETTLE_S = 1.0


ANKLE_DATA = "window.airgait.plots.session_ankle.data.map(a => a && a.map(b => Array.from(b)))"


def parse_log(text: str) -> dict:
    rows = list(csv.reader(io.StringIO(text)))
    header = rows[0]
    body = [r for r in rows[1:] if r]
    return {name: (np.array([r[j] for r in body]) if name == "phase" else np.array([float(r[j]) for r in body]))
            for j, name in enumerate(header)}


@pytest.fixture(scope="module")
def sessions(dashboard):
    """Three sessions of PATIENT (run over REST), with their logs, metas and summaries."""
    with httpx.Client(base_url=dashboard.base, headers=dashboard.headers, timeout=30.0) as c:
        assert c.post("/api/patients", json={"id": PATIENT, "display_name": "History test"}).status_code == 201
        out = []
        for freq, force, stop in ((1.0, None, False), (0.5, 70.0, True), (0.8, None, False)):
            sid = serverproc.sine_session(c, PATIENT, freq, force, stop_after_s=1.5 if stop else None)
            deadline = time.monotonic() + 10  # the server has let the session go (the device is free)
            while c.get("/api/sessions?status=running").json()["total"] and time.monotonic() < deadline:
                time.sleep(0.05)
            log = parse_log(c.get(f"/api/sessions/{sid}/log.csv").text)
            out.append({"id": sid, "status": "stopped" if stop else "completed", "frequency_hz": freq, "base_force_n": force or 60.0,
                        "log": log, "meta": c.get(f"/api/sessions/{sid}/meta.json").json(),
                        "summary": c.get(f"/api/sessions/{sid}/summary").json()})
            time.sleep(1.1)  # distinct start seconds (session ids and the progress' time axis)
        progress = c.get(f"/api/patients/{PATIENT}/progress").json()
    return {"items": out, "progress": progress}


def run_mask(log):
    return log["phase"] == "run" if "phase" in log else np.ones(len(log["time_s"]), bool)


def log_rmse_deg(log, joint):
    run = run_mask(log)
    t = log["time_s"][run]
    keep = t >= t[0] + SETTLE_S
    e = log[f"{joint}_rad"][run][keep] - log[f"{joint}_ref_rad"][run][keep]
    return float(np.sqrt(np.mean(e * e))) * DEG


def log_rom_flexion_deg(log, joint):
    v = log[f"{joint}_rad"][run_mask(log)]
    if joint == "hip":
        return [(math.pi / 2 - v.max()) * DEG, (math.pi / 2 - v.min()) * DEG]
    return [v.min() * DEG, v.max() * DEG]


def no_placeholders(page):
    """No value shown as JavaScript's null, undefined or NaN."""
    import re

    text = page.inner_text("main")
    assert not re.search(r"\b(null|undefined|NaN)\b", text), text[:2000]


def goto(page, hash_, ready_selector):
    page.evaluate(f"location.hash = {hash_!r}")
    page.wait_for_selector(ready_selector, timeout=30000)


def test_history_lists_the_sessions_with_status_metrics_and_a_working_log_link(signed_in, sessions, tmp_path):
    page = signed_in
    goto(page, "#/history", "#history-table")
    page.wait_for_selector("main .view-box[data-loaded='true']")
    page.select_option("#history-patient", PATIENT)
    page.wait_for_function(f"document.querySelectorAll('#history-table tbody tr').length === {len(sessions['items'])}"
                           " && document.querySelector('main .view-box').dataset.loaded === 'true'")
    rows = page.eval_on_selector_all("#history-table tbody tr", """trs => trs.map(tr => ({
        id: tr.dataset.sessionId, status: tr.dataset.status,
        statusText: tr.querySelector('[data-col=status]').innerText,
        cells: Object.fromEntries([...tr.querySelectorAll('td[data-col]')].map(td => [td.dataset.col,
               {text: td.innerText, value: td.dataset.value}])),
        log: tr.querySelector('a.download-log').getAttribute('href'),
        meta: tr.querySelector('a.download-meta').getAttribute('href')}))""")
    items = sessions["items"]
    assert [r["id"] for r in rows] == [s["id"] for s in reversed(items)]  # newest first
    for r in rows:
        s = next(i for i in items if i["id"] == r["id"])
        assert r["status"] == s["status"]
        # Not colour alone: the word and a symbol.
        assert s["status"] in r["statusText"] and any(sym in r["statusText"] for sym in "✔■✖⚠")
        for joint in ("hip", "knee"):
            shown = float(r["cells"][f"rms_{joint}_deg"]["value"])
            assert shown == pytest.approx(log_rmse_deg(s["log"], joint), rel=1e-5)
            assert float(r["cells"][f"rms_{joint}_deg"]["text"]) == pytest.approx(shown, abs=0.006)
            rom = [float(v) for v in r["cells"][f"rom_{joint}_deg"]["value"].split(",")]
            assert rom == pytest.approx(log_rom_flexion_deg(s["log"], joint), abs=1e-9)
        assert f"{s['frequency_hz']:.2f} Hz" in r["cells"]["trajectory"]["text"]
        assert f"{s['base_force_n']:.0f} N" in r["cells"]["controller"]["text"]
        assert r["log"] == f"/api/sessions/{s['id']}/log.csv" and r["meta"] == f"/api/sessions/{s['id']}/meta.json"
    assert "Sessions 1–3 of 3" in page.inner_text("#history-info")
    no_placeholders(page)
    # Every control has a name a screen reader says (its label, text or aria-label).
    unnamed = page.evaluate("""[...document.querySelectorAll('main select, main button, main input, main a')]
        .filter(e => !((e.labels && e.labels.length && e.labels[0].innerText.trim()) || e.innerText.trim()
                       || e.getAttribute('aria-label'))).map(e => e.outerHTML)""")
    assert unnamed == []
    shot(page, "history")

    # The log, downloaded through the page's own link (the browser's cookie, no token).
    stopped = next(i for i in items if i["status"] == "stopped")
    with page.expect_download() as info:
        page.click(f"tr[data-session-id='{stopped['id']}'] a.download-log")
    path = tmp_path / "log.csv"
    info.value.save_as(path)
    text = path.read_text()
    header = text.splitlines()[0].split(",")
    assert all(c in header for c in REQUIRED)  # docs/formats.md: by name, any order
    log = parse_log(text)
    meta = stopped["meta"]
    assert len(log["time_s"]) == meta["periods"] == stopped["summary"]["log_rows"]
    assert log["time_s"][-1] - log["time_s"][0] == pytest.approx(meta["session_time_s"], abs=1e-6)
    assert np.all(np.diff(log["time_s"]) > 0)
    assert np.allclose(np.diff(log["time_s"]), 1.0 / meta["rate_hz"], atol=1e-6)
    # Cut short by the stop: the run phase is shorter than the 20 s asked for, the retreat follows.
    run = run_mask(log)
    assert 0.5 < log["time_s"][run][-1] - log["time_s"][run][0] < 15.0
    assert "retreat" in set(log.get("phase", []))
    with page.expect_download() as info:
        page.click(f"tr[data-session-id='{stopped['id']}'] a.download-meta")
    info.value.save_as(tmp_path / "meta.json")
    assert '"session_id"' in (tmp_path / "meta.json").read_text()
    assert not page.js_errors


def series(page, name):
    """A time plot's data: [x, series 1, ...] as lists (null for a gap)."""
    return page.evaluate(f"window.airgait.plots[{name!r}].data.map(a => Array.from(a))")


def rows_of(log_t, drawn_t):
    """The log rows the drawn times are (each drawn point must be a logged row)."""
    idx = np.searchsorted(log_t, np.asarray(drawn_t) - 1e-9)
    idx = np.clip(idx, 0, len(log_t) - 1)
    np.testing.assert_allclose(log_t[idx], drawn_t, atol=1e-9)
    return idx


def test_session_page_figures_are_the_log(signed_in, sessions):
    page = signed_in
    s = next(i for i in sessions["items"] if i["status"] == "stopped")
    log = s["log"]
    goto(page, "#/history", "#history-table")
    page.select_option("#history-patient", PATIENT)
    page.wait_for_selector(f"tr[data-session-id='{s['id']}'] a.open-session")
    t0 = time.monotonic()
    page.click(f"tr[data-session-id='{s['id']}'] a.open-session")
    page.wait_for_selector("main .view-box[data-figures='ready']", timeout=30000)
    ready_s = time.monotonic() - t0
    assert page.url.endswith(f"#/sessions/{s['id']}")
    assert "stopped" in page.inner_text("#session-status")
    no_placeholders(page)

    # Hip and knee: same time span as the log, every point a logged row, degrees converted right.
    for joint, conv in (("hip", lambda v: (math.pi / 2 - v) * DEG), ("knee", lambda v: v * DEG)):
        t, ref, meas = series(page, f"session_{joint}")
        assert t[0] == pytest.approx(log["time_s"][0], abs=1e-9)
        assert t[-1] == pytest.approx(log["time_s"][-1], abs=1e-9)
        idx = rows_of(log["time_s"], t)
        np.testing.assert_allclose(ref, conv(log[f"{joint}_ref_rad"][idx]), atol=1e-9)
        np.testing.assert_allclose(meas, conv(log[f"{joint}_rad"][idx]), atol=1e-9)
        # The extremes of the log are drawn (the range of motion survives any thinning).
        full = conv(log[f"{joint}_rad"])
        assert max(meas) == pytest.approx(full.max(), abs=1e-9) and min(meas) == pytest.approx(full.min(), abs=1e-9)
    # The six pressures.
    p = series(page, "session_pressure")
    assert len(p) == 7
    idx = rows_of(log["time_s"], p[0])
    for k, m in enumerate(MUSCLES):
        np.testing.assert_allclose(p[k + 1], log[f"p_cmd_{m}_mpa"][idx], atol=1e-12)
        assert all(0.0 <= v <= 0.5 + 1e-12 for v in p[k + 1])  # the safety layer's range
    # The ankle path: the double pendulum of the logged angles; length as over every run row.
    links = s["meta"]["model"]["parameters"]["links"]
    l1, l2 = links["thigh_length_m"], links["shank_length_m"]
    _, (mx, my), (rx, ry) = page.evaluate(ANKLE_DATA)
    run = run_mask(log)
    th1, th2 = log["hip_rad"][run], log["knee_rad"][run]
    x, y = l1 * np.cos(th1) + l2 * np.cos(th1 + th2), -l1 * np.sin(th1) - l2 * np.sin(th1 + th2)
    length = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    drawn = float(np.sum(np.hypot(np.diff(mx), np.diff(my))))
    assert len(mx) == min(3000, int(run.sum()))
    assert drawn == pytest.approx(length, rel=1e-9 if len(mx) == run.sum() else 0.05)
    assert page.evaluate("window.airgait.sessionFigures.ankle.pathLengthM") == pytest.approx(length, rel=1e-9)
    r1, r2 = log["hip_ref_rad"][run], log["knee_ref_rad"][run]
    np.testing.assert_allclose(ry[0], -l1 * np.sin(r1[0]) - l2 * np.sin(r1[0] + r2[0]), atol=1e-12)
    # Metrics shown as in the log.
    shown = page.inner_text("td[data-col='rms_hip_deg']")
    assert float(shown) == pytest.approx(log_rmse_deg(log, "hip"), abs=0.006)
    # The 3D view is embedded when the server has it; otherwise the page says so.
    assert page.locator("#viewer-frame").count() == 1 or page.locator("#viewer-missing").count() == 1
    assert not page.js_errors
    print(f"session page: figures ready {ready_s * 1000:.0f} ms after the click ({len(log['time_s'])} log rows)")
    shot(page, "session")


def test_thinning_keeps_every_extreme_and_the_budget(signed_in):
    """The figures' thinning of a long log (a 60 s session at 200 Hz: 12000 rows), in the browser."""
    out = signed_in.evaluate("""async () => {
        const f = await import('/static/js/figures.js');
        const n = 12000, a = new Float64Array(n), b = new Float64Array(n);
        for (let i = 0; i < n; i++) { a[i] = Math.sin(2 * Math.PI * i / 200) + 0.01 * Math.sin(i * 7.3);
                                      b[i] = Math.cos(2 * Math.PI * i / 137); }
        a[4321] = 5; b[777] = -5;
        const idx = Array.from(f.decimateIndices(n, [a, b], 2000));
        const pa = idx.map(i => a[i]), pb = idx.map(i => b[i]);
        return {len: idx.length, first: idx[0], last: idx[idx.length - 1],
                sorted: idx.every((v, k) => k === 0 || v > idx[k - 1]),
                maxA: Math.max(...pa), minB: Math.min(...pb), has4321: idx.includes(4321), has777: idx.includes(777),
                small: f.decimateIndices(50, [a], 2000).length};
    }""")
    assert out["len"] <= 2000 and out["len"] > 1000
    assert out["first"] == 0 and out["last"] == 11999 and out["sorted"]
    assert out["has4321"] and out["has777"] and out["maxA"] == 5 and out["minB"] == -5
    assert out["small"] == 50


def test_progress_view_one_point_per_session_with_the_endpoints_numbers(signed_in, sessions):
    page = signed_in
    progress = sessions["progress"]["sessions"]
    items = sessions["items"]
    assert [r["id"] for r in progress] == [i["id"] for i in items]  # oldest first, all three finished
    goto(page, f"#/patients/{PATIENT}/progress", "main .view-box[data-loaded='true']")
    n = len(items)
    err = series(page, "progress_error")
    rom = series(page, "progress_rom")
    settings = series(page, "progress_settings")
    for data in (err, rom, settings):
        assert all(len(col) == n for col in data)  # one point per session
    starts = [np.datetime64(r["started"].replace("+00:00", "")).astype("datetime64[us]").astype(float) / 1e6
              for r in progress]
    np.testing.assert_allclose(err[0], starts, atol=1e-3)
    for k, (row, item) in enumerate(zip(progress, items)):
        for j, joint in enumerate(("hip", "knee")):
            assert err[1 + j][k] == pytest.approx(row["rmse_rad"][joint] * DEG, rel=1e-12)
            assert err[1 + j][k] == pytest.approx(log_rmse_deg(item["log"], joint), rel=1e-5)
            lo, hi = log_rom_flexion_deg(item["log"], joint)
            assert rom[1 + 2 * j][k] == pytest.approx(hi, abs=1e-9)  # max flexion
            assert rom[2 + 2 * j][k] == pytest.approx(lo, abs=1e-9)
        assert settings[1][k] == row["base_force_n"] == item["base_force_n"]
        assert settings[2][k] == row["frequency_hz"] == item["frequency_hz"]
    table = page.eval_on_selector_all("#progress-table tbody tr", "trs => trs.map(tr => tr.dataset.sessionId)")
    assert table == [r["id"] for r in progress]
    assert page.inner_text("#progress-table tbody tr:nth-child(2) td[data-col='status']").strip().endswith("stopped")
    no_placeholders(page)
    assert not page.js_errors
    shot(page, "progress")


def test_unknown_session_and_patient_say_so(signed_in):
    page = signed_in
    goto(page, "#/sessions/no-such-session", "#session-status")
    page.wait_for_function("document.querySelector('#session-status').innerText.includes('No session')")
    goto(page, "#/patients/nobody/progress", "#progress-info")
    page.wait_for_function("document.querySelector('#progress-info').innerText.includes('No patient')")
    assert not page.js_errors


def test_log_parser_in_the_browser_reads_a_60_s_log_and_refuses_damage(signed_in, sessions, dashboard):
    """static/js/csv.js on a 60 s log at 200 Hz (12000 rows, made from a real log's lines, columns
    in reverse order: by name, not order), a last line cut short, and damaged logs (one-line errors)."""
    real = httpx.get(dashboard.base + sessions["items"][0]["summary"]["links"]["log"], headers=dashboard.headers).text
    lines = [line for line in real.splitlines() if line]
    header, body = lines[0].split(","), [line.split(",") for line in lines[1:]]
    order = list(reversed(range(len(header))))
    rows = [[f"{k * 0.005:.6f}" if header[j] == "time_s" else body[k % len(body)][j] for j in order]
            for k in range(12000)]
    head = ",".join(header[j] for j in order)
    text = head + "\n" + "\n".join(",".join(r) for r in rows) + "\n" + ",".join(rows[0][: len(order) // 2])
    hip_at = order.index(header.index("hip_rad"))
    bad_row = list(rows[1])
    bad_row[hip_at] = "1.2.3"
    damaged = head + "\n" + ",".join(rows[0]) + "\n" + ",".join(bad_row) + "\n" + ",".join(rows[2]) + "\n"
    out = signed_in.evaluate("""async ([text, damaged]) => {
        const c = await import('/static/js/csv.js'), f = await import('/static/js/figures.js');
        const t0 = performance.now();
        const log = c.parseLog(text);
        const idx = f.decimateIndices(log.rows, [log.columns.hip_rad, log.columns.knee_rad], 2000);
        const ms = performance.now() - t0;
        const errors = [];
        for (const bad of ['', 'time_s,hip_rad\\n0,1\\n', damaged]) {
            try { c.parseLog(bad); errors.push(null); } catch (e) { errors.push(e.message); }
        }
        return {rows: log.rows, t_last: log.columns.time_s[log.rows - 1], hip7: log.columns.hip_rad[7],
                phase7: log.text.phase ? log.text.phase[7] : null, drawn: idx.length, ms, errors};
    }""", [text, damaged])
    assert out["rows"] == 12000 and out["t_last"] == pytest.approx(11999 * 0.005)  # the cut line dropped
    assert out["hip7"] == float(body[7][header.index("hip_rad")])
    assert out["phase7"] == body[7][header.index("phase")]
    assert out["drawn"] <= 2000
    assert out["errors"][0] == "the log is empty"
    assert "lacks column(s)" in out["errors"][1] and "hip_ref_rad" in out["errors"][1]
    assert out["errors"][2] == "log line 3: column hip_rad holds '1.2.3', not a number"
    print(f"csv.js: 12000-row log parsed and thinned in {out['ms']:.0f} ms")


def test_history_pages_through_many_sessions_rebuilt_from_the_folders(page, dashboard, sessions, tmp_path):
    """A sessions folder of 45 sessions (copies of a real one) and no index: the server rebuilds the
    index from the folders; the history pages through them 20 at a time, newest first."""
    import json
    import shutil

    from tests.browser.conftest import DashboardServer

    root = tmp_path / "many"
    (root / "_patients").mkdir(parents=True)
    shutil.copy(dashboard.sessions_dir / "_patients" / f"{PATIENT}.json", root / "_patients")
    src = dashboard.sessions_dir / sessions["items"][0]["id"]
    ids = []
    for k in range(45):
        sid = f"20250101T{k // 60:02d}{k % 60:02d}00Z-sine-{k:06x}"
        shutil.copytree(src, root / sid)
        meta = json.loads((root / sid / "meta.json").read_text())
        meta["session_id"], meta["start_time"] = sid, f"2025-01-01T{k // 60:02d}:{k % 60:02d}:00+00:00"
        (root / sid / "meta.json").write_text(json.dumps(meta))
        ids.append(sid)
    long_id, long_log = _long_session(root, src)
    server = DashboardServer(root).start()
    try:
        page.goto(server.printed_url())
        page.wait_for_function("window.airgait && window.airgait.orthosis !== null")
        goto(page, "#/history", "main .view-box[data-loaded='true']")
        page.select_option("#history-patient", PATIENT)
        seen = []
        for first, last in ((1, 20), (21, 40), (41, 45)):
            page.wait_for_function(f"document.querySelector('#history-info').innerText.startsWith("
                                   f"'Sessions {first}–{last} of 45') && document.querySelector('main .view-box')"
                                   ".dataset.loaded === 'true'")
            page_ids = page.eval_on_selector_all("#history-table tbody tr", "trs => trs.map(t => t.dataset.sessionId)")
            assert len(page_ids) == last - first + 1
            seen += page_ids
            if last < 45:
                assert page.is_enabled("#history-next")
                page.click("#history-next")
        assert page.is_disabled("#history-next") and page.is_enabled("#history-prev")
        assert seen == list(reversed(ids))  # newest first, none twice, none missed
        # Every copy has the original's numbers (the summary of each read from its own files).
        shown = page.eval_on_selector_all("#history-table td[data-col='rms_hip_deg']",
                                          "tds => tds.map(t => t.dataset.value)")
        assert len(shown) == 5
        want = log_rmse_deg(sessions["items"][0]["log"], "hip")
        assert [float(v) for v in shown] == pytest.approx([want] * 5, rel=1e-5)
        page.click("#history-prev")
        page.wait_for_function("document.querySelector('#history-info').innerText.startsWith('Sessions 21–40 of 45')")
        _check_long_session_page(page, long_id, long_log, json.loads((src / "meta.json").read_text()))
        assert not page.js_errors
    finally:
        server.stop()


def _long_session(root, src):
    """A 60 s session at 200 Hz (12000 rows): the real log's run rows (two whole cycles of a 1 Hz
    sine) repeated, session time continued; with another patient so the paging above is unchanged."""
    import json
    import shutil

    sid = "20240101T000000Z-sine-10n9"
    shutil.copytree(src, root / sid)
    lines = (src / "log.csv").read_text().splitlines()
    header = lines[0].split(",")
    it, ip = header.index("time_s"), header.index("phase")
    run = [line.split(",") for line in lines[1:] if line and line.split(",")[ip] == "run"]
    run = run[: (len(run) // 200) * 200]  # whole cycles
    rows = []
    for k in range(12000):
        cells = list(run[k % len(run)])
        cells[it] = f"{k * 0.005:.6f}"
        rows.append(",".join(cells))
    (root / sid / "log.csv").write_text(lines[0] + "\n" + "\n".join(rows) + "\n")
    meta = json.loads((root / sid / "meta.json").read_text())
    meta.update(session_id=sid, periods=12000, session_time_s=59.995, start_time="2024-01-01T00:00:00+00:00")
    (root / sid / "meta.json").write_text(json.dumps(meta))
    server = json.loads((root / sid / "session.json").read_text())
    server["patient_id"] = None
    (root / sid / "session.json").write_text(json.dumps(server))
    return sid, parse_log((root / sid / "log.csv").read_text())


def _check_long_session_page(page, sid, log, meta):
    t0 = time.monotonic()
    goto(page, f"#/sessions/{sid}", "main .view-box[data-figures='ready']")
    ready_ms = 1000 * (time.monotonic() - t0)
    assert len(log["time_s"]) == 12000
    for joint, conv in (("hip", lambda v: (math.pi / 2 - v) * DEG), ("knee", lambda v: v * DEG)):
        t, ref, meas = series(page, f"session_{joint}")
        assert 1000 < len(t) <= 2000  # thinned for drawing
        assert t[0] == log["time_s"][0] and t[-1] == pytest.approx(59.995, abs=1e-9)
        idx = rows_of(log["time_s"], t)
        np.testing.assert_allclose(meas, conv(log[f"{joint}_rad"][idx]), atol=1e-9)
        np.testing.assert_allclose(ref, conv(log[f"{joint}_ref_rad"][idx]), atol=1e-9)
        full = conv(log[f"{joint}_rad"])
        assert max(meas) == pytest.approx(full.max(), abs=1e-9) and min(meas) == pytest.approx(full.min(), abs=1e-9)
    _, (mx, my), _ = page.evaluate(ANKLE_DATA)
    links = meta["model"]["parameters"]["links"]
    l1, l2 = links["thigh_length_m"], links["shank_length_m"]
    th1, th2 = log["hip_rad"], log["knee_rad"]
    x, y = l1 * np.cos(th1) + l2 * np.cos(th1 + th2), -l1 * np.sin(th1) - l2 * np.sin(th1 + th2)
    full = float(np.sum(np.hypot(np.diff(x), np.diff(y))))
    assert len(mx) == 3000
    assert float(np.sum(np.hypot(np.diff(mx), np.diff(my)))) == pytest.approx(full, rel=0.05)  # chords of 4 rows
    assert "drawn from" in page.inner_text("#figures-note")
    no_placeholders(page)
    print(f"session page of a 60 s log (12000 rows): figures ready {ready_ms:.0f} ms after navigation")
    shot(page, "session-long")
