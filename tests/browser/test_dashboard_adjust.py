"""The Live view's adjustment controls (static/js/adjust.js) in a real browser against a live
``airgait serve``: enabled in the run phase; − / + and a typed value change the session's settings
(the server's answer says so, GET /api/sessions/{id} agrees, events.jsonl holds them); a refusal is
shown in words next to its control and changes nothing; guidance is offered only where the
controller has one. Screenshots: tests/artifacts/browser/."""

from __future__ import annotations

import time

import httpx

from tests.browser.conftest import ARTIFACTS
from tests.serverproc import wait_run_phase, wait_status


def _settings(api, sid):
    return api.get(f"/api/sessions/{sid}").json()["settings"]


def test_the_live_controls_adjust_the_session_and_say_why_not(signed_in, dashboard):
    page = signed_in
    with httpx.Client(base_url=dashboard.base, headers=dashboard.headers, timeout=10.0) as api:
        r = api.post("/api/sessions", json={"trajectory": {"kind": "sine", "frequency_hz": 0.5}, "duration_s": 30.0})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        try:
            page.evaluate("location.hash = '#/live'")
            page.wait_for_selector("#live-adjust")
            wait_run_phase(api, sid)
            plus = "#adjust-hip_amplitude_fraction-plus"
            page.wait_for_function(f"!document.querySelector('{plus}').disabled", timeout=15000)
            assert page.input_value("#adjust-hip_amplitude_fraction") == "100"
            # The paper controller is feedforward: no guidance to offer.
            assert page.evaluate("document.querySelector('#adjust-guidance_fraction').closest('.field').hidden")

            page.click("#adjust-hip_amplitude_fraction-minus")
            said = "#adjust-hip_amplitude_fraction-said"
            page.wait_for_function(f"document.querySelector('{said}').textContent.startsWith('Set to 95')")
            assert _settings(api, sid)["hip_amplitude_fraction"] == 0.95
            assert page.input_value("#adjust-hip_amplitude_fraction") == "95"

            page.fill("#adjust-period_s", "2.5")
            page.press("#adjust-period_s", "Enter")
            page.wait_for_function("document.querySelector('#adjust-period_s-said').textContent.startsWith('Set to 2.5')")
            assert _settings(api, sid)["period_s"] == 2.5

            # Beyond the orthosis's range of motion: refused, in words, next to the control.
            page.fill("#adjust-knee_amplitude_fraction", "150")
            page.click("#adjust-knee_amplitude_fraction-set")
            error = "#adjust-knee_amplitude_fraction-error"
            page.wait_for_selector(f"{error}:not([hidden])")
            text = page.text_content(error)
            assert text.startswith("Not changed: knee_amplitude_fraction:") and "range-of-motion limit" in text
            assert page.get_attribute("#adjust-knee_amplitude_fraction", "aria-invalid") == "true"
            assert _settings(api, sid)["knee_amplitude_fraction"] == 1.0
            # Outside what a request may carry at all: said in the page's units, nothing sent.
            page.fill("#adjust-base_force_n", "5000")
            page.press("#adjust-base_force_n", "Enter")
            page.wait_for_selector("#adjust-base_force_n-error:not([hidden])")
            assert "0 to 1000 (N)" in page.text_content("#adjust-base_force_n-error")
            events = api.get(f"/api/sessions/{sid}/events").json()["events"]
            assert [(e["field"], e["old"], e["new"]) for e in events] == [("hip_amplitude_fraction", 1.0, 0.95),
                                                                            ("period_s", 2.0, 2.5)]
            assert page.js_errors == []
        finally:
            api.post("/api/stop")
            wait_status(api, sid, ("completed", "stopped", "aborted", "interrupted"), 20.0)
    # After the session the controls are off again.
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not page.evaluate("document.querySelector('#adjust-hip_amplitude_fraction-plus').disabled"):
        time.sleep(0.1)
    assert page.evaluate("document.querySelector('#adjust-hip_amplitude_fraction-plus').disabled")
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.locator("#live-adjust").screenshot(path=str(ARTIFACTS / "live-adjust.png"))  # the panel, its words
    # The session page shows them on its time axis and in a table.
    page.evaluate(f"location.hash = '#/sessions/{sid}'")
    page.wait_for_function("document.querySelector('.view-box > *') && "
                           "document.querySelector('[data-figures]').dataset.figures !== 'loading'", timeout=30000)
    assert page.evaluate("document.querySelector('[data-figures]').dataset.figures") == "ready"
    assert page.evaluate("window.airgait.adjustmentMarks") == 2
    cells = page.evaluate("[...document.querySelectorAll('#session-adjustments tbody tr')].map("
                          "(r) => [...r.cells].map((c) => c.textContent))")
    assert [c[1:3] + c[4:] for c in cells] == [["Hip amplitude [% of the set amplitude]", "100 → 95", "token"],
                                                ["Speed: cycle period [s per cycle]", "2 → 2.5", "token"]]
    page.locator("#session-figures").screenshot(path=str(ARTIFACTS / "session-adjustments.png"))
    assert page.js_errors == []
