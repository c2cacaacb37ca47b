"""The 3-D view's data endpoints know a logged-in user by the session cookie (no pasted token),
and nobody by a stale or forged one."""

from __future__ import annotations

import pytest
from starlette.requests import Request

from web.lookup import ServerLookup, request_viewer


def _request(cookie: str | None = None, token: str | None = None) -> Request:
    headers = []
    if cookie is not None:
        headers.append((b"cookie", f"sb_session={cookie}".encode()))
    if token is not None:
        headers.append((b"authorization", f"Bearer {token}".encode()))
    return Request({"type": "http", "method": "GET", "path": "/", "headers": headers, "query_string": b""})


def test_session_cookie_identifies_the_viewer(database_url: str) -> None:
    from server.db import session_factory
    from server.models import User
    from server.security import start_session
    from server.settings import Settings

    settings = Settings(database_url=database_url, broker_url="memory://")
    maker = session_factory(settings)
    with maker() as s:
        user = User(name="carol")
        s.add(user)
        s.flush()
        _row, secret = start_session(s, user, settings)
        s.commit()
        uid = user.id
    lookup = ServerLookup(maker)
    viewer = request_viewer(_request(cookie=secret), lookup)
    assert viewer is not None and (viewer.user_id, viewer.name, viewer.is_admin) == (uid, "carol", False)
    assert request_viewer(_request(cookie="forged-" + secret), lookup) is None
    assert request_viewer(_request(), lookup) is None
    from fastapi import HTTPException

    with pytest.raises(HTTPException) as exc:  # a bad token is still a 401, even with a good cookie
        request_viewer(_request(cookie=secret, token="sb_nope"), lookup)
    assert exc.value.status_code == 401
