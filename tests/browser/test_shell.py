"""The page shell: the token URL signs in; without the token there is no data."""

from __future__ import annotations

from tests.browser.conftest import shot


def test_printed_url_signs_in_and_drops_the_token(signed_in, dashboard):
    assert "token=" not in signed_in.url  # the server traded it for an HttpOnly cookie
    assert signed_in.evaluate("window.airgait.orthosis.muscles.length") == 6
    # The stop bar is there and reachable by keyboard.
    assert signed_in.get_by_role("button", name="Emergency stop").is_visible()
    shot(signed_in, "shell")


def test_without_token_no_data(page, dashboard):
    response = page.goto(dashboard.base + "/")
    assert response.status == 401
    assert page.locator("#sign-in").is_visible()
    # The API refuses the token-less browser too.
    status = page.evaluate("fetch('/api/patients').then(r => r.status)")
    assert status == 401
