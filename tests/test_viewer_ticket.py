"""The 3D view's ticket: what lets the dashboard's cross-site frame (its own renderer process) in.

It opens /viewer paths only, only with the right MAC and before its expiry, and it is handed out
only to an authorized page (app/server/security.py viewer_ticket; static/js/viewer.js)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from app.server import create_app
from app.server.security import VIEWER_TICKET_S, viewer_ticket, viewer_ticket_ok

TOKEN = "ticket-token-abcdefghijklmnop"


@pytest.fixture(scope="module")
def anon(tmp_path_factory):
    app = create_app(tmp_path_factory.mktemp("ticket"), token=TOKEN, allowed_hosts=("testserver",), viewer=False)
    with TestClient(app) as c:
        yield c


def test_only_an_authorized_page_gets_a_ticket(anon):
    assert anon.get("/api/viewer/ticket").status_code == 401
    r = anon.get("/api/viewer/ticket", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and r.json()["valid_s"] == VIEWER_TICKET_S
    assert viewer_ticket_ok(TOKEN.encode(), r.json()["ticket"])


def test_a_ticket_opens_the_viewer_paths_and_nothing_else(anon):
    t = viewer_ticket(TOKEN)
    # Past the guard (503: this app runs without the view), also from an opaque origin.
    assert anon.get(f"/viewer/?ticket={t}").status_code == 503
    assert anon.get(f"/viewer/?ticket={t}", headers={"Origin": "null"}).status_code == 503
    assert anon.get("/viewer/").status_code == 401
    # Not the API, and not an opaque origin there.
    assert anon.get(f"/api/patients?ticket={t}").status_code == 401
    assert anon.get(f"/api/patients?ticket={t}", headers={"Origin": "null"}).status_code == 403
    # A foreign origin stays refused even with a ticket.
    assert anon.get(f"/viewer/?ticket={t}", headers={"Origin": "http://evil.example"}).status_code == 403


@pytest.mark.parametrize("bad", ["", "123", "abc.def", f"{int(time.time()) + 100}.{'0' * 64}",
                                 "9" * 40 + ".x", "1.2.3"])
def test_forged_or_malformed_tickets_are_refused(anon, bad):
    assert not viewer_ticket_ok(TOKEN.encode(), bad)
    assert anon.get("/viewer/", params={"ticket": bad}).status_code == 401


def test_a_ticket_expires_and_is_bound_to_the_token(anon):
    old = viewer_ticket(TOKEN, now_s=time.time() - VIEWER_TICKET_S - 1)
    assert not viewer_ticket_ok(TOKEN.encode(), old)
    assert anon.get("/viewer/", params={"ticket": old}).status_code == 401
    other = viewer_ticket("another-servers-token-xyz")
    assert anon.get("/viewer/", params={"ticket": other}).status_code == 401
