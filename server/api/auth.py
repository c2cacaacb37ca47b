"""Browser accounts under ``/auth``: CSRF cookie, sign-up, login, logout, session, password change.

Login and sign-up carry the pre-session CSRF token (``GET /auth/csrf`` sets the ``sb_csrf`` cookie and
returns the value to echo in ``X-CSRF-Token``) and are rate-limited per client address and per
account name (429 + ``Retry-After``). Failed logins answer one generic message for unknown names and
wrong passwords alike.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from sqlalchemy.orm import Session

from server import accounts
from server.api.deps import errors, get_app_settings
from server.models import User
from server.ratelimit import RateLimiter
from server.schemas import CsrfOut, LoginIn, PasswordChangeIn, PasswordChangeOut, SessionOut, SignupIn, SignupOut, AccountOut
from server.security import (
    SESSION_COOKIE,
    Auth,
    check_presession_csrf,
    clear_session_cookie,
    client_address,
    find_session,
    new_csrf_cookie,
    optional_auth,
    require_user,
    revoke_tokens,
    set_session_cookie,
    start_session,
)
from server.security import get_session
from server.settings import Settings

router = APIRouter(prefix="/auth", tags=["auth"])


def user_out(user: User) -> AccountOut:
    return AccountOut(id=user.id, name=user.name, is_admin=user.is_admin, email=user.email,
                   is_approved=user.is_approved, is_disabled=user.is_disabled,
                   has_password=user.password_hash is not None, created_at=user.created_at)


def get_rate_limiter(request: Request) -> RateLimiter:
    """The app's limiter (one per process, created on first use)."""
    limiter = getattr(request.app.state, "rate_limiter", None)
    if limiter is None:
        limiter = request.app.state.rate_limiter = RateLimiter()
    return limiter


def client_ip(request: Request) -> str:
    """The client address of the limits: :func:`server.security.client_address` (trusted proxies)."""
    return client_address(request)


def _too_many(limiter: RateLimiter, keys: list[tuple[str, int]], window: int) -> None:
    wait = max((limiter.retry_after(k, limit, window) for k, limit in keys), default=0)
    if wait:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, headers={"Retry-After": str(wait)},
                            detail=f"too many attempts; try again in {wait} s")


@router.get("/csrf", response_model=CsrfOut)
def csrf(request: Request, response: Response, settings: Settings = Depends(get_app_settings)) -> CsrfOut:
    """Set the pre-session CSRF cookie; send the returned value as ``X-CSRF-Token`` to login / sign-up."""
    return CsrfOut(csrf_token=new_csrf_cookie(response, settings, request))


@router.post("/signup", status_code=201, response_model=SignupOut, responses=errors(403, 409, 422, 429))
def signup(
    request: Request, body: SignupIn, settings: Settings = Depends(get_app_settings),
    session: Session = Depends(get_session), limiter: RateLimiter = Depends(get_rate_limiter),
) -> SignupOut:
    """Create an account. Active at once, or waiting for approval (``signup_requires_approval``)."""
    check_presession_csrf(request)
    if not settings.signup_enabled:
        raise HTTPException(403, detail="sign-up is closed on this server; ask an administrator")
    keys = [(f"signup-ip:{client_ip(request)}", settings.signup_attempts_per_ip),
            (f"signup-name:{body.name.strip().lower()}", settings.signup_attempts_per_ip)]
    _too_many(limiter, keys, settings.rate_limit_window_seconds)
    for key, _ in keys:
        limiter.record(key)
    try:
        user = accounts.sign_up(session, body.name, body.email, body.password, settings)
    except accounts.AccountError as exc:
        session.rollback()
        raise HTTPException(409 if "taken" in str(exc) else 422, detail=str(exc)) from None
    session.commit()
    active = user.is_active
    msg = "account created; you can log in now" if active else "account created; an administrator must approve it before you can log in"
    return SignupOut(user=user_out(user), active=active, message=msg)


@router.post("/login", response_model=SessionOut, responses=errors(401, 403, 429))
def login(
    request: Request, response: Response, body: LoginIn, settings: Settings = Depends(get_app_settings),
    session: Session = Depends(get_session), limiter: RateLimiter = Depends(get_rate_limiter),
) -> SessionOut:
    """Check the password and start a new session (a new id every time: no fixation)."""
    check_presession_csrf(request)
    ip_key = f"login-ip:{client_ip(request)}"
    name_key = f"login-name:{body.name.strip().lower()}"
    window = settings.rate_limit_window_seconds
    _too_many(limiter, [(ip_key, settings.login_attempts_per_ip), (name_key, settings.login_attempts_per_account)], window)
    limiter.record(ip_key)
    user = accounts.check_login(session, body.name, body.password, settings)
    if user is None:
        limiter.record(name_key)
        raise HTTPException(401, detail=accounts.INVALID_LOGIN)
    if user.is_disabled:
        raise HTTPException(403, detail="this account is disabled; contact an administrator")
    if not user.is_approved:
        raise HTTPException(403, detail="this account is waiting for an administrator's approval")
    limiter.reset(name_key)
    old = find_session(session, request.cookies.get(SESSION_COOKIE))
    if old is not None:
        session.delete(old[0])
    row, secret = start_session(session, user, settings)
    session.commit()
    set_session_cookie(response, secret, settings, request)
    new_csrf_cookie(response, settings, request)  # rotate the pre-session token too
    return SessionOut(user=user_out(user), via="session", csrf_token=row.csrf_token)


@router.post("/logout", status_code=204, responses=errors(403))
def logout(
    request: Request, auth: Auth | None = Depends(optional_auth), settings: Settings = Depends(get_app_settings),
    session: Session = Depends(get_session),
) -> Response:
    """End this browser's session and drop the cookie. A cookie-only request needs the session's CSRF
    token; one that also carries a valid Bearer token (which no cross-site page can add) ends the
    cookie's session as well."""
    row = auth.web_session if auth is not None else None
    if row is None and auth is not None and auth.via == "token":
        found = find_session(session, request.cookies.get(SESSION_COOKIE))
        row = found[0] if found is not None else None
    if row is not None:
        session.delete(row)
        session.commit()
    response = Response(status_code=204)
    clear_session_cookie(response, settings, request)
    return response


@router.get("/session", response_model=SessionOut)
def current_session(auth: Auth | None = Depends(optional_auth)) -> SessionOut:
    """Who is logged in (``user`` null when anonymous) and the session's CSRF token."""
    if auth is None:
        return SessionOut(user=None)
    return SessionOut(user=user_out(auth.user), via=auth.via,  # type: ignore[arg-type]
                      csrf_token=auth.web_session.csrf_token if auth.web_session is not None else None)


@router.post("/password", response_model=PasswordChangeOut, responses=errors(401, 403, 422))
def change_password(
    request: Request, response: Response, body: PasswordChangeIn, auth: Auth | None = Depends(optional_auth),
    settings: Settings = Depends(get_app_settings), session: Session = Depends(get_session),
    limiter: RateLimiter = Depends(get_rate_limiter),
) -> PasswordChangeOut:
    """Change my password: every session of mine ends; a browser gets a fresh one. With
    ``revoke_tokens`` every API token of mine is revoked too. Wrong current passwords count against
    the account's login limit."""
    user = require_user(auth.user if auth is not None else None)
    name_key = f"login-name:{user.name.lower()}"
    _too_many(limiter, [(name_key, settings.login_attempts_per_account)], settings.rate_limit_window_seconds)
    if accounts.check_login(session, user.name, body.current_password, settings) is None:
        limiter.record(name_key)
        raise HTTPException(403, detail="current password is wrong")
    try:
        accounts.set_password(session, user, body.new_password, settings)
    except accounts.AccountError as exc:
        session.rollback()
        raise HTTPException(422, detail=str(exc)) from None
    revoked = revoke_tokens(session, user) if body.revoke_tokens else 0
    csrf_token = None
    if auth is not None and auth.via == "session":
        row, secret = start_session(session, user, settings)
        set_session_cookie(response, secret, settings, request)
        csrf_token = row.csrf_token
    session.commit()
    return PasswordChangeOut(user=user_out(user), via=auth.via if auth else None, csrf_token=csrf_token,  # type: ignore[arg-type]
                             tokens_revoked=revoked)
