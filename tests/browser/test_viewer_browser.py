"""The 3D view in a real browser: viser's client through the app's relay, signed in and not.

Asserted on data, not pixels: the client's own scene tree (viser exposes it as
``window.__viserSceneTree`` for end-to-end tests), the websocket frames the page receives
(Playwright's websocket events), and the server's view state (GET /api/viewer/state).
"""

from __future__ import annotations

import time

import httpx

from tests.browser.conftest import TOKEN, shot

AUTH = {"Authorization": f"Bearer {TOKEN}"}
SCENE = ("/orthosis/pelvis", "/orthosis/thigh", "/orthosis/shank", "/reference/thigh", "/muscles",
         "/paths/reference", "/paths/measured")


def _state(dashboard) -> dict:
    return httpx.get(dashboard.base + "/api/viewer/state", headers=AUTH, timeout=10).json()


def test_signed_in_page_shows_the_live_leg(signed_in, dashboard):
    page = signed_in
    frames: list[float] = []
    sockets: list[str] = []

    def on_socket(ws):
        sockets.append(ws.url)
        if ws.url.endswith("/viewer/ws"):
            ws.on("framereceived", lambda _: frames.append(time.monotonic()))

    page.on("websocket", on_socket)
    # The URL the dashboard embeds (static/js/viewer.js), opened in the page's own origin.
    url = page.evaluate("import('/static/js/viewer.js').then(m => m.viewerUrl())")
    assert url.startswith("/viewer/?websocket=") and "initialCameraPosition=" in url
    t0 = time.monotonic()
    response = page.goto(dashboard.base + url)
    assert response.status == 200
    page.wait_for_function(
        f"window.__viserSceneTree && {list(SCENE)!r}.every(k => k in window.__viserSceneTree.getState())",
        timeout=20000)
    loaded_s = time.monotonic() - t0
    assert any(u.endswith("/viewer/ws") for u in sockets)
    state = _state(dashboard)
    assert state["clients"] >= 1 and state["relay"]["open"] >= 1  # the client is connected, through the relay
    # A session: the page receives the scene's updates live.
    r = httpx.post(dashboard.base + "/api/sessions", headers=AUTH, timeout=10,
                   json={"trajectory": {"kind": "sine", "frequency_hz": 0.5}, "duration_s": 5.0})
    assert r.status_code == 201, r.text
    deadline = time.monotonic() + 20
    while _state(dashboard)["mode"] != "live" or not _state(dashboard)["seq"]:
        assert time.monotonic() < deadline, "the view never went live"
        page.wait_for_timeout(100)  # (the sync API delivers the page's events only while it waits)
    page.wait_for_timeout(500)
    # The rate: what the relay sent to this page's websocket (server side), over 3 s of the session.
    sent0, page0, t_start = _state(dashboard)["relay"]["to_browser_messages"], len(frames), time.monotonic()
    page.wait_for_timeout(3000)
    sent1, page1, t_end = _state(dashboard)["relay"]["to_browser_messages"], len(frames), time.monotonic()
    sent_rate, seen_rate = (sent1 - sent0) / (t_end - t_start), (page1 - page0) / (t_end - t_start)
    print(f"viewer: page loaded and scene complete in {loaded_s:.2f} s; the relay sent {sent_rate:.1f} scene "
          f"frames/s to the page, which saw {seen_rate:.1f}/s (Playwright's events, late under load)")
    assert sent_rate >= 20.0, sent_rate  # the issue: updated live, >= 20 Hz in the browser
    assert page.js_errors == []
    # ... and every frame sent reached the page: once the session is over, the page has seen as many
    # frames as the relay sent on its (only) connection.
    sid = r.json()["id"]
    deadline = time.monotonic() + 20
    while httpx.get(f"{dashboard.base}/api/sessions/{sid}", headers=AUTH).json()["status"] not in (
            "completed", "stopped", "aborted") and time.monotonic() < deadline:
        page.wait_for_timeout(200)
    relay = _state(dashboard)["relay"]
    deadline = time.monotonic() + 10
    while len(frames) < relay["to_browser_messages"] and time.monotonic() < deadline:
        page.wait_for_timeout(100)
        relay = _state(dashboard)["relay"]
    assert relay["connections"] == 1 and len(frames) == relay["to_browser_messages"]
    # In a frame as narrow as the dashboard's, viser shows its control panel as a bottom sheet,
    # open over the leg; the relay's page hides it (it holds no control of ours), the canvas stays.
    page.set_viewport_size({"width": 500, "height": 420})
    page.wait_for_timeout(500)
    sheet = page.evaluate("""() => [...document.querySelectorAll('.mantine-Paper-root')]
        .filter(e => e.style.position === 'fixed' && e.style.bottom === '0px')
        .map(e => getComputedStyle(e).display)""")
    assert sheet and all(d == "none" for d in sheet), sheet
    assert page.locator("canvas").first.is_visible()
    # The screenshot (an artifact, not a check) once the session is over: a software-rendered
    # WebGL page busy with 40 updates/s can keep a screenshot waiting past its timeout.
    try:
        shot(page, "viewer-live")
    except Exception as error:  # noqa: BLE001 - Playwright's TimeoutError: report, do not fail
        print(f"viewer: no screenshot ({type(error).__name__})")


def test_token_less_browser_gets_neither_page_nor_websocket(page, dashboard):
    sockets: list[str] = []
    page.on("websocket", lambda ws: sockets.append(ws.url))
    response = page.goto(dashboard.base + f"/viewer/?websocket=ws://127.0.0.1:{dashboard.port}/viewer/ws")
    assert response.status == 401
    time.sleep(0.5)
    assert sockets == []
    assert page.evaluate("typeof window.__viserSceneTree") == "undefined"
    # The page's own attempt at the relay, token-less, is refused before any scene message.
    outcome = page.evaluate(
        """() => new Promise(resolve => {
             const ws = new WebSocket(`ws://${location.host}/viewer/ws`, ['viser-v0']);
             let got = 0;
             ws.onmessage = () => { got += 1; };
             ws.onopen = () => resolve('open');
             ws.onclose = () => resolve(`closed:${got}`);
             setTimeout(() => resolve('timeout'), 5000);
           })""")
    assert outcome == "closed:0"
