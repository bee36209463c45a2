"""The diagnosis in the dashboard: a session whose rig hid a heavier shank, diagnosed from its
session page; the finding shown; the extended model adopted for the patient with one click."""

from __future__ import annotations

import httpx
import pytest

from app.server.store import write_server_file
from controller.runtime.session import SessionConfig, run_session
from tests.browser.conftest import DashboardServer, shot
from tests.diagnosis_cases import TRAJECTORIES


@pytest.fixture(scope="module")
def heavy(tmp_path_factory):
    root = tmp_path_factory.mktemp("diag-dashboard")
    result = run_session(SessionConfig(trajectory=TRAJECTORIES["sine"], duration_s=14.0, seed=51, name="heavy-leg",
                                       effects=["extra_mass:shank=0.8"]), root)
    write_server_file(result.folder, {"patient_id": "p-diag", "notes": "a heavier leg than the model's"})
    server = DashboardServer(root).start()
    try:
        with httpx.Client(base_url=server.base, headers=server.headers) as c:
            assert c.post("/api/patients", json={"id": "p-diag", "display_name": "Diagnosis demo"}).status_code == 201
        yield server, result.folder.name
    finally:
        server.stop()


def test_diagnose_from_the_session_page_and_adopt_the_model(browser, heavy):
    server, sid = heavy
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = context.new_page()
    try:
        page.goto(server.printed_url())
        page.wait_for_function("window.airgait && window.airgait.orthosis !== null")
        page.goto(f"{server.base}/#/sessions/{sid}")
        page.get_by_role("button", name="Diagnose this session").click()
        verdict = page.locator("[data-verdict]")
        verdict.wait_for(timeout=90_000)
        assert verdict.get_attribute("data-verdict") in ("explained", "partly_explained")
        table = page.locator("table.diagnosis-findings")
        assert "extra mass" in table.inner_text() and "shank" in table.inner_text()
        shot(page, "diagnosis")
        page.get_by_role("button", name="Use the extended model for patient p-diag").click()
        page.locator(".adopt-status", has_text="now run on").wait_for(timeout=10_000)
        with httpx.Client(base_url=server.base, headers=server.headers) as c:
            settings = c.get("/api/patients/p-diag").json()["settings"]
        assert settings["params_file"] == f"model-{sid}.toml"
    finally:
        context.close()
