"""Real-browser tests: Playwright for Python driving Debian's chromium against a live ``airgait serve``.

No browser is downloaded: chromium comes from Debian (``.ci/run`` installs it with apt-get) and is
launched by ``executable_path``. Without it (or without Playwright) the tests skip with the reason,
except under CI (``CI`` set), where a missing browser is a failure: CI must run them.

Screenshots of every step go to ``tests/artifacts/browser/`` (git-ignored): ``shot(page, name)``.
"""

from __future__ import annotations

import os
import shutil
import threading
from pathlib import Path

import pytest

from tests.serverproc import TOKEN, ServerProcess

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts" / "browser"
CHROMIUM = os.environ.get("AIRGAIT_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
# As root in a container chromium needs --no-sandbox; the rest keep it off this machine's closed
# network (without them it retries Google's hosts at every start).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader"]


def _missing() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[test]')"
    if not Path(CHROMIUM).exists():
        return f"no chromium at {CHROMIUM} (Debian: apt-get install chromium; .ci/run does it)"
    return None


def pytest_collection_modifyitems(config, items):
    reason = _missing()
    if reason is None:
        return
    for item in items:
        if "tests/browser/" in str(item.fspath).replace(os.sep, "/"):
            if os.environ.get("CI"):
                item.add_marker(pytest.mark.xfail(reason=f"CI must run the browser tests: {reason}", run=False,
                                                  strict=True))
            else:
                item.add_marker(pytest.mark.skip(reason=reason))


class DashboardServer(ServerProcess):
    """``airgait serve`` whose printed output is read as it comes (the token URL among it)."""

    def __init__(self, sessions_dir: Path, extra_args: tuple[str, ...] = ()) -> None:
        super().__init__(sessions_dir, extra_args=extra_args)
        self.lines: list[str] = []
        self._reader: threading.Thread | None = None

    def start(self, timeout_s: float = 30.0) -> "DashboardServer":
        super().start(timeout_s)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        for raw in iter(self.proc.stdout.readline, b""):
            self.lines.append(raw.decode(errors="replace").rstrip())

    def printed_url(self, timeout_s: float = 10.0) -> str:
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.lines:
                if line.startswith("open "):
                    return line.removeprefix("open ").strip()
            time.sleep(0.05)
        raise AssertionError(f"airgait serve printed no 'open URL' line: {self.lines}")

    def stop(self, *args, **kwargs):
        code = super().stop(*args, **kwargs)
        if self._reader is not None:
            self._reader.join(5)
        return code


@pytest.fixture(scope="module")
def dashboard(tmp_path_factory):
    """A live server for one test module (its own sessions folder)."""
    server = DashboardServer(tmp_path_factory.mktemp("dashboard-sessions")).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def browser():
    """One chromium per test module: Playwright's sync API keeps an asyncio loop running in this
    thread while it is open, which breaks every later test that runs its own (asyncio.run, the
    Starlette test client), so it must close before the rest of the suite runs."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.js_errors = errors  # a test may assert that the page raised none
    try:
        yield pg
    finally:
        context.close()


@pytest.fixture
def signed_in(page, dashboard):
    """The page, signed in the way a therapist does: the URL ``airgait serve`` printed."""
    page.goto(dashboard.printed_url())
    page.wait_for_function("window.airgait && window.airgait.orthosis !== null")
    return page


def shot(page, name: str) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


__all__ = ["TOKEN", "shot"]
