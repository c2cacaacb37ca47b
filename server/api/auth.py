"""Browser accounts under ``/auth``: CSRF cookie, sign-up, login, logout, session, password change.

Login and sign-up carry the pre-session CSRF token (``GET /auth/csrf`` sets the ``sb_csrf`` cookie and
returns the value to echo in ``X-CSRF-Token``) and are rate-limited per client address and per
account name (429 + ``Retry-After``). Failed logins answer one generic message for unknown names and
wrong passwords alike.
"""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Request, Response
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server import accounts, passwords
from server.api.deps import RateLimits, app_settings, errors, get_app_settings, rate_limits
from server.models import User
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
from server.password_policy import normalise
from server.settings import Settings

router = APIRouter(prefix="/auth", tags=["auth"])


def user_out(user: User) -> AccountOut:
    return AccountOut(id=user.id, name=user.name, is_admin=user.is_admin, email=user.email,
                   is_approved=user.is_approved, is_disabled=user.is_disabled,
                   has_password=user.password_hash is not None, created_at=user.created_at)


def _busy(exc: passwords.HashingBusy) -> HTTPException:
    return HTTPException(503, headers={"Retry-After": str(exc.retry_after)}, detail=str(exc))


@router.get("/csrf", response_model=CsrfOut)
def csrf(request: Request, response: Response, settings: Settings = Depends(get_app_settings)) -> CsrfOut:
    """Set the pre-session CSRF cookie; send the returned value as ``X-CSRF-Token`` to login / sign-up."""
    return CsrfOut(csrf_token=new_csrf_cookie(response, settings, request))


@router.post("/signup", status_code=201, response_model=SignupOut, responses=errors(403, 409, 422, 429, 503))
async def signup(
    request: Request, body: SignupIn, settings: Settings = Depends(app_settings),
    session: Session = Depends(get_session), rl: RateLimits = Depends(rate_limits),
) -> SignupOut:
    """Create an account. Active at once, or waiting for approval (``signup_requires_approval``)."""
    check_presession_csrf(request)
    if not settings.signup_enabled:
        raise HTTPException(403, detail="sign-up is closed on this server; ask an administrator")
    # the address first: a request over its address's limit creates no per-name window
    rl.require(rl.limits.signup_ip, client_address(request))
    rl.require(rl.limits.signup_name, body.name.strip().lower())
    try:
        _, _, password = await run_in_threadpool(_release_after, accounts.check_sign_up, session, body.name,
                                                 body.email, body.password, settings)
        async with passwords.HashSlot(settings) as slot:
            hashed = await slot.hash(password)
        user = await run_in_threadpool(accounts.sign_up, session, body.name, body.email, body.password, settings, hashed)
    except accounts.AccountError as exc:
        await run_in_threadpool(session.rollback)
        raise HTTPException(409 if "taken" in str(exc) else 422, detail=str(exc)) from None
    except passwords.HashingBusy as exc:
        raise _busy(exc) from None
    await run_in_threadpool(session.commit)
    active = user.is_active
    msg = "account created; you can log in now" if active else "account created; an administrator must approve it before you can log in"
    return SignupOut(user=user_out(user), active=active, message=msg)


def _release_after(fn, session: Session, *args):
    """``fn(session, *args)``, then end the transaction: no pooled database connection is held while
    the request waits for the hashing pool (the leaderboard's requests need them)."""
    try:
        return fn(session, *args)
    finally:
        session.commit()


def _find_and_release(session: Session, name: str) -> User | None:
    return _release_after(accounts.find_user, session, name)


def _admit_guess(rl: RateLimits, name: str, ip: str) -> None:
    """Count one log-in attempt (429 when a limit is used up), cheapest and broadest first.

    Per address every attempt counts; per (name, address) each guess counts until a successful
    log-in clears it; per name across addresses only guesses from addresses that never logged
    into that account count, and such addresses are refused once the name's total is used up, so
    a stranger's guesses never lock the owner out of an address they have used."""
    rl.require(rl.limits.login_ip, ip)
    known = rl.limiter.count(rl.limits.known_address, name, ip) > 0
    rl.require(rl.limits.login_pair, name, ip)
    if not known:
        rl.require(rl.limits.login_account, name)


def _finish_login(request: Request, response: Response, session: Session, user: User, settings: Settings) -> SessionOut:
    old = find_session(session, request.cookies.get(SESSION_COOKIE))
    if old is not None:
        session.delete(old[0])
    row, secret = start_session(session, user, settings)
    session.commit()
    set_session_cookie(response, secret, settings, request)
    new_csrf_cookie(response, settings, request)  # rotate the pre-session token too
    return SessionOut(user=user_out(user), via="session", csrf_token=row.csrf_token)


@router.post("/login", response_model=SessionOut, responses=errors(401, 403, 429, 503))
async def login(
    request: Request, response: Response, body: LoginIn, settings: Settings = Depends(app_settings),
    session: Session = Depends(get_session), rl: RateLimits = Depends(rate_limits),
) -> SessionOut:
    """Check the password and start a new session (a new id every time: no fixation).

    The hash runs in the hashing pool (awaited; 503 + Retry-After when it is full, before any
    attempt is counted); the request thread pool only does the database work."""
    check_presession_csrf(request)
    ip, name = client_address(request), body.name.strip().lower()
    try:
        async with passwords.HashSlot(settings) as slot:
            _admit_guess(rl, name, ip)
            user = await run_in_threadpool(_find_and_release, session, body.name)
            ok = await accounts.check_login_async(user, body.password, settings, slot)
    except passwords.HashingBusy as exc:
        raise _busy(exc) from None
    if not ok or user is None:
        raise HTTPException(401, detail=accounts.INVALID_LOGIN)
    if user.is_disabled:
        raise HTTPException(403, detail="this account is disabled; contact an administrator")
    if not user.is_approved:
        raise HTTPException(403, detail="this account is waiting for an administrator's approval")
    rl.limiter.clear(rl.limits.login_pair, name, ip)
    rl.limiter.clear(rl.limits.known_address, name, ip)
    rl.limiter.hit(rl.limits.known_address, name, ip)  # this address may log in while strangers guess
    return await run_in_threadpool(_finish_login, request, response, session, user, settings)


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
    return SessionOut(user=user_out(auth.user), via=auth.via,
                      csrf_token=auth.web_session.csrf_token if auth.web_session is not None else None)


def _store_password(request: Request, response: Response, session: Session, auth: Auth, new_password: str,
                    hashed: str, revoke: bool, settings: Settings) -> PasswordChangeOut:
    user = auth.user
    accounts.set_password(session, user, new_password, settings, password_hash=hashed)
    revoked = revoke_tokens(session, user) if revoke else 0
    csrf_token = None
    if auth.via == "session":
        row, secret = start_session(session, user, settings)
        set_session_cookie(response, secret, settings, request)
        csrf_token = row.csrf_token
    session.commit()
    return PasswordChangeOut(user=user_out(user), via=auth.via, csrf_token=csrf_token,
                             tokens_revoked=revoked)


@router.post("/password", response_model=PasswordChangeOut, responses=errors(401, 403, 422, 429, 503))
async def change_password(
    request: Request, response: Response, body: PasswordChangeIn, auth: Auth | None = Depends(optional_auth),
    settings: Settings = Depends(app_settings), session: Session = Depends(get_session),
    rl: RateLimits = Depends(rate_limits),
) -> PasswordChangeOut:
    """Change my password: every session of mine ends; a browser gets a fresh one. With
    ``revoke_tokens`` every API token of mine is revoked too. Every request counts against the
    account's ``password_changes_per_account`` (wrong current passwords too); the new password
    must differ from the current one."""
    user = require_user(auth.user if auth is not None else None)
    assert auth is not None
    rl.require(rl.limits.password_change, str(user.id), what="password changes")
    try:
        new_password = accounts.check_password(body.new_password, settings, user.name)
    except accounts.AccountError as exc:
        raise HTTPException(422, detail=str(exc)) from None
    if new_password == normalise(body.current_password):
        raise HTTPException(422, detail="new_password: must differ from the current password")
    await run_in_threadpool(session.commit)  # hold no database connection while hashing
    try:
        async with passwords.HashSlot(settings) as slot:
            if not await accounts.check_login_async(user, body.current_password, settings, slot):
                raise HTTPException(403, detail="current password is wrong")
            hashed = await slot.hash(new_password)
    except passwords.HashingBusy as exc:
        raise _busy(exc) from None
    return await run_in_threadpool(_store_password, request, response, session, auth, new_password, hashed,
                                   body.revoke_tokens, settings)
