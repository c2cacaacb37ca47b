"""Browser-test plumbing: Debian's Chromium through Playwright (never ``playwright install``), a
uvicorn thread serving an app on 127.0.0.1, and screenshots under ``test-output/screenshots/``."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SCREENSHOTS = REPO_ROOT / "test-output" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--disable-quic",
]
LAPTOP = {"width": 1280, "height": 860}
PHONE = {"width": 390, "height": 844}


from tests.fixtures.services import free_port  # noqa: E402 -- kept next to the fixtures that use it


class ServerThread:
    """Runs an ASGI app with uvicorn in a daemon thread on a free loopback port."""

    def __init__(self, app) -> None:  # type: ignore[no-untyped-def]
        import uvicorn

        self.port = free_port()
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="off"))
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> ServerThread:
        self.thread.start()
        deadline = time.monotonic() + 15
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.02)
        return self

    def __exit__(self, *exc) -> None:  # type: ignore[no-untyped-def]
        self.server.should_exit = True
        self.thread.join(timeout=10)


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    ci = os.environ.get("CI", "").lower() == "true"
    try:
        import playwright.sync_api as playwright
    except ImportError:
        if ci:
            pytest.fail("playwright is not installed (required when CI=true)")
        pytest.skip("playwright is not installed")
    if not Path(CHROMIUM).is_file():
        if ci:
            pytest.fail(f"{CHROMIUM} not installed (required when CI=true: apt-get install chromium)")
        pytest.skip(f"{CHROMIUM} not installed")
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser):  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport=LAPTOP)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.js_errors = errors  # type: ignore[attr-defined]
    yield pg
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def wait_until(pg, expression: str, timeout: float = 30_000) -> None:  # type: ignore[no-untyped-def]
    """Wait until the JavaScript ``expression`` is truthy on page ``pg`` (milliseconds).

    Instead of ``page.wait_for_function``: Playwright polls that with ``eval`` inside the page,
    which the site's Content-Security-Policy (no ``'unsafe-eval'``, ``server/headers.py``) refuses;
    ``page.evaluate`` goes through the DevTools protocol, which the policy does not govern."""
    deadline = time.monotonic() + timeout / 1000
    while True:
        try:
            if pg.evaluate(expression):
                return
        except Exception as exc:  # the element may not exist yet
            if "Target" in str(exc) and "closed" in str(exc):
                raise
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout} ms waiting for: {expression}")
        time.sleep(0.05)


def screenshot(pg, name: str, full_page: bool = True) -> Path:  # type: ignore[no-untyped-def]
    """Save ``test-output/screenshots/<name>.png``."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    pg.screenshot(path=str(path), full_page=full_page)
    return path
