"""API tokens (stored as SHA-256 hex, shown once) and the FastAPI auth dependencies.

Clients send ``Authorization: Bearer <token>``. A token is valid when it exists, is not revoked
and has not expired; ``last_used_at`` is refreshed at most once a minute.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import secrets

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import ApiToken, User, utcnow
from server.settings import Settings

TOKEN_PREFIX = "sb_"
PREFIX_CHARS = 10
LAST_USED_RESOLUTION = dt.timedelta(seconds=60)

bearer_scheme = HTTPBearer(auto_error=False, description="API token from `suctionboard admin create-user/token`")


def hash_token(token: str) -> str:
    """SHA-256 hex digest of a plaintext token (what the database stores)."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def generate_token() -> str:
    """A new random plaintext token, ``sb_`` + 43 url-safe characters."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def issue_token(session: Session, user: User, settings: Settings) -> str:
    """Create a token for ``user`` expiring after ``settings.token_expiry_days``; returns the plaintext."""
    token = generate_token()
    now = utcnow()
    session.add(ApiToken(
        user_id=user.id, token_hash=hash_token(token), prefix=token[:PREFIX_CHARS], created_at=now,
        expires_at=now + dt.timedelta(days=settings.token_expiry_days),
    ))
    session.flush()
    return token


def authenticate(session: Session, token: str) -> User | None:
    """The user owning a valid ``token``, else None (unknown, revoked or expired)."""
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == hash_token(token)))
    if row is None or row.revoked:
        return None
    now = utcnow()
    if row.expires_at is not None and row.expires_at <= now:
        return None
    if row.last_used_at is None or now - row.last_used_at > LAST_USED_RESOLUTION:
        row.last_used_at = now
        session.commit()
    return session.get(User, row.user_id)


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail=message, headers={"WWW-Authenticate": "Bearer"})


def get_session(request: Request):  # type: ignore[no-untyped-def]
    """FastAPI dependency: one SQLAlchemy session per request (closed afterwards)."""
    session: Session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()


def optional_user(
    credentials: HTTPAuthorizationCredentials | None = Depends(bearer_scheme),
    session: Session = Depends(get_session),
) -> User | None:
    """The authenticated user, or None when no token was sent. A bad token is still a 401."""
    if credentials is None:
        return None
    user = authenticate(session, credentials.credentials)
    if user is None:
        raise _unauthorized("invalid, expired or revoked API token")
    return user


def require_user(user: User | None = Depends(optional_user)) -> User:
    """The authenticated user; 401 when anonymous."""
    if user is None:
        raise _unauthorized("authentication required: send 'Authorization: Bearer <token>'")
    return user


def require_admin(user: User = Depends(require_user)) -> User:
    """The authenticated admin; 403 for other users."""
    if not user.is_admin:
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="administrator privileges required")
    return user
