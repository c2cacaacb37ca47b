"""The submission state machine: ``transition()`` is the ONLY way a status changes.

    uploaded -> validating -> queued -> running -> finished | failed | cancelled

Any non-terminal state may also go to ``failed`` or ``cancelled``. ``uploaded -> finished`` is
allowed only for a submission that reuses another's evaluation (``reused_from_id`` set). A
terminal submission goes back to ``uploaded`` only through ``start_rerun`` (new run number).
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from server.models import TERMINAL_STATUSES, Submission, SubmissionEvent, utcnow

ALLOWED: dict[str, frozenset[str]] = {
    "uploaded": frozenset({"validating", "failed", "cancelled", "finished"}),
    "validating": frozenset({"queued", "failed", "cancelled"}),
    "queued": frozenset({"running", "failed", "cancelled"}),
    "running": frozenset({"finished", "failed", "cancelled"}),
    "finished": frozenset({"uploaded"}),
    "failed": frozenset({"uploaded"}),
    "cancelled": frozenset({"uploaded"}),
}

#: status -> timestamp column set when entering it
TIMESTAMP_COLUMN: dict[str, str] = {
    "uploaded": "submitted_at",
    "validating": "validating_at",
    "queued": "queued_at",
    "running": "started_at",
    "finished": "finished_at",
    "failed": "finished_at",
    "cancelled": "finished_at",
}


class InvalidTransition(ValueError):
    """The requested status change is not allowed from the current status."""


def can_transition(from_status: str, to_status: str) -> bool:
    return to_status in ALLOWED.get(from_status, frozenset())


def transition(session: Session, submission: Submission, to_status: str, reason: str | None = None, *,
               _rerun: bool = False) -> SubmissionEvent:
    """Move ``submission`` to ``to_status``: checks the edge, sets the timestamp, logs an event.

    ``failed`` requires a ``reason`` (a failed submission always says why). ``uploaded -> finished``
    requires ``reused_from_id``; ``* -> uploaded`` is reserved for :func:`start_rerun` (which also
    bumps the run number and resets the progress). Does not commit.
    """
    from_status = submission.status
    if not can_transition(from_status, to_status):
        raise InvalidTransition(f"submission {submission.id}: cannot go from {from_status!r} to {to_status!r}")
    if to_status == "uploaded" and not _rerun:
        raise InvalidTransition(f"submission {submission.id}: only start_rerun() may send it back to 'uploaded'")
    if to_status == "failed" and not (reason and reason.strip()):
        raise InvalidTransition("a failed submission needs a reason")
    if from_status == "uploaded" and to_status == "finished" and submission.reused_from_id is None:
        raise InvalidTransition("only a reused evaluation may finish without being scored")
    now = utcnow()
    submission.status = to_status
    submission.status_reason = reason
    setattr(submission, TIMESTAMP_COLUMN[to_status], now)
    submission.updated_at = now
    event = SubmissionEvent(
        submission_id=submission.id, run=submission.run, from_status=from_status, to_status=to_status,
        reason=reason, at=now,
    )
    session.add(event)
    return event


def note(session: Session, submission: Submission, reason: str) -> SubmissionEvent:
    """Log an event that does not change the status (e.g. the reaper re-queueing a run)."""
    now = utcnow()
    event = SubmissionEvent(
        submission_id=submission.id, run=submission.run, from_status=submission.status,
        to_status=submission.status, reason=reason, at=now,
    )
    session.add(event)
    return event


def record_created(session: Session, submission: Submission, reason: str | None = None) -> SubmissionEvent:
    """Log the initial ``None -> uploaded`` event of a freshly inserted submission (flushed, has an id)."""
    event = SubmissionEvent(
        submission_id=submission.id, run=submission.run, from_status=None, to_status=submission.status,
        reason=reason, at=submission.submitted_at or utcnow(),
    )
    session.add(event)
    return event


def start_rerun(session: Session, submission: Submission, reason: str = "re-evaluation requested") -> SubmissionEvent:
    """Start a new run of a terminal submission: ``run += 1``, progress reset, back to ``uploaded``."""
    if submission.status not in TERMINAL_STATUSES:
        raise InvalidTransition(f"submission {submission.id} is {submission.status}; only finished/failed/cancelled can rerun")
    submission.run += 1
    submission.progress_done = 0
    submission.heartbeat_at = None
    submission.validating_at = submission.queued_at = submission.started_at = submission.finished_at = None
    event = transition(session, submission, "uploaded", reason, _rerun=True)
    submission.status_reason = None
    return event
