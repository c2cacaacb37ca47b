"""Admin console API under ``/admin`` (admins only): accounts, benchmarks, the audit log.

Submission actions (list all / filter, hide, mark baseline, cancel, rerun) and the bulk rerun are
the existing ``/submissions`` and ``/benchmarks/{name}/rerun`` endpoints; they write audit entries
too. Every change here is one ``server.audit`` entry (who, what, when).
"""

from __future__ import annotations

import secrets
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Request
from sqlalchemy import func, or_, select
from sqlalchemy.orm import Session

from server import accounts, audit, holdout
from server.api.auth import user_out
from server.api.benchmarks import benchmark_out
from server.api.deps import benchmark_or_404, boards_changed, errors, get_app_settings
from server.benchmarks import BenchmarkError, register_benchmark
from server.models import AuditEntry, User
from server.schemas import (
    AccountOut,
    AdminUserPatch,
    AuditList,
    AuditOut,
    BenchmarkOut,
    BenchmarkPatch,
    BenchmarkRegisterIn,
    PasswordResetIn,
    PasswordResetOut,
    UserList,
)
from server.security import end_sessions, get_session, require_admin, revoke_tokens
from server.settings import Settings

router = APIRouter(prefix="/admin", tags=["admin"])
UserId = PathParam(ge=1, le=2**31 - 1, description="user id")
USER_STATES = ("pending", "active", "disabled", "admin")


def _user_or_404(session: Session, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None:
        raise HTTPException(404, detail=f"user {user_id} not found")
    return user


@router.get("/users", response_model=UserList, responses=errors(401, 403))
def list_users(
    state: str | None = Query(None, pattern="^(pending|active|disabled|admin)$", description="filter"),
    q: str | None = Query(None, max_length=64, description="name contains"),
    admin: User = Depends(require_admin), session: Session = Depends(get_session),
) -> UserList:
    """Every account (pending ones first), with e-mail and flags."""
    query = select(User)
    if state == "pending":
        query = query.where(User.is_approved.is_(False), User.is_disabled.is_(False))
    elif state == "active":
        query = query.where(User.is_approved.is_(True), User.is_disabled.is_(False))
    elif state == "disabled":
        query = query.where(User.is_disabled.is_(True))
    elif state == "admin":
        query = query.where(User.is_admin.is_(True))
    if q:
        query = query.where(func.lower(User.name).contains(q.lower()))
    users = session.scalars(query.order_by(User.is_approved, User.id)).all()
    return UserList(items=[user_out(u) for u in users], total=len(users))


@router.patch("/users/{user_id}", response_model=AccountOut, responses=errors(401, 403, 404, 409, 422))
def patch_user(
    body: AdminUserPatch, user_id: int = UserId, admin: User = Depends(require_admin),
    session: Session = Depends(get_session),
) -> AccountOut:
    """Approve (``is_approved``), disable / re-enable (``is_disabled``: ends its sessions, its tokens stop
    working), grant or withdraw admin rights (``is_admin``). Admins cannot disable, un-approve or demote
    themselves (409)."""
    user = _user_or_404(session, user_id)
    changes = {k: v for k, v in body.model_dump(exclude_unset=True).items() if v is not None}
    if user.id == admin.id and (changes.get("is_disabled") is True or changes.get("is_admin") is False
                                or changes.get("is_approved") is False):
        # the last admin would lock everyone out of the console
        raise HTTPException(409, detail="you cannot disable, un-approve or demote your own account")
    actions = {"is_approved": ("user.approve", "user.unapprove"), "is_disabled": ("user.disable", "user.enable"),
               "is_admin": ("user.make_admin", "user.remove_admin")}
    for key, value in changes.items():
        if getattr(user, key) == value:
            continue
        setattr(user, key, value)
        audit.record(session, admin, actions[key][0 if value else 1], f"user:{user.id}", name=user.name)
        if key == "is_disabled" and value:
            end_sessions(session, user)
    session.commit()
    return user_out(user)


@router.post("/users/{user_id}/password", response_model=PasswordResetOut, responses=errors(401, 403, 404, 422))
def reset_password(
    body: PasswordResetIn, user_id: int = UserId, admin: User = Depends(require_admin),
    settings: Settings = Depends(get_app_settings), session: Session = Depends(get_session),
) -> PasswordResetOut:
    """Set a user's password (a random one when none is given, returned once); ends its sessions and
    revokes its API tokens (a reset means the account may be in the wrong hands)."""
    user = _user_or_404(session, user_id)
    generated = None if body.password else secrets.token_urlsafe(12)
    try:
        ended = accounts.set_password(session, user, body.password or generated or "", settings)
    except accounts.AccountError as exc:
        session.rollback()
        raise HTTPException(422, detail=str(exc)) from None
    revoked = revoke_tokens(session, user)
    audit.record(session, admin, "user.reset_password", f"user:{user.id}", name=user.name, generated=generated is not None,
                 tokens_revoked=revoked)
    session.commit()
    return PasswordResetOut(user=user_out(user), password=generated, sessions_ended=ended, tokens_revoked=revoked)


@router.post("/benchmarks", status_code=201, response_model=BenchmarkOut, responses=errors(401, 403, 409, 422))
def add_benchmark(
    request: Request, body: BenchmarkRegisterIn, admin: User = Depends(require_admin),
    session: Session = Depends(get_session),
) -> BenchmarkOut:
    """Register (or with ``update``, refresh) a benchmark from a dataset folder on the server."""
    overlaps: list[str] = []
    try:
        bench = register_benchmark(session, body.name, body.root, body.detail_level, update=body.update,
                                   allow_overlap=body.allow_overlap, warnings=overlaps)
    except BenchmarkError as exc:
        session.rollback()
        raise HTTPException(409 if "already exists" in str(exc) or "would reveal" in str(exc) else 422,
                            detail=str(exc)) from None
    except (OSError, ValueError, KeyError) as exc:
        session.rollback()
        raise HTTPException(422, detail=f"cannot read the dataset at {body.root!r}: {exc}") from None
    audit.record(session, admin, "benchmark.update" if body.update else "benchmark.register", f"benchmark:{bench.name}",
                 root=bench.root, detail_level=bench.detail_level, **({"hidden_overlaps": overlaps} if overlaps else {}))
    session.commit()
    boards_changed(request)
    return benchmark_out(bench, get_app_settings(request))


@router.patch("/benchmarks/{name}", response_model=BenchmarkOut, responses=errors(401, 403, 404, 422))
def patch_benchmark(
    request: Request, name: str, body: BenchmarkPatch, admin: User = Depends(require_admin),
    session: Session = Depends(get_session),
) -> BenchmarkOut:
    """Set how much of the per-scene results is public (``none``, ``per_scene``, ``full``)."""
    bench = benchmark_or_404(session, name)
    options = holdout.options_of(session, bench)
    if body.detail_level == "full" and options is not None and options.private_split:
        raise HTTPException(422, detail=f"benchmark {bench.name!r} has a private part: level 'full' would publish "
                                        "its scenes' per-suction outcomes (switch the private part off first)")
    if bench.detail_level != body.detail_level:
        audit.record(session, admin, "benchmark.detail_level", f"benchmark:{bench.name}",
                     old=bench.detail_level, new=body.detail_level)
        bench.detail_level = body.detail_level
    session.commit()
    boards_changed(request)
    return benchmark_out(bench, get_app_settings(request))


@router.get("/audit", response_model=AuditList, responses=errors(401, 403))
def audit_log(
    action: str | None = Query(None, max_length=64, description="prefix, e.g. 'user.' or 'submission.hide'"),
    actor: str | None = Query(None, max_length=64, description="only this user's entries (name, any case)"),
    by: Literal["anyone", "admins", "users"] = Query(
        "anyone", description="only entries whose actor is (admins) or is not (users) an administrator now"),
    limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=10_000_000),
    admin: User = Depends(require_admin), session: Session = Depends(get_session),
) -> Any:
    """The audit log, newest first, filtered and paginated (``total`` counts the filtered entries),
    so however many entries users' own actions write, admin actions stay one filter away."""
    q = select(AuditEntry)
    if action:
        q = q.where(AuditEntry.action.startswith(action))
    if actor:
        q = q.where(func.lower(AuditEntry.actor_name) == actor.strip().lower())
    if by != "anyone":
        admins = select(User.id).where(User.is_admin.is_(True))
        # an entry without an actor id (written outside a user's request) counts as an admin's
        q = q.where(or_(AuditEntry.actor_id.is_(None), AuditEntry.actor_id.in_(admins)) if by == "admins"
                    else AuditEntry.actor_id.not_in(admins))
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    rows = session.scalars(q.order_by(AuditEntry.id.desc()).limit(limit).offset(offset)).all()
    items = [AuditOut(id=r.id, at=r.at, actor=r.actor_name, action=r.action, target=r.target, details=r.details)
             for r in rows]
    return AuditList(items=items, total=total, limit=limit, offset=offset)
