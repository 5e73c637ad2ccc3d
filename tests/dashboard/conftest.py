"""Fixtures of the dashboard tests: a live service with API keys and a headless Chromium."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from service.settings import Settings
from tests.dashboard.live import LiveService, launch_chromium

ROBOT_KEY = "robot-key-for-tests"
VIEWER_KEY = "viewer-key-for-tests"


def start_service(data_dir) -> LiveService:
    """The service on a free 127.0.0.1 port, with a robot and a viewer key."""
    settings = Settings(data_dir=data_dir, api_keys=[f"robot:{ROBOT_KEY}", f"viewer:{VIEWER_KEY}"])
    return LiveService(settings).start()


@pytest.fixture
def live(tmp_path) -> Iterator[LiveService]:
    """A service of the test's own, for tests that change what it holds."""
    service = start_service(tmp_path)
    yield service
    service.stop()


@pytest.fixture(scope="module")
def shared_live(tmp_path_factory) -> Iterator[LiveService]:
    """One service for a module's tests that only read what it holds."""
    service = start_service(tmp_path_factory.mktemp("shared"))
    yield service
    service.stop()


@pytest.fixture
def robot(live):
    with live.client(ROBOT_KEY) as client:
        yield client


@pytest.fixture(scope="module")
def _chromium():
    """Debian's chromium under Playwright, one per module; a missing chromium fails the tests."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = launch_chromium(playwright)
        yield chromium
        chromium.close()


@pytest.fixture
def browser(request, _chromium):
    """The module's Chromium, for tests marked ``browser`` only, so that
    ``-m "not browser"`` leaves out every test that needs one."""
    if request.node.get_closest_marker("browser") is None:
        pytest.fail(f"{request.node.nodeid} uses the browser fixture: mark it browser")
    return _chromium


class Console:
    """Errors the page wrote to its console, uncaught exceptions, and requests it made."""

    def __init__(self, page) -> None:
        self.errors: list[str] = []
        self.requests: list[str] = []
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.errors.append(f"uncaught: {exc}"))
        page.on("request", lambda request: self.requests.append(request.url))

    def _console(self, message) -> None:
        if message.type == "error":
            where = message.location.get("url", "") if message.location else ""
            self.errors.append(f"{message.text} ({where})")


def open_page(browser, live, path: str, key: str | None = ROBOT_KEY):
    """A new tab on ``path``; with a key, the tab holds it as if the person had entered it."""
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    if key is not None:
        context.add_init_script(f"sessionStorage.setItem('sis-api-key', {key!r});")
    page = context.new_page()
    page.set_default_timeout(15_000)
    console = Console(page)
    page.goto(live.url + path)
    return page, console
