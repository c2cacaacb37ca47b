"""Submissions: upload (streamed), list, detail, edit, cancel, admin rerun."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Query, Request
from fastapi.responses import JSONResponse
from sqlalchemy import func, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server import access, audit, submissions as subs_svc
from server.api.deps import benchmark_or_404, boards_changed, errors, get_app_settings, get_enqueuer
from server.archive_checks import ArchiveLimits, ArchiveRejected, check_archive
from server.models import TERMINAL_STATUSES, Benchmark, Submission, User, utcnow
from server.queue import Enqueuer, enqueue_or_fail, revoke_submission, unavailable_detail
from server.schemas import (
    Status,
    SubmissionCreated,
    SubmissionList,
    SubmissionOut,
    SubmissionPatch,
    check_method_name,
    check_url,
)
from server.security import get_session, optional_user, require_admin, require_user
from server.settings import Settings
from server.states import InvalidTransition, record_created, start_rerun, transition
from server.uploads import BodyLimits, ReceivedUpload, UploadError, receive_upload

log = logging.getLogger(__name__)
MAX_ID = 2**31 - 1
SubmissionId = Annotated[int, PathParam(ge=1, le=MAX_ID, description="submission id")]
router = APIRouter(tags=["submissions"])

CLOSE = {"Connection": "close"}  # responses sent before the request body was read in full
TRUE_WORDS = frozenset({"1", "true", "yes", "on"})
FALSE_WORDS = frozenset({"0", "false", "no", "off", ""})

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


def _bool_field(value: str | None, default: bool, name: str) -> bool:
    if value is None:
        return default
    v = value.strip().lower()
    if v in TRUE_WORDS:
        return True
    if v in FALSE_WORDS:
        return False
    raise HTTPException(422, detail=f"{name}: expected true or false, got {value!r}")


def _metadata(session: Session, fields: dict[str, str]) -> dict[str, Any]:
    """Validate the upload's form/query fields; 404 unknown benchmark, 422 bad values."""
    missing = [k for k in ("benchmark", "camera", "method_name") if not (fields.get(k) or "").strip()]
    if missing:
        raise HTTPException(422, detail=f"missing required field(s): {', '.join(missing)}")
    bench = benchmark_or_404(session, fields["benchmark"].strip())
    camera = fields["camera"].strip()
    if camera not in bench.cameras:
        raise HTTPException(422, detail=f"camera {camera!r} is not one of {', '.join(bench.cameras)} for benchmark {bench.name!r}")
    try:
        method_name = check_method_name(fields["method_name"])
        paper_url = check_url(fields.get("paper_url"))
        code_url = check_url(fields.get("code_url"))
    except ValueError as exc:
        raise HTTPException(422, detail=str(exc)) from None
    description = fields.get("description") or ""
    if len(description) > 10_000:
        raise HTTPException(422, detail="description longer than 10000 characters")
    splits = list(bench.splits)
    if (fields.get("splits") or "").strip():
        wanted = [s.strip() for s in fields["splits"].split(",") if s.strip()]
        unknown = [s for s in wanted if s not in bench.splits]
        if unknown:
            raise HTTPException(422, detail=f"unknown split(s) {', '.join(unknown)}; benchmark has {', '.join(bench.splits)}")
        splits = [s for s in bench.splits if s in wanted]
    return {"benchmark": bench, "camera": camera, "method_name": method_name, "paper_url": paper_url,
            "code_url": code_url, "description": description, "splits": splits,
            "is_public": _bool_field(fields.get("is_public"), True, "is_public")}


def _store(upload: ReceivedUpload, settings: Settings, sub_id: int, ext: str) -> Path:
    final = settings.archives_dir / f"{sub_id:08d}-{upload.sha256[:16]}{ext}"
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(upload.path, final)  # atomic: same filesystem as the incoming dir
    return final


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
    """
    query_fields = {k: v for k, v in {
        "benchmark": benchmark, "camera": camera, "method_name": method_name, "description": description,
        "paper_url": paper_url, "code_url": code_url, "is_public": is_public, "splits": splits}.items() if v is not None}
    if benchmark:  # refuse early (before reading the body) when the quota is already used
        bench = session.scalar(select(Benchmark).where(Benchmark.name == benchmark))
        if bench is not None:
            _check_quota(session, user, bench, settings, close=True)
    body_limits = BodyLimits(settings.upload_idle_timeout, settings.upload_max_seconds, settings.upload_min_rate,
                             settings.upload_rate_grace)
    try:
        upload = await receive_upload(
            request.stream(), request.headers.get("content-type"), request.headers.get("content-length"),
            directory=settings.incoming_dir, max_bytes=settings.max_upload_bytes, query_fields=query_fields,
            body_limits=body_limits)
    except UploadError as exc:  # the rest of the body is not read: the connection is closed
        raise HTTPException(exc.status_code, detail=exc.message, headers=CLOSE) from None
    try:  # checks and bookkeeping off the event loop (archive checks may read the whole file)
        sub, reusable, message = await run_in_threadpool(_register_upload, session, user, settings, upload)
    finally:
        upload.discard()  # no-op once renamed
    if reusable is not None:
        boards_changed(request)
    if reusable is None:  # broker down: failed with the reason, archive kept for a rerun
        refused = await run_in_threadpool(enqueue_or_fail, session, [sub], enqueue)
        if refused is not None:
            return JSONResponse(status_code=503, content={"detail": unavailable_detail([sub.id], refused)})
    return SubmissionCreated(id=sub.id, status=sub.status, reused_from=sub.reused_from_id,  # type: ignore[arg-type]
                             message=message, url=f"/api/v1/submissions/{sub.id}")


def _register_upload(session: Session, user: User, settings: Settings,
                     upload: ReceivedUpload) -> tuple[Submission, Submission | None, str]:
    """Validate metadata, quota, archive and duplicates; insert the row and store the archive.

    Returns (submission, reused source or None, message). On any error nothing is left behind:
    the transaction is rolled back and the stored archive removed (the caller drops the temp file).
    """
    final: Path | None = None
    try:
        meta = _metadata(session, upload.fields)
        bench = meta["benchmark"]
        _check_quota(session, user, bench, settings)  # cheap early refusal, before reading the archive
        limits = ArchiveLimits(settings.max_archive_members, settings.max_uncompressed_bytes,
                               settings.max_compression_ratio)
        try:
            info = check_archive(upload.path, limits)
        except ArchiveRejected as exc:
            raise HTTPException(exc.status_code, detail=exc.message) from None
        # quota, duplicates and the insert are one transaction serialised per user (no race)
        session.commit()  # end the read transaction: the lock must be the next one's first statement
        subs_svc.lock_owner(session, user.id)
        _check_quota(session, user, bench, settings)
        dup = subs_svc.find_duplicate_of_owner(session, user, bench, meta["camera"], upload.sha256)
        if dup is not None:
            raise HTTPException(409, detail=(
                f"identical archive (sha256 {upload.sha256[:12]}…) already submitted as submission {dup.id} "
                f"({dup.status}) on {bench.name}/{meta['camera']}"))
        reusable = subs_svc.find_reusable(session, user, bench, meta["camera"], upload.sha256)
        if reusable is not None and sorted(reusable.splits) != sorted(meta["splits"]):
            reusable = None
        sub = Submission(
            owner_id=user.id, benchmark_id=bench.id, camera=meta["camera"], splits=meta["splits"],
            method_name=meta["method_name"], description=meta["description"], paper_url=meta["paper_url"],
            code_url=meta["code_url"], is_public=meta["is_public"], status="uploaded", sha256=upload.sha256,
            size_bytes=upload.size_bytes, progress_total=sum(len(bench.splits[s]) for s in meta["splits"]),
            gt_sha256=bench.gt_sha256, submitted_at=utcnow(),
            reused_from_id=reusable.id if reusable is not None else None,
            archive_path=reusable.archive_path if reusable is not None else None,
        )
        session.add(sub)
        session.flush()
        record_created(session, sub, f"uploaded {info.members} files, {upload.size_bytes} bytes ({info.kind})")
        if reusable is None:
            final = _store(upload, settings, sub.id, info.extension)
            sub.archive_path = str(final.resolve())
            message = "accepted; queued for validation and scoring"
        else:
            subs_svc.copy_results(session, reusable, sub)
            transition(session, sub, "finished", f"reused the evaluation of submission {reusable.id} (identical archive)")
            message = f"identical archive already evaluated: reused the evaluation of submission {reusable.id}"
        session.commit()
        return sub, reusable, message
    except BaseException:
        session.rollback()
        if final is not None:
            final.unlink(missing_ok=True)
        raise


def _check_quota(session: Session, user: User, bench: Benchmark, settings: Settings, close: bool = False) -> None:
    """429 with Retry-After when the quota is used; ``close``: the body was not read, close the connection."""
    try:
        subs_svc.check_quota(session, user, bench, settings)
    except subs_svc.QuotaExceeded as exc:
        headers = {"Retry-After": str(exc.retry_after)} if exc.retry_after else {}
        raise HTTPException(429, detail=exc.message, headers={**headers, **(CLOSE if close else {})}) from None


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
    return {"items": [subs_svc.brief(s, user) for s in items], "total": total, "limit": limit, "offset": offset}


@router.get("/submissions/{submission_id}", response_model=SubmissionOut, responses=errors(401, 404))
def get_submission(
    submission_id: SubmissionId, user: User | None = Depends(optional_user), session: Session = Depends(get_session),
) -> Any:
    """Status, reason, progress, events, validation report (owner/admin), results as detail allows."""
    sub = _visible_or_404(session, submission_id, user)
    return subs_svc.detail(session, sub, user)


@router.patch("/submissions/{submission_id}", response_model=SubmissionOut, responses=errors(401, 403, 404, 422))
def patch_submission(
    request: Request, submission_id: SubmissionId, patch: SubmissionPatch,
    user: User = Depends(require_user), session: Session = Depends(get_session),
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
    return subs_svc.detail(session, sub, user)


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
    return subs_svc.detail(session, sub, user)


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
    return subs_svc.detail(session, sub, admin)
