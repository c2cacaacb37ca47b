"""``PUT`` / ``DELETE /api/v1/submissions/{id}/pin``: the owner pins a method's leaderboard row.

Thin routes over ``server/pins.py`` (the rules). A submission the caller may not see answers 404
(existence is not leaked); one they may see but do not own, 403; one that is not finished, public
and non-hidden, 409. Pinning and unpinning clear the leaderboard cache. Each user may change pins
``pin_changes_per_user`` times per ``rate_limit_window_seconds`` (429 beyond: every change writes
an audit entry, a no-op writes none).
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated

from fastapi import APIRouter, Depends, HTTPException, Path as PathParam, Request
from pydantic import BaseModel, Field
from sqlalchemy.orm import Session

from server import access, pins
from server.api.deps import RateLimits, boards_changed, errors, get_rate_limits
from server.models import Submission, User
from server.security import get_session, require_user

MAX_ID = 2**31 - 1
SubmissionId = Annotated[int, PathParam(ge=1, le=MAX_ID, description="submission id")]
router = APIRouter(tags=["leaderboards"])


class PinOut(BaseModel):
    submission_id: int
    benchmark: str
    camera: str
    method_name: str
    pinned: bool
    pinned_at: dt.datetime | None = Field(description="UTC; null when not pinned")
    unpinned: list[int] = Field(description="the method's other submissions whose pin this replaced")


def _change(request: Request, session: Session, submission_id: int, user: User, pin: bool) -> PinOut:
    rl: RateLimits = get_rate_limits(request)
    rl.require(rl.limits.pin_change, str(user.id), what="pin changes")  # each change is an audit entry
    sub = session.get(Submission, submission_id)
    if sub is None or not access.can_view(sub, user):
        raise HTTPException(404, detail=f"submission {submission_id} not found")
    try:
        change = pins.pin(session, sub, user) if pin else pins.unpin(session, sub, user)
    except pins.PinRefused as exc:
        session.rollback()
        raise HTTPException(exc.status_code, detail=exc.message) from None
    session.commit()
    boards_changed(request)
    return PinOut(submission_id=sub.id, benchmark=sub.benchmark.name, camera=sub.camera, method_name=sub.method_name,
                  pinned=sub.pinned_at is not None, pinned_at=sub.pinned_at, unpinned=list(change.unpinned))


@router.put("/submissions/{submission_id}/pin", response_model=PinOut, responses=errors(401, 403, 404, 409, 429))
def pin_submission(request: Request, submission_id: SubmissionId, user: User = Depends(require_user),
                   session: Session = Depends(get_session)) -> PinOut:
    """Owner: show this finished public submission as its method's leaderboard row (replaces any other pin)."""
    return _change(request, session, submission_id, user, pin=True)


@router.delete("/submissions/{submission_id}/pin", response_model=PinOut, responses=errors(401, 403, 404, 429))
def unpin_submission(request: Request, submission_id: SubmissionId, user: User = Depends(require_user),
                     session: Session = Depends(get_session)) -> PinOut:
    """Owner: drop the pin; the method's row is its best AP on ``all`` again (a no-op when not pinned)."""
    return _change(request, session, submission_id, user, pin=False)
