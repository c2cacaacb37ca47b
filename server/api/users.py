"""``GET /me`` (who is calling) and the caller's own named API tokens under ``/me/tokens``."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Response
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server import access
from server.api.deps import RateLimits, errors, get_app_settings, get_rate_limits
from server.models import ApiToken, User
from server.schemas import TokenCreated, TokenCreateIn, TokenOut, UserOut
from server.security import Auth, get_session, issue_token_row, optional_auth, purge_revoked_tokens, require_user
from server.settings import Settings

router = APIRouter(tags=["users"])
MAX_TOKENS = 50  # live (not revoked) tokens per user


def token_out(row: ApiToken) -> TokenOut:
    return TokenOut(id=row.id, name=row.name, prefix=row.prefix, created_at=row.created_at,
                    expires_at=row.expires_at, last_used_at=row.last_used_at, revoked=row.revoked)


@router.get("/me", response_model=UserOut, responses=errors(401))
def me(user: User = Depends(require_user)) -> UserOut:
    """Who the token (or session) belongs to; account details are at ``GET /auth/session``."""
    return UserOut(id=user.id, name=user.name, is_admin=user.is_admin)


@router.get("/me/tokens", response_model=list[TokenOut], responses=errors(401))
def list_tokens(
    response: Response, limit: int = Query(100, ge=1, le=500), offset: int = Query(0, ge=0, le=1_000_000),
    user: User = Depends(require_user), session: Session = Depends(get_session),
) -> list[TokenOut]:
    """My tokens, newest first: name, prefix, creation, expiry, last use, revoked (never the secret).
    Paginated by ``limit``/``offset``; the ``X-Total-Count`` header has the number of all of them."""
    mine = ApiToken.user_id == user.id
    response.headers["X-Total-Count"] = str(session.scalar(select(func.count(ApiToken.id)).where(mine)) or 0)
    rows = session.scalars(select(ApiToken).where(mine).order_by(ApiToken.id.desc()).limit(limit).offset(offset)).all()
    return [token_out(r) for r in rows]


@router.post("/me/tokens", status_code=201, response_model=TokenCreated, responses=errors(401, 403, 409, 422, 429))
def create_token(
    body: TokenCreateIn, auth: Auth | None = Depends(optional_auth), settings: Settings = Depends(get_app_settings),
    session: Session = Depends(get_session), rl: RateLimits = Depends(get_rate_limits),
) -> TokenCreated:
    """A new named token; the secret is in this answer only. Only a logged-in browser session can
    create one (403 with a token): a leaked token must not be able to mint itself successors that
    outlive its revocation. Administrators mint tokens outside HTTP with ``suctionboard admin token``.
    At most ``token_creations_per_user`` per ``rate_limit_window_seconds``; creating one also
    deletes revoked tokens past their retention."""
    user = require_user(auth.user if auth is not None else None)
    if auth is not None and auth.via != "session":
        raise HTTPException(403, detail="API tokens are created from a logged-in browser session (the account page), "
                                        "not with another token")
    rl.require(rl.limits.token_create, str(user.id), what="token creations")
    purge_revoked_tokens(session, settings)
    live = session.scalars(select(ApiToken).where(ApiToken.user_id == user.id, ApiToken.revoked.is_(False))).all()
    if len(live) >= MAX_TOKENS:
        raise HTTPException(409, detail=f"at most {MAX_TOKENS} live tokens; revoke one first")
    row, secret = issue_token_row(session, user, settings, body.name.strip())
    session.commit()
    return TokenCreated(**token_out(row).model_dump(), token=secret)


@router.delete("/me/tokens/{token_id}", status_code=204, responses=errors(401, 403, 404))
def revoke_token(
    token_id: int = PathParam(ge=1, le=2**31 - 1), user: User = Depends(require_user),
    session: Session = Depends(get_session),
) -> Response:
    """Revoke one of my tokens (404 for anybody else's)."""
    row = session.get(ApiToken, token_id)
    if row is None or not access.can_manage_token(row, user):
        raise HTTPException(404, detail=f"token {token_id} not found")
    row.revoked = True
    session.commit()
    return Response(status_code=204)
