"""Credentials: API tokens (SHA-256 hex, shown once), browser sessions, CSRF, and the FastAPI auth
dependencies.

Clients send ``Authorization: Bearer <token>``; browsers send the ``sb_session`` cookie (HttpOnly,
SameSite=Lax, ``Secure`` when ``Settings.cookie_secure`` or the request came over https). A token is valid when it exists, is not
revoked, has not expired and its owner is active; ``last_used_at`` is refreshed at most once a
minute. A session is valid until ``expires_at`` (``Settings.session_lifetime_seconds`` after login)
and is deleted at logout, password change and when its owner is disabled.

CSRF: a cookie-authenticated request with a state-changing method must carry the session's CSRF
token in the ``X-CSRF-Token`` header (403 otherwise). Token-authenticated requests need none
(browsers never add an ``Authorization`` header on their own). Login and sign-up, which have no
session yet, use a double-submit token: the ``sb_csrf`` cookie must equal the header.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
from dataclasses import dataclass

from fastapi import Depends, HTTPException, Request, Response, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from server.models import ApiToken, User, WebSession, utcnow
from server.settings import Settings

TOKEN_PREFIX = "sb_"
PREFIX_CHARS = 10
LAST_USED_RESOLUTION = dt.timedelta(seconds=60)
SESSION_COOKIE = "sb_session"
CSRF_COOKIE = "sb_csrf"  # pre-session double-submit token (login, sign-up)
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

bearer_scheme = HTTPBearer(auto_error=False, description="API token (account page, or `suctionboard admin create-user/token`)")


def hash_token(token: str) -> str:
    """SHA-256 hex digest of a plaintext token (what the database stores)."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def generate_token() -> str:
    """A new random plaintext token, ``sb_`` + 43 url-safe characters."""
    return TOKEN_PREFIX + secrets.token_urlsafe(32)


def issue_token(session: Session, user: User, settings: Settings, name: str = "") -> str:
    """Create a token for ``user`` expiring after ``settings.token_expiry_days``; returns the plaintext."""
    return issue_token_row(session, user, settings, name)[1]


def purge_revoked_tokens(session: Session, settings: Settings) -> int:
    """Delete every user's tokens revoked more than ``revoked_token_retention_days`` ago (a row
    revoked without a date counts from its creation); flushed, not committed. How many."""
    cutoff = utcnow() - dt.timedelta(days=settings.revoked_token_retention_days)
    revoked_since = func.coalesce(ApiToken.revoked_at, ApiToken.created_at)
    result = session.execute(delete(ApiToken).where(ApiToken.revoked.is_(True), revoked_since < cutoff)
                             .execution_options(synchronize_session=False))
    return int(result.rowcount or 0)


def issue_token_row(session: Session, user: User, settings: Settings, name: str = "") -> tuple[ApiToken, str]:
    """Like ``issue_token`` but also returns the stored row (for its id and prefix)."""
    token = generate_token()
    now = utcnow()
    row = ApiToken(
        user_id=user.id, token_hash=hash_token(token), prefix=token[:PREFIX_CHARS], created_at=now,
        expires_at=now + dt.timedelta(days=settings.token_expiry_days), name=name,
    )
    session.add(row)
    session.flush()
    return row, token


def authenticate(session: Session, token: str) -> User | None:
    """The active user owning a valid ``token``, else None (unknown, revoked, expired, owner disabled)."""
    row = session.scalar(select(ApiToken).where(ApiToken.token_hash == hash_token(token)))
    if row is None or row.revoked:
        return None
    now = utcnow()
    if row.expires_at is not None and row.expires_at <= now:
        return None
    user = session.get(User, row.user_id)
    if user is None or not user.is_active:
        return None
    if row.last_used_at is None or now - row.last_used_at > LAST_USED_RESOLUTION:
        row.last_used_at = now
        session.commit()
    return user


def client_address(request: Request) -> str:
    """THE client address for per-address limits (log-in, sign-up, the 3-D view). It is the peer of
    the connection, or, when ``Settings.trusted_proxies`` is set and the peer is one of them, the
    address the proxy forwarded (``suctionboard serve`` runs uvicorn with ``proxy_headers`` and
    ``forwarded_allow_ips``, which rewrites the request's client before the app sees it). Forwarded
    headers from anyone else are ignored."""
    return request.client.host if request.client else "unknown"


def cookie_secure(request: Request, settings: Settings) -> bool:
    """Whether cookies get the ``Secure`` flag: always with ``Settings.cookie_secure``, and whenever
    the request came over https (directly, or as a trusted proxy's ``X-Forwarded-Proto`` says)."""
    return bool(settings.cookie_secure) or request.url.scheme == "https"


# ----------------------------------------------------------------------------- sessions
def start_session(session: Session, user: User, settings: Settings) -> tuple[WebSession, str]:
    """A new session for ``user`` (always a fresh random id: no fixation); returns (row, cookie value)."""
    secret = secrets.token_urlsafe(32)
    now = utcnow()
    row = WebSession(id=hash_token(secret), user_id=user.id, csrf_token=secrets.token_urlsafe(32),
                     created_at=now, expires_at=now + dt.timedelta(seconds=settings.session_lifetime_seconds),
                     last_seen_at=now)
    session.add(row)
    session.flush()
    return row, secret


def find_session(session: Session, cookie_value: str | None) -> tuple[WebSession, User] | None:
    """The live session of a cookie value and its active user, else None (expired rows are deleted)."""
    if not cookie_value:
        return None
    row = session.get(WebSession, hash_token(cookie_value))
    if row is None:
        return None
    now = utcnow()
    user = session.get(User, row.user_id)
    if row.expires_at <= now or user is None or not user.is_active:
        session.delete(row)
        session.commit()
        return None
    if row.last_seen_at is None or now - row.last_seen_at > LAST_USED_RESOLUTION:
        row.last_seen_at = now
        session.commit()
    return row, user


def end_sessions(session: Session, user: User, keep: WebSession | None = None) -> int:
    """Delete every session of ``user`` (but ``keep``); returns how many went."""
    rows = session.scalars(select(WebSession).where(WebSession.user_id == user.id)).all()
    n = 0
    for row in rows:
        if keep is None or row.id != keep.id:
            session.delete(row)
            n += 1
    session.flush()
    return n


def revoke_tokens(session: Session, user: User) -> int:
    """Revoke every live API token of ``user``; returns how many (flushed, not committed)."""
    rows = session.scalars(select(ApiToken).where(ApiToken.user_id == user.id, ApiToken.revoked.is_(False))).all()
    for row in rows:
        row.revoked = True
    session.flush()
    return len(rows)


def set_session_cookie(response: Response, value: str, settings: Settings, request: Request | None = None) -> None:
    secure = cookie_secure(request, settings) if request is not None else settings.cookie_secure
    response.set_cookie(SESSION_COOKIE, value, max_age=settings.session_lifetime_seconds, path="/",
                        httponly=True, samesite="lax", secure=secure)


def clear_session_cookie(response: Response, settings: Settings, request: Request | None = None) -> None:
    secure = cookie_secure(request, settings) if request is not None else settings.cookie_secure
    response.delete_cookie(SESSION_COOKIE, path="/", httponly=True, samesite="lax", secure=secure)


def new_csrf_cookie(response: Response, settings: Settings, request: Request | None = None) -> str:
    """Set a fresh pre-session CSRF cookie; returns its value (to be echoed in ``X-CSRF-Token``)."""
    value = secrets.token_urlsafe(32)
    secure = cookie_secure(request, settings) if request is not None else settings.cookie_secure
    response.set_cookie(CSRF_COOKIE, value, max_age=settings.session_lifetime_seconds, path="/",
                        httponly=True, samesite="lax", secure=secure)
    return value


def same_token(a: str | None, b: str | None) -> bool:
    """Constant-time comparison; False when either is empty."""
    return bool(a) and bool(b) and hmac.compare_digest(str(a).encode(), str(b).encode())


def check_presession_csrf(request: Request) -> None:
    """403 unless the ``X-CSRF-Token`` header equals the ``sb_csrf`` cookie (login / sign-up)."""
    if not same_token(request.headers.get(CSRF_HEADER), request.cookies.get(CSRF_COOKIE)):
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail=(
            "CSRF token missing or invalid: GET /api/v1/auth/csrf and send its token in X-CSRF-Token"))


@dataclass
class Auth:
    """How the request is authenticated: ``via`` is ``"token"`` or ``"session"``."""

    user: User
    via: str
    web_session: WebSession | None = None


def _unauthorized(message: str) -> HTTPException:
    return HTTPException(status.HTTP_401_UNAUTHORIZED, detail=message, headers={"WWW-Authenticate": "Bearer"})


def get_session(request: Request):
    """FastAPI dependency: one SQLAlchemy session per request (closed afterwards)."""
    session: Session = request.app.state.sessionmaker()
    try:
        yield session
    finally:
        session.close()


def optional_auth(
    request: Request,
    credentials: HTTPAuthorizationCredentials | None = Depends(bearer_scheme),
    session: Session = Depends(get_session),
) -> Auth | None:
    """Token first, else the session cookie; None when anonymous. A bad token is a 401; a
    cookie-authenticated state-changing request without the session's CSRF token is a 403."""
    if credentials is not None:
        user = authenticate(session, credentials.credentials)
        if user is None:
            raise _unauthorized("invalid, expired or revoked API token (or the account is disabled)")
        return Auth(user, "token")
    found = find_session(session, request.cookies.get(SESSION_COOKIE))
    if found is None:
        return None
    row, user = found
    if request.method.upper() not in SAFE_METHODS and not same_token(request.headers.get(CSRF_HEADER), row.csrf_token):
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail=(
            f"CSRF token missing or invalid: cookie-authenticated requests must send {CSRF_HEADER}"))
    return Auth(user, "session", row)


def optional_user(auth: Auth | None = Depends(optional_auth)) -> User | None:
    """The authenticated user (token or session), or None when anonymous."""
    return None if auth is None else auth.user


def require_user(user: User | None = Depends(optional_user)) -> User:
    """The authenticated user; 401 when anonymous."""
    if user is None:
        raise _unauthorized("authentication required: log in, or send 'Authorization: Bearer <token>'")
    return user


def require_admin(user: User = Depends(require_user)) -> User:
    """The authenticated admin; 403 for other users."""
    if not user.is_admin:
        raise HTTPException(status.HTTP_403_FORBIDDEN, detail="administrator privileges required")
    return user
