"""Security headers on every response (pages, API, static files, errors) and the /docs page.

- ``Content-Security-Policy`` (:data:`CSP`): scripts, styles, images, fonts and connections from this
  origin only, no inline script or style attribute, no plugins, no ``<base>``, forms post here, and
  no framing (``frame-ancestors 'none'``). The pages in ``web/`` keep every script in
  ``static/js`` and every style in ``static/css`` (the one ``<script>`` in the templates is a JSON
  data block, which CSP does not execute).
- ``X-Frame-Options: DENY`` for browsers without ``frame-ancestors``;
  ``X-Content-Type-Options: nosniff``; ``Referrer-Policy: same-origin`` (no URL leaves the site in
  a ``Referer``).

A response that already carries a ``Content-Security-Policy`` keeps it: the Swagger page at
``/docs`` (:func:`swagger_page`) loads Swagger UI from its CDN and starts it with one inline script,
allowed by its hash, not by ``'unsafe-inline'``. A pure ASGI middleware, so streamed uploads and
downloads pass through untouched.
"""

from __future__ import annotations

import base64
import hashlib
import re
from typing import Any

from starlette.responses import HTMLResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; font-src 'self'; "
       "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'")
HEADERS: dict[str, str] = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "same-origin",
}
#: where FastAPI's Swagger page loads its script, style and icon from
SWAGGER_CDN = "https://cdn.jsdelivr.net"
SWAGGER_ICON = "https://fastapi.tiangolo.com"
_INLINE_SCRIPT = re.compile(r"<script>(.*?)</script>", re.DOTALL)


class SecurityHeaders:
    """ASGI middleware adding :data:`HEADERS` to every HTTP response (an existing CSP is kept)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._raw = [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in HEADERS.items()]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                headers.extend((k, v) for k, v in self._raw if k not in present)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


def script_hash(source: str) -> str:
    """The CSP source expression allowing exactly this inline script (``'sha256-...'``)."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(source.encode("utf-8")).digest()).decode() + "'"


def swagger_page(openapi_url: str, title: str, **options: Any) -> HTMLResponse:
    """FastAPI's Swagger UI page with a CSP of its own: Swagger's files from its CDN, its inline
    start-up script by hash, API calls to this origin, no framing."""
    from fastapi.openapi.docs import get_swagger_ui_html

    page = get_swagger_ui_html(openapi_url=openapi_url, title=title, **options)
    body = bytes(page.body).decode("utf-8")
    hashes = " ".join(script_hash(s) for s in _INLINE_SCRIPT.findall(body))
    csp = (f"default-src 'self'; script-src 'self' {SWAGGER_CDN} {hashes}; style-src 'self' {SWAGGER_CDN}; "
           f"img-src 'self' data: {SWAGGER_ICON}; connect-src 'self'; object-src 'none'; base-uri 'none'; "
           "form-action 'self'; frame-ancestors 'none'")
    return HTMLResponse(body, headers={"Content-Security-Policy": csp})
