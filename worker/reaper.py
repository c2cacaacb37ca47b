"""The reaper: nothing stays stuck in a non-terminal state.

A submission is *stuck* when it is uploaded/validating/queued/running and nothing has touched it
(``heartbeat_at`` / ``updated_at``) for ``stuck_after_seconds``: its broker message was lost
(broker restarted without persistence, worker SIGKILLed before Redis re-delivers, enqueue failed
at upload time), or a chord-less aggregate never ran. For each stuck submission the reaper

- finishes it if it is ``running`` and every scene row of the run is present (aggregates inline);
- otherwise re-queues it (``process_submission`` re-validates or re-sends only missing scenes)
  and records a note event ``reaper: re-queued ...`` (status unchanged);
- fails it, stating why, once it was re-queued ``MAX_REQUEUES`` times without any new scene
  finishing in between.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from collections.abc import Callable

from sqlalchemy import select

from server.db import session_scope
from server.models import ACTIVE_STATUSES, Submission, SubmissionEvent, utcnow
from server.settings import Settings
from server.states import note
from worker import pipeline, results

log = logging.getLogger(__name__)

MAX_REQUEUES = 3
NOTE_PREFIX = "reaper: re-queued"


@dataclasses.dataclass(frozen=True)
class ReapAction:
    submission_id: int
    run: int
    status: str
    action: str  # "finished" | "requeued" | "failed"
    reason: str


def _last_activity(sub: Submission) -> dt.datetime:
    stamps = [t for t in (sub.heartbeat_at, sub.updated_at, sub.submitted_at) if t is not None]
    return max(stamps)


def _progress_tag(sub: Submission) -> str:
    return f"[progress {sub.progress_done}/{sub.progress_total}]"


def reap_stuck(settings: Settings, enqueue: Callable[[int, int], object],
               now: dt.datetime | None = None) -> list[ReapAction]:
    """One reaper pass; ``enqueue(submission_id, run)`` sends ``process_submission``."""
    now = now or utcnow()
    cutoff = now - dt.timedelta(seconds=settings.stuck_after_seconds)
    with session_scope(settings) as s:
        candidates = [
            (sub.id, sub.run) for sub in s.execute(
                select(Submission).where(Submission.status.in_(sorted(ACTIVE_STATUSES)))
            ).scalars()
            if _last_activity(sub) < cutoff
        ]
    actions: list[ReapAction] = []
    for submission_id, run in candidates:
        action = _reap_one(settings, submission_id, run, cutoff, enqueue)
        if action is not None:
            log.warning("reaper: submission %s run %s (%s): %s — %s", action.submission_id, action.run,
                        action.status, action.action, action.reason)
            actions.append(action)
    return actions


def _reap_one(settings: Settings, submission_id: int, run: int, cutoff: dt.datetime,
              enqueue: Callable[[int, int], object]) -> ReapAction | None:
    with session_scope(settings) as s:
        sub = s.get(Submission, submission_id)
        if sub is None or sub.run != run or sub.status not in ACTIVE_STATUSES or _last_activity(sub) >= cutoff:
            return None
        status = sub.status
        complete = (
            status == "running" and sub.progress_total > 0
            and results.count_scene_results(s, submission_id, run) >= sub.progress_total
        )
    if complete and pipeline.finish(settings, submission_id, run):
        return ReapAction(submission_id, run, status, "finished", "every scene result was present")

    with session_scope(settings) as s:
        sub = results.lock_submission(s, submission_id)  # also refreshes the heartbeat
        if sub is None or sub.run != run or sub.status not in ACTIVE_STATUSES:
            return None
        tag = _progress_tag(sub)
        notes = s.execute(
            select(SubmissionEvent.reason).where(
                SubmissionEvent.submission_id == submission_id, SubmissionEvent.run == run,
                SubmissionEvent.reason.like(f"{NOTE_PREFIX}%"),
            )
        ).scalars().all()
        same_progress = sum(1 for r in notes if r and r.endswith(tag))
        idle = settings.stuck_after_seconds
        if same_progress >= MAX_REQUEUES:
            from server.states import transition

            reason = (f"stuck in '{sub.status}' with no progress for more than {idle} s after "
                      f"{same_progress} re-queues by the reaper {tag}")
            transition(s, sub, "failed", reason)
            return ReapAction(submission_id, run, status, "failed", reason)
        reason = f"{NOTE_PREFIX} after {idle} s without activity in '{sub.status}' {tag}"
        note(s, sub, reason)
    enqueue(submission_id, run)
    return ReapAction(submission_id, run, status, "requeued", reason)
