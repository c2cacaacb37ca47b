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

That backstop is slow on purpose. :func:`sweep` (the periodic task, every ``reaper_interval`` s)
acts in seconds first:

- :func:`sweep_leases`: an open attempt (validation, a scene, aggregation) whose lease ran out
  has lost its worker; the step is re-queued at once. Clearing the lease is a conditional UPDATE,
  so of two sweepers running together exactly one re-queues it (a duplicate sweeper is harmless).
- :func:`requeue_after_broker_loss`: a marker key on a Redis broker that has vanished means the
  broker restarted without persistence (every queued message is gone): every active run is
  re-queued (duplicate messages are harmless: every step is idempotent).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from collections.abc import Callable

from sqlalchemy import select

from server.db import session_scope
from server.models import AGGREGATION_STEP, ACTIVE_STATUSES, VALIDATION_STEP, Submission, SubmissionEvent, utcnow
from server.settings import Settings
from server.states import note
from worker import pipeline, results

log = logging.getLogger(__name__)

MAX_REQUEUES = 3
NOTE_PREFIX = "reaper: re-queued"
LEASE_NOTE_PREFIX = "sweep: lease expired"
BROKER_NOTE_PREFIX = "sweep: broker lost its queue"
#: Redis key whose disappearance tells the sweep the broker lost its data
BROKER_MARKER_KEY = "suctionboard:broker-marker"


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
    if complete:
        try:
            finished = pipeline.finish(settings, submission_id, run)
        except pipeline.SubmissionFailed as exc:
            return ReapAction(submission_id, run, status, "failed", str(exc))
        if finished:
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


def step_name(step: int) -> str:
    """Readable name of an attempt step."""
    if step == VALIDATION_STEP:
        return "validation"
    if step == AGGREGATION_STEP:
        return "aggregation"
    return f"scene {step}"


def sweep_leases(settings: Settings, enqueue_step: Callable[[int, int, int], object],
                 now: dt.datetime | None = None) -> list[ReapAction]:
    """Re-queue every step whose attempt lease ran out (its worker is gone); returns what it did."""
    now = now or utcnow()
    with session_scope(settings) as s:
        expired = results.expired_leases(s, now)
    actions: list[ReapAction] = []
    for submission_id, run, step in expired:
        with session_scope(settings) as s:
            if not results.claim_expired_lease(s, submission_id, run, step, now):
                continue  # another sweeper took it, or the attempt ended meanwhile
            sub = s.get(Submission, submission_id)
            if sub is None or sub.run != run or sub.status not in ACTIVE_STATUSES:
                continue  # cleared; nothing to redo
            status = sub.status
            reason = f"{LEASE_NOTE_PREFIX} for {step_name(step)} (its worker is gone); re-queued"
            note(s, sub, reason)
        enqueue_step(submission_id, run, step)
        log.warning("sweep: submission %s run %s: %s", submission_id, run, reason)
        actions.append(ReapAction(submission_id, run, status, "requeued", reason))
    return actions


def aggregate_complete_runs(settings: Settings, enqueue_step: Callable[[int, int, int], object],
                            now: dt.datetime | None = None) -> list[ReapAction]:
    """A ``running`` run with every scene row, no live lease and no activity for a lease length
    lost its aggregate message (its sender died right after the last row): send it again."""
    now = now or utcnow()
    quiet_since = now - dt.timedelta(seconds=settings.lease_seconds)
    actions: list[ReapAction] = []
    with session_scope(settings) as s:
        running = s.execute(select(Submission).where(Submission.status == "running",
                                                     Submission.progress_total > 0)).scalars().all()
        todo = [(sub.id, sub.run) for sub in running
                if _last_activity(sub) < quiet_since
                and results.count_scene_results(s, sub.id, sub.run) >= sub.progress_total
                and not results.live_leases(s, sub.id, sub.run, now)]
    for submission_id, run in todo:
        enqueue_step(submission_id, run, AGGREGATION_STEP)
        actions.append(ReapAction(submission_id, run, "running", "requeued", "every scene row present: aggregate re-sent"))
    return actions


def requeue_after_broker_loss(settings: Settings, marker: Callable[[str], bool | None],
                              enqueue: Callable[[int, int], object],
                              now: dt.datetime | None = None) -> list[ReapAction]:
    """If ``marker(token)`` reports the broker's marker key was missing, re-queue every active run
    (except one whose validation still holds a live lease: it fans its scenes out itself)."""
    if not marker(f"set by the sweep at {utcnow().isoformat()}"):
        return []
    now = now or utcnow()
    actions: list[ReapAction] = []
    with session_scope(settings) as s:
        active = [(sub.id, sub.run) for sub in s.execute(
            select(Submission).where(Submission.status.in_(sorted(ACTIVE_STATUSES))).order_by(Submission.id)).scalars()]
    for submission_id, run in active:
        with session_scope(settings) as s:
            sub = s.get(Submission, submission_id)
            if sub is None or sub.run != run or sub.status not in ACTIVE_STATUSES:
                continue
            if sub.status == "validating" and VALIDATION_STEP in results.live_leases(s, submission_id, run, now):
                continue
            status = sub.status
            reason = f"{BROKER_NOTE_PREFIX} (new or restarted without persistence); re-queued"
            note(s, sub, reason)
        enqueue(submission_id, run)
        actions.append(ReapAction(submission_id, run, status, "requeued", reason))
    if actions:
        log.warning("sweep: the broker lost its messages; re-queued %s run(s)", len(actions))
    return actions


def sweep(settings: Settings, enqueue: Callable[[int, int], object],
          enqueue_step: Callable[[int, int, int], object],
          broker_marker: Callable[[str], bool | None] | None = None) -> list[ReapAction]:
    """One pass of the periodic sweep: expired leases, broker data loss, then the stuck reaper."""
    actions = sweep_leases(settings, enqueue_step)
    actions += aggregate_complete_runs(settings, enqueue_step)
    if broker_marker is not None:
        try:
            actions += requeue_after_broker_loss(settings, broker_marker, enqueue)
        except Exception as exc:  # noqa: BLE001 -- broker away right now: the next sweep checks again
            log.warning("sweep: broker check skipped: %s", exc)
    actions += reap_stuck(settings, enqueue)
    return actions
