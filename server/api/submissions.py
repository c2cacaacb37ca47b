"""Submissions: upload (streamed), list, detail, edit, cancel, admin rerun."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import JSONResponse
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server import access, audit, submissions as subs_svc
from server.api.deps import boards_changed, errors, get_app_settings, get_enqueuer
from server.models import TERMINAL_STATUSES, Benchmark, Submission, User, utcnow
from server.queue import Enqueuer, enqueue_or_fail, revoke_submission, unavailable_detail
from server.schemas import Status, SubmissionCreated, SubmissionList, SubmissionOut, SubmissionPatch
from server.security import get_session, optional_user, require_admin, require_user
from server.settings import Settings
from server.states import InvalidTransition, start_rerun, transition

log = logging.getLogger(__name__)
MAX_ID = 2**31 - 1
SubmissionId = Annotated[int, PathParam(ge=1, le=MAX_ID, description="submission id")]
router = APIRouter(tags=["submissions"])

UPLOAD_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file", "benchmark", "camera", "method_name"],
                    "properties": {
                        "file": {"type": "string", "format": "binary", "description": ".zip, .tar or .tar.gz"},
                        "benchmark": {"type": "string"},
                        "camera": {"type": "string"},
                        "method_name": {"type": "string"},
                        "description": {"type": "string"},
                        "paper_url": {"type": "string"},
                        "code_url": {"type": "string"},
                        "is_public": {"type": "boolean"},
                        "splits": {"type": "string", "description": "comma-separated subset of test splits"},
                    },
                }
            },
            "application/octet-stream": {
                "schema": {"type": "string", "format": "binary",
                           "description": "raw archive; metadata in the query string"}
            },
        },
    }
}


def _visible_or_404(session: Session, sid: int, user: User | None) -> Submission:
    sub = session.get(Submission, sid)
    if sub is None or not access.can_view(sub, user):
        raise HTTPException(404, detail=f"submission {sid} not found")
    return sub


@router.post(
    "/submissions", status_code=202, response_model=SubmissionCreated, openapi_extra=UPLOAD_BODY,
    responses=errors(400, 401, 404, 408, 409, 411, 413, 415, 422, 429, 503),
)
async def create_submission(
    request: Request,
    benchmark: str | None = Query(None, description="raw-body uploads: benchmark name"),
    camera: str | None = Query(None, description="raw-body uploads: camera"),
    method_name: str | None = Query(None, description="raw-body uploads: method name"),
    description: str | None = Query(None),
    paper_url: str | None = Query(None),
    code_url: str | None = Query(None),
    is_public: str | None = Query(None),
    splits: str | None = Query(None),
    user: User = Depends(require_user),
    settings: Settings = Depends(get_app_settings),
    session: Session = Depends(get_session),
    enqueue: Enqueuer = Depends(get_enqueuer),
) -> Any:
    """Upload a submission archive (streamed to disk, hashed, size-limited, checked). 202 + id.

    Send multipart/form-data (``file`` + fields) or the raw archive with metadata in the query.
    An identical archive already evaluated on the same benchmark and camera reuses that evaluation.
    The work is :func:`server.submissions.accept_upload`'s; this route only translates its answer.
    """
    query_fields = {k: v for k, v in {
        "benchmark": benchmark, "camera": camera, "method_name": method_name, "description": description,
        "paper_url": paper_url, "code_url": code_url, "is_public": is_public, "splits": splits}.items() if v is not None}
    try:
        outcome = await subs_svc.accept_upload(
            session, user, settings, enqueue, request.stream(), request.headers.get("content-type"),
            request.headers.get("content-length"), query_fields)
    except subs_svc.UploadRejected as exc:
        raise HTTPException(exc.status_code, detail=exc.message, headers=exc.headers or None) from None
    sub = outcome.submission
    if outcome.reused is not None:
        boards_changed(request)
    if outcome.refused is not None:
        return JSONResponse(status_code=503, content={"detail": unavailable_detail([sub.id], outcome.refused)})
    return SubmissionCreated(id=sub.id, status=sub.status, reused_from=sub.reused_from_id,
                             message=outcome.message, url=f"/api/v1/submissions/{sub.id}")


@router.get("/submissions", response_model=SubmissionList, responses=errors(401))
def list_submissions(
    benchmark: str | None = None,
    camera: str | None = None,
    status: Status | None = None,
    owner: str | None = Query(None, description="admins only: filter by owner name"),
    all: bool = Query(False, description="admins only: everybody's submissions"),
    limit: int = Query(50, ge=1, le=500),
    offset: int = Query(0, ge=0, le=10_000_000),
    user: User = Depends(require_user),
    session: Session = Depends(get_session),
    settings: Settings = Depends(get_app_settings),
) -> Any:
    """My submissions, newest first (admins: everyone's with ``all=true`` or ``owner=``)."""
    q = select(Submission).join(Benchmark, Benchmark.id == Submission.benchmark_id).join(User, User.id == Submission.owner_id)
    if not user.is_admin or not (all or owner):
        q = q.where(Submission.owner_id == user.id)
    elif owner:
        q = q.where(User.name == owner)
    if benchmark:
        q = q.where(Benchmark.name == benchmark)
    if camera:
        q = q.where(Submission.camera == camera)
    if status:
        q = q.where(Submission.status == status)
    total = session.scalar(select(func.count()).select_from(q.subquery())) or 0
    items = session.scalars(q.order_by(Submission.id.desc()).limit(limit).offset(offset)).all()
    return {"items": [subs_svc.brief(s, user, settings) for s in items], "total": total, "limit": limit,
            "offset": offset}


@router.get("/submissions/{submission_id}", response_model=SubmissionOut, responses=errors(401, 404))
def get_submission(
    submission_id: SubmissionId, user: User | None = Depends(optional_user), session: Session = Depends(get_session),
    settings: Settings = Depends(get_app_settings),
) -> Any:
    """Status, reason, progress, events, validation report (owner/admin), results as detail allows."""
    sub = _visible_or_404(session, submission_id, user)
    return subs_svc.detail(session, sub, user, settings)


@router.patch("/submissions/{submission_id}", response_model=SubmissionOut, responses=errors(401, 403, 404, 422))
def patch_submission(
    request: Request, submission_id: SubmissionId, patch: SubmissionPatch,
    user: User = Depends(require_user), session: Session = Depends(get_session),
    settings: Settings = Depends(get_app_settings),
) -> Any:
    """Owner: method metadata and public/private. Admin: also ``is_baseline`` and ``hidden``."""
    sub = _visible_or_404(session, submission_id, user)
    if not access.can_edit(sub, user):
        raise HTTPException(403, detail="only the owner or an admin can edit this submission")
    changes = patch.model_dump(exclude_unset=True)
    forbidden = sorted(k for k in changes if k in access.ADMIN_FIELDS and not user.is_admin)
    if forbidden:
        raise HTTPException(403, detail=f"only admins can change {', '.join(forbidden)}")
    if "method_name" in changes and changes["method_name"] is None:
        raise HTTPException(422, detail="method_name cannot be null")
    for key in ("is_public", "is_baseline", "hidden"):
        if key in changes and changes[key] is None:
            raise HTTPException(422, detail=f"{key} cannot be null")
    if "description" in changes and changes["description"] is None:
        changes["description"] = ""
    changed = {k: v for k, v in changes.items() if getattr(sub, k) != v}
    for key, value in changes.items():
        setattr(sub, key, value)
    if changes:
        sub.updated_at = utcnow()
    if user.is_admin and changed and (not access.is_owner(sub, user) or set(changed) & access.ADMIN_FIELDS):
        audit.record(session, user, "submission.edit", f"submission:{sub.id}", changes=changed)
    session.commit()
    boards_changed(request)
    return subs_svc.detail(session, sub, user, settings)


@router.post("/submissions/{submission_id}/cancel", response_model=SubmissionOut, responses=errors(401, 403, 404, 409))
def cancel_submission(
    request: Request, submission_id: SubmissionId, user: User = Depends(require_user), session: Session = Depends(get_session),
    settings: Settings = Depends(get_app_settings),
) -> Any:
    """Owner or admin: stop a submission that has not finished yet."""
    sub = _visible_or_404(session, submission_id, user)
    if not access.can_edit(sub, user):
        raise HTTPException(403, detail="only the owner or an admin can cancel this submission")
    if sub.status in TERMINAL_STATUSES:
        raise HTTPException(409, detail=f"submission {sub.id} is already {sub.status}")
    try:
        transition(session, sub, "cancelled", f"cancelled by {user.name}")
    except InvalidTransition as exc:
        raise HTTPException(409, detail=str(exc)) from None
    if user.is_admin and not access.is_owner(sub, user):
        audit.record(session, user, "submission.cancel", f"submission:{sub.id}")
    session.commit()
    boards_changed(request)
    revoke_submission(sub.id, sub.run, settings)
    return subs_svc.detail(session, sub, user, settings)


@router.post("/submissions/{submission_id}/rerun", response_model=SubmissionOut, responses=errors(401, 403, 404, 409, 503))
def rerun_submission(
    request: Request, submission_id: SubmissionId, admin: User = Depends(require_admin), session: Session = Depends(get_session),
    enqueue: Enqueuer = Depends(get_enqueuer),
) -> Any:
    """Admin: evaluate a finished/failed/cancelled submission again as a new run (history kept)."""
    sub = _visible_or_404(session, submission_id, admin)
    if sub.archive_path is None or not Path(sub.archive_path).is_file():
        raise HTTPException(409, detail=f"submission {sub.id} has no stored archive to re-evaluate")
    try:
        start_rerun(session, sub, f"re-evaluation requested by {admin.name}")
    except InvalidTransition as exc:
        raise HTTPException(409, detail=str(exc)) from None
    audit.record(session, admin, "submission.rerun", f"submission:{sub.id}", run=sub.run)
    session.commit()
    boards_changed(request)
    refused = enqueue_or_fail(session, [sub], enqueue)
    if refused is not None:
        return JSONResponse(status_code=503, content={"detail": unavailable_detail([sub.id], refused)})
    return subs_svc.detail(session, sub, admin, get_app_settings(request))
