"""How the web layer finds benchmarks, submissions and the requesting user.

``WebLookup`` is the small interface the routes depend on; ``ServerLookup`` implements it over the
server's database and rules (``server.security.authenticate``, ``server.access.can_view``), imported
lazily so the pages still render without them. Tests replace it through FastAPI's
``app.dependency_overrides[get_lookup]``.
"""

from __future__ import annotations

from typing import Any, Protocol

from fastapi import HTTPException, Request

from web.access import BenchmarkInfo, SubmissionInfo, Viewer


MAX_ID = 2**31 - 1


class InvalidToken(Exception):
    """A token was sent but is unknown, revoked or expired."""


class WebLookup(Protocol):
    def benchmark(self, name: str) -> BenchmarkInfo | None: ...

    def viewer(self, token: str | None) -> Viewer | None:
        """The token's user; ``None`` without a token; raises ``InvalidToken`` for a bad one."""
        ...

    def visible_submission(self, submission_id: int, viewer: Viewer | None) -> SubmissionInfo | None:
        """The submission if it exists and ``viewer`` may see it, else ``None``."""
        ...


def bearer_token(request: Request) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, if any."""
    header = request.headers.get("authorization", "")
    scheme, _, value = header.partition(" ")
    if scheme.lower() == "bearer" and value.strip():
        return value.strip()
    return None


def request_viewer(request: Request, lookup: WebLookup) -> Viewer | None:
    """The requesting user: the bearer token (401 for a bad one, like the API), else the login
    session's cookie (these GET endpoints change nothing, so no CSRF token is needed)."""
    token = bearer_token(request)
    if token is None:
        from server.security import SESSION_COOKIE

        cookie = request.cookies.get(SESSION_COOKIE)
        by_session = getattr(lookup, "session_viewer", None)
        return by_session(cookie) if cookie and by_session is not None else None
    try:
        return lookup.viewer(token)
    except InvalidToken:
        raise HTTPException(401, "invalid, expired or revoked API token", headers={"WWW-Authenticate": "Bearer"}) from None


class ServerLookup:
    """``WebLookup`` over the server's SQL models (read-only but for token ``last_used_at``)."""

    def __init__(self, sessionmaker: Any) -> None:
        self.sessionmaker = sessionmaker

    def benchmark(self, name: str) -> BenchmarkInfo | None:
        from sqlalchemy import select

        from server.access import train_scenes_of
        from server.models import Benchmark

        with self.sessionmaker() as s:
            b = s.scalar(select(Benchmark).where(Benchmark.name == name))
            if b is None:
                return None
            return BenchmarkInfo(
                name=b.name,
                root=str(b.root),
                detail_level=str(b.detail_level),
                cameras=tuple(b.cameras or ()),
                test_splits={k: [int(x) for x in v] for k, v in dict(b.splits or {}).items() if k != "train"},
                train_scenes=train_scenes_of(b.manifest),
            )

    def viewer(self, token: str | None) -> Viewer | None:
        if not token:
            return None
        from server.security import authenticate

        with self.sessionmaker() as s:
            user = authenticate(s, token)
            if user is None:
                raise InvalidToken()
            return Viewer(user_id=user.id, name=user.name, is_admin=bool(user.is_admin))

    def session_viewer(self, cookie: str) -> Viewer | None:
        """The user of a live login session (None for an unknown or expired one)."""
        from server.security import find_session

        with self.sessionmaker() as s:
            found = find_session(s, cookie)
            if found is None:
                return None
            user = found[1]
            return Viewer(user_id=user.id, name=user.name, is_admin=bool(user.is_admin))

    def visible_submission(self, submission_id: int, viewer: Viewer | None) -> SubmissionInfo | None:
        from server.access import can_view

        if not 1 <= submission_id <= MAX_ID:  # out of the database's integer range: no such submission
            return None
        from server.models import Submission, User

        with self.sessionmaker() as s:
            sub = s.get(Submission, submission_id)
            user = s.get(User, viewer.user_id) if viewer is not None else None
            if sub is None or not can_view(sub, user):
                return None
            return SubmissionInfo(
                id=sub.id,
                owner_id=sub.owner_id,
                benchmark=sub.benchmark.name,
                camera=sub.camera,
                archive_path=sub.archive_path,
                is_public=bool(sub.is_public),
                hidden=bool(sub.hidden),
                status=str(sub.status),
                run=int(sub.run),
            )


def get_lookup(request: Request) -> WebLookup:
    """FastAPI dependency: the lookup over the app's database (``app.state.sessionmaker``)."""
    maker = getattr(request.app.state, "sessionmaker", None)
    if maker is None:
        from server.db import session_factory

        maker = session_factory(getattr(request.app.state, "settings", None))
    return ServerLookup(maker)
