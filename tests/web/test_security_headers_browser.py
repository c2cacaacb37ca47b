"""Security headers on every page and API response, and the pages working under the CSP in real
Chromium (issue 24, row 8): no CSP violation and no script error on any page of ``web/``
(anonymous and as an admin), ``/admin`` refused inside a frame of another origin, and the Swagger
page at ``/docs`` running under its own policy (its CDN files answered by stand-ins in the
browser: the policy is what is tested, not Swagger)."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from tests.web.conftest import LAPTOP, ServerThread, wait_until
from tests.web.test_accounts_browser import ADMIN_PASSWORD, _login, _site

pytestmark = [pytest.mark.browser]
EXPECTED = {"x-content-type-options": "nosniff", "x-frame-options": "DENY", "referrer-policy": "same-origin"}
PAGES = ["/", "/leaderboard/tiny", "/submit", "/my-submissions", "/login", "/signup", "/view3d", "/submissions/1",
         "/account", "/admin"]
API_PATHS = ["/api/v1/health", "/api/v1/benchmarks", "/api/v1/leaderboards/tiny", "/api/v1/me", "/api/v1/auth/session",
             "/api/v1/submissions/999", "/openapi.json", "/static/js/common.js", "/static/css/site.css", "/no-such-page"]
#: records CSP violations before any page script runs
WATCH = """window.__csp = [];
document.addEventListener("securitypolicyviolation",
  (e) => window.__csp.push(`${e.violatedDirective} ${e.blockedURI} ${e.sourceFile}:${e.lineNumber}`));"""


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory, tiny_dataset: Path):  # type: ignore[no-untyped-def]
    from server import db
    from server.main import create_app

    settings, _ = _site(tmp_path_factory.mktemp("headers"), tiny_dataset, broker_url="memory://",
                        login_attempts_per_ip=1000)
    app = create_app(settings)
    app.state.enqueuer = lambda sid, run: None
    with ServerThread(app) as server:
        yield server
    db.dispose_engines()


def _strict(csp: str) -> dict[str, str]:
    directives = {d.split()[0]: d for d in (p.strip() for p in csp.split(";")) if d}
    return directives


@pytest.mark.parametrize("path", PAGES + API_PATHS)
def test_every_response_carries_the_security_headers(site, path: str) -> None:  # type: ignore[no-untyped-def]
    r = httpx.get(site.url + path)
    for name, value in EXPECTED.items():
        assert r.headers.get(name) == value, (path, r.status_code, name, r.headers.get(name))
    d = _strict(r.headers["content-security-policy"])
    assert d["frame-ancestors"] == "frame-ancestors 'none'" and d["object-src"] == "object-src 'none'"
    assert d["script-src"] == "script-src 'self'" and "unsafe-inline" not in r.headers["content-security-policy"]


def test_docs_has_its_own_policy_without_unsafe_inline(site) -> None:  # type: ignore[no-untyped-def]
    r = httpx.get(site.url + "/docs")
    csp = r.headers["content-security-policy"]
    assert r.status_code == 200 and "'sha256-" in _strict(csp)["script-src"] and "unsafe-inline" not in csp
    assert _strict(csp)["frame-ancestors"] == "frame-ancestors 'none'" and r.headers["x-frame-options"] == "DENY"


def _visit(page, url: str) -> list[str]:  # type: ignore[no-untyped-def]
    page.goto(url)
    page.wait_for_load_state("networkidle")
    return page.evaluate("window.__csp")


def test_every_page_works_under_the_policy(site, browser) -> None:  # type: ignore[no-untyped-def]
    ctx = browser.new_context(viewport=LAPTOP)
    ctx.add_init_script(WATCH)
    errors: list[str] = []
    console: list[str] = []
    try:
        page = ctx.new_page()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.on("console", lambda m: console.append(m.text) if "Content Security Policy" in m.text else None)
        violations = {p: _visit(page, site.url + p) for p in PAGES}
        _login(page, site.url, "root", ADMIN_PASSWORD)
        violations.update({f"{p} (admin)": _visit(page, site.url + p) for p in PAGES})
    finally:
        ctx.close()
    assert {p: v for p, v in violations.items() if v} == {} and console == [], (violations, console)
    assert errors == []


class _Framer:
    """Another origin on loopback (another port) serving one page that frames ``target``."""

    def __init__(self, target: str) -> None:
        import threading
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        body = f'<iframe id="f" src="{target}" width="800" height="600"></iframe>'.encode()

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args) -> None:  # type: ignore[no-untyped-def]
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


def test_admin_cannot_be_framed_by_another_origin(site, browser) -> None:  # type: ignore[no-untyped-def]
    ctx = browser.new_context(viewport=LAPTOP)
    framer = _Framer(f"{site.url}/admin")
    try:
        page = ctx.new_page()
        _login(page, site.url, "root", ADMIN_PASSWORD)
        page.goto(framer.url)
        page.wait_for_timeout(1500)
        child = next(f for f in page.frames if f is not page.main_frame)
        shown = child.url.startswith(site.url) and child.query_selector("#nav-admin") is not None
        assert not shown, child.url
    finally:
        framer.close()
        ctx.close()


def test_docs_page_runs_under_its_policy(site, browser) -> None:  # type: ignore[no-untyped-def]
    from server.headers import SWAGGER_CDN

    ctx = browser.new_context(viewport=LAPTOP)
    ctx.add_init_script(WATCH)
    stand_in = ("window.SwaggerUIBundle = Object.assign((cfg) => { document.querySelector(cfg.dom_id).textContent = "
                "'swagger started: ' + cfg.url; return {}; }, {presets: {apis: {}}, SwaggerUIStandalonePreset: {}});")

    def cdn(route):  # type: ignore[no-untyped-def]
        css = route.request.url.endswith(".css")
        route.fulfill(status=200, content_type="text/css" if css else "application/javascript",
                      body="#swagger-ui{}" if css else stand_in)

    ctx.route(lambda url: url.startswith(SWAGGER_CDN), cdn)
    ctx.route(lambda url: urlsplit(url).hostname == "fastapi.tiangolo.com", lambda route: route.fulfill(status=204))
    try:
        page = ctx.new_page()
        page.goto(site.url + "/docs")
        wait_until(page, "document.querySelector('#swagger-ui').textContent.includes('swagger started')")
        assert page.evaluate("window.__csp") == []
    finally:
        ctx.close()


def test_script_set_styles_survive_the_policy(site, browser) -> None:  # type: ignore[no-untyped-def]
    """The 3-D view's colour swatches are styled from script (``SB.el(..., {style})``): through the
    CSSOM, which the policy allows, not a style attribute, which it refuses."""
    ctx = browser.new_context(viewport=LAPTOP)
    ctx.add_init_script(WATCH)
    try:
        page = ctx.new_page()
        page.goto(site.url + "/view3d")
        colour = page.evaluate("""() => { const n = SB.el("span", { class: "sw", style: "background:rgb(1, 2, 3)" });
            document.body.append(n); return getComputedStyle(n).backgroundColor; }""")
        page.wait_for_timeout(200)  # violation events are dispatched asynchronously
        assert colour == "rgb(1, 2, 3)" and page.evaluate("window.__csp") == [], colour
    finally:
        ctx.close()
