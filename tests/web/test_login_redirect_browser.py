"""Log-in never sends the browser to another origin (issue 24, row 3), in real Chromium.

Six ``next`` values that exercise the URL parser's quirks (a backslash read as a slash, tab and
newline removed anywhere, scheme-relative and absolute URLs) are tried after a real log-in on the
real app; another host (``evil.example``) is answered by a route in the browser, so a browser that
got there would be seen there. Each must land on ``/`` of the site; a same-origin ``next`` is kept.
The server-side half (the login page renders only a safe ``next``) is checked without a browser.
"""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

import pytest

from tests.web.conftest import LAPTOP, ServerThread
from tests.web.test_accounts_browser import ADMIN_PASSWORD, _site

pytestmark = [pytest.mark.browser]
EVIL = "evil.example"
#: ``next`` exactly as it stands in the query string of /login
PAYLOADS = [
    f"/%5C{EVIL}/",  # "/\evil.example/": a backslash is a slash for http(s)
    f"/%09/{EVIL}/",  # "/<TAB>/evil.example/": tabs are removed before parsing
    f"/%5C%2F{EVIL}/",  # "/\/evil.example/"
    f"/%0A/{EVIL}/",  # "/<LF>/evil.example/": newlines likewise
    f"//{EVIL}/",  # scheme-relative
    f"http://{EVIL}/",  # absolute
    f"/.//{EVIL}/",  # a dot segment: the path resolves to "//evil.example/"
    f"/%2e//{EVIL}/",  # the same, percent-encoded
]


@pytest.fixture
def site(tmp_path: Path):  # type: ignore[no-untyped-def]
    from server import db
    from server.main import create_app

    settings, _ = _site(tmp_path, None, broker_url="memory://", login_attempts_per_ip=100)
    app = create_app(settings)
    with ServerThread(app) as server:
        yield server
    db.dispose_engines()


def _log_in_with_next(browser, base: str, next_query: str, rendered: str | None = None) -> str:  # type: ignore[no-untyped-def]
    """Log in at ``/login?next=<next_query>`` in a fresh context; the URL the browser settles on.
    ``rendered`` replaces what the server put in the form's ``data-next`` (the script's own check)."""
    ctx = browser.new_context(viewport=LAPTOP)
    visited: list[str] = []

    def evil(route):  # type: ignore[no-untyped-def]
        visited.append(route.request.url)
        route.fulfill(status=200, content_type="text/html", body="<h1 id='evil'>another origin</h1>")

    ctx.route(lambda url: urlsplit(url).hostname == EVIL, evil)
    try:
        page = ctx.new_page()
        page.goto(f"{base}/login?next={next_query}")
        if rendered is not None:
            page.eval_on_selector("#login-form", "(f, v) => { f.dataset.next = v; }", rendered)
        page.fill("#login-name", "root")
        page.fill("#login-password", ADMIN_PASSWORD)
        with page.expect_navigation(timeout=15_000):
            page.click("#login-submit")
        page.wait_for_load_state("load")
        assert not visited, f"next={next_query!r} sent the browser to {visited}"
        return page.url
    finally:
        ctx.close()


@pytest.mark.parametrize("payload", PAYLOADS, ids=["backslash", "tab", "backslash-slash", "newline",
                                                    "scheme-relative", "absolute", "dot-segment", "encoded-dot"])
def test_next_to_another_origin_lands_on_the_home_page(site, browser, payload: str) -> None:  # type: ignore[no-untyped-def]
    url = urlsplit(_log_in_with_next(browser, site.url, payload))
    assert (url.hostname, url.port, url.path) == ("127.0.0.1", site.port, "/"), (payload, url.geturl())


@pytest.mark.parametrize("rendered", ["/\\evil.example/", "/\t/evil.example/", "/\n/evil.example/", "//evil.example/",
                                      "http://evil.example/", "javascript:alert(1)", "/.//evil.example/",
                                      "/%2e//evil.example/"])
def test_the_script_checks_next_again(site, browser, rendered: str) -> None:  # type: ignore[no-untyped-def]
    """Were the page to carry an unsafe ``next``, the script itself still stays on the site."""
    url = urlsplit(_log_in_with_next(browser, site.url, "/", rendered=rendered))
    assert (url.hostname, url.port, url.path) == ("127.0.0.1", site.port, "/"), (rendered, url.geturl())


def test_same_origin_next_is_kept(site, browser) -> None:  # type: ignore[no-untyped-def]
    url = urlsplit(_log_in_with_next(browser, site.url, "/account%3Ftab%3Dtokens"))
    assert (url.hostname, url.port, url.path, url.query) == ("127.0.0.1", site.port, "/account", "tab=tokens")


@pytest.mark.parametrize("payload", PAYLOADS)
def test_login_page_renders_only_a_same_origin_next(site, payload: str) -> None:  # type: ignore[no-untyped-def]
    import httpx

    html = httpx.get(f"{site.url}/login?next={payload}").text
    assert 'data-next="/"' in html and EVIL not in html, html[-1500:]
