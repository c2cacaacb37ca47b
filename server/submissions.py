"""Submission bookkeeping used by the API: quota, duplicates, reuse, serialisation.

Nothing here scores anything: results are written by the worker (``SceneResult``/``SplitResult``)
and only copied when an identical archive reuses an earlier evaluation.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import ValidationError
from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session

from evaluator.protocol import PROTOCOL_ID
from evaluator.results import Results, SceneResults, SplitResults, split_order
from server import access
from server.models import (
    ACTIVE_STATUSES,
    Benchmark,
    SceneResult,
    SplitResult,
    Submission,
    SubmissionEvent,
    User,
    utcnow,
)
from server.settings import Settings


class QuotaExceeded(Exception):
    def __init__(self, message: str, retry_after: int | None) -> None:
        super().__init__(message)
        self.message, self.retry_after = message, retry_after


def day_start(now: dt.datetime) -> dt.datetime:
    """Midnight UTC of ``now``'s day (quota window start)."""
    return now.astimezone(dt.timezone.utc).replace(hour=0, minute=0, second=0, microsecond=0)


def check_quota(session: Session, user: User, benchmark: Benchmark, settings: Settings,
                now: dt.datetime | None = None) -> None:
    """Raise ``QuotaExceeded`` if ``user`` used today's quota on ``benchmark`` or has too many in flight.

    Failed submissions count for neither; admins are exempt.
    """
    if user.is_admin:
        return
    now = now or utcnow()
    start = day_start(now)
    used = session.scalar(
        select(func.count(Submission.id)).where(
            Submission.owner_id == user.id, Submission.benchmark_id == benchmark.id,
            Submission.submitted_at >= start, Submission.status != "failed",
        )
    ) or 0
    if used >= settings.quota_per_day:
        reset = start + dt.timedelta(days=1)
        raise QuotaExceeded(
            f"daily quota of {settings.quota_per_day} submissions on benchmark {benchmark.name!r} reached "
            f"({used} today; failed ones don't count); it resets at {reset.strftime('%Y-%m-%dT%H:%M:%SZ')}",
            retry_after=max(1, int((reset - now).total_seconds())),
        )
    in_flight = session.scalar(
        select(func.count(Submission.id)).where(
            Submission.owner_id == user.id, Submission.status.in_(sorted(ACTIVE_STATUSES))
        )
    ) or 0
    if in_flight >= settings.max_in_flight:
        raise QuotaExceeded(
            f"{in_flight} of your submissions are still being processed (limit {settings.max_in_flight} in flight); "
            "wait until one finishes",
            retry_after=60,
        )


def lock_owner(session: Session, user_id: int) -> None:
    """Serialise the quota's count-then-insert per user for the rest of the transaction.

    Call as the FIRST statement of a transaction: a no-op UPDATE of the user's row takes a row lock
    on PostgreSQL and the database write lock on SQLite (waiting up to the busy timeout), so two
    uploads of one user can never both count before either inserts.
    """
    session.execute(update(User).where(User.id == user_id).values(id=User.id)
                    .execution_options(synchronize_session=False))


def find_duplicate_of_owner(session: Session, user: User, benchmark: Benchmark, camera: str, sha256: str) -> Submission | None:
    """The user's own live (not failed/cancelled) submission of the same archive, if any."""
    return session.scalar(
        select(Submission).where(
            Submission.owner_id == user.id, Submission.benchmark_id == benchmark.id, Submission.camera == camera,
            Submission.sha256 == sha256, Submission.status.not_in(["failed", "cancelled"]),
        ).order_by(Submission.id).limit(1)
    )


def find_reusable(session: Session, user: User, benchmark: Benchmark, camera: str, sha256: str) -> Submission | None:
    """A finished evaluation of the same archive on the same benchmark, camera and ground truth that
    ``user`` could see anyway: their own, or public; never an admin-hidden one (so reuse neither
    reveals a private id nor brings a hidden result back under a new owner)."""
    return session.scalar(
        select(Submission).where(
            Submission.benchmark_id == benchmark.id, Submission.camera == camera, Submission.sha256 == sha256,
            Submission.status == "finished", Submission.gt_sha256 == benchmark.gt_sha256,
            Submission.hidden.is_(False), or_(Submission.owner_id == user.id, Submission.is_public.is_(True)),
        ).order_by(Submission.finished_at.desc(), Submission.id.desc()).limit(1)
    )


def copy_results(session: Session, source: Submission, target: Submission) -> None:
    """Copy the source's current-run scene and split results to ``target`` (its run)."""
    for sr in session.scalars(select(SceneResult).where(
            SceneResult.submission_id == source.id, SceneResult.run == source.run)):
        session.add(SceneResult(
            submission_id=target.id, run=target.run, scene_id=sr.scene_id, split=sr.split,
            evaluator_version=sr.evaluator_version, res=sr.res, metrics=sr.metrics, breakdown=sr.breakdown,
        ))
    for pr in session.scalars(select(SplitResult).where(
            SplitResult.submission_id == source.id, SplitResult.run == source.run)):
        session.add(SplitResult(
            submission_id=target.id, run=target.run, split=pr.split, evaluator_version=pr.evaluator_version,
            metrics=pr.metrics, ci=pr.ci, curve=pr.curve, failures=pr.failures, n_scenes=pr.n_scenes,
        ))
    target.summary = source.summary
    target.evaluator_version = source.evaluator_version
    target.protocol_id = source.protocol_id
    target.gt_sha256 = source.gt_sha256
    target.validation_report = source.validation_report
    target.progress_done = source.progress_done
    target.progress_total = source.progress_total


def _progress(sub: Submission) -> dict[str, int]:
    return {"done": sub.progress_done, "total": sub.progress_total}


def visible_reuse_source(sub: Submission, user: User | None) -> int | None:
    """``sub.reused_from_id`` if ``user`` may see that submission now, else None (never leaked)."""
    if sub.reused_from_id is None:
        return None
    source = sub.reused_from
    return sub.reused_from_id if source is not None and access.can_view(source, user) else None


def brief(sub: Submission, user: User | None = None) -> dict[str, Any]:
    """List-view JSON of a submission as ``user`` may see it."""
    return {
        "id": sub.id, "status": sub.status, "status_reason": sub.status_reason, "progress": _progress(sub),
        "benchmark": sub.benchmark.name, "camera": sub.camera, "owner": sub.owner.name,
        "method_name": sub.method_name, "is_public": sub.is_public, "is_baseline": sub.is_baseline,
        "hidden": sub.hidden, "run": sub.run, "submitted_at": sub.submitted_at, "finished_at": sub.finished_at,
        "reused_from": visible_reuse_source(sub, user), "summary": summary_of(sub),
    }


def summary_of(sub: Submission) -> dict[str, Any] | None:
    """The stored list-view summary (:meth:`evaluator.results.Results.brief`) of the latest run,
    or None (not finished, or a summary stored in the layout used before ``Results``)."""
    if not sub.summary:
        return None
    try:
        return Results.model_validate(sub.summary).model_dump(mode="json")
    except ValidationError:
        return None


def results_of(session: Session, sub: Submission, with_scenes: bool) -> dict[str, Any] | None:
    """The current run's :class:`evaluator.results.Results` (JSON) read back from the worker's
    ``SplitResult``/``SceneResult`` rows (``scenes`` None unless ``with_scenes``), or None."""
    rows = session.scalars(select(SplitResult).where(
        SplitResult.submission_id == sub.id, SplitResult.run == sub.run).order_by(SplitResult.id)).all()
    by_split = {r.split: r for r in rows}
    splits = {
        name: SplitResults(metrics=r.metrics, ci=r.ci, curve=r.curve, failures=r.failures or {}, n_scenes=r.n_scenes)
        for name in split_order(list(by_split)) for r in [by_split[name]]
    }
    scenes = None
    if with_scenes:
        found = session.execute(
            select(SceneResult.scene_id, SceneResult.split, SceneResult.metrics, SceneResult.breakdown)
            .where(SceneResult.submission_id == sub.id, SceneResult.run == sub.run).order_by(SceneResult.scene_id)
        ).all()
        scenes = [SceneResults(scene_id=sid, split=split, metrics=metrics, failures=(breakdown or {}).get("failures"))
                  for sid, split, metrics, breakdown in found]
    if not splits and not scenes:
        return None
    version = next((r.evaluator_version for r in rows), None) or sub.evaluator_version
    return Results(
        protocol_id=sub.protocol_id or PROTOCOL_ID, evaluator_version=version,
        benchmark=sub.benchmark.name, camera=sub.camera, gt_sha256=sub.gt_sha256, run=sub.run,
        splits=splits, scenes=scenes,
    ).model_dump(mode="json")


def detail(session: Session, sub: Submission, user: User | None) -> dict[str, Any]:
    """Full JSON of one submission as ``user`` may see it (per-suction outcomes never included)."""
    events = session.scalars(
        select(SubmissionEvent).where(SubmissionEvent.submission_id == sub.id).order_by(SubmissionEvent.id)
    ).all()
    out = brief(sub, user)
    out.update({
        "splits": list(sub.splits), "description": sub.description, "paper_url": sub.paper_url,
        "code_url": sub.code_url, "sha256": sub.sha256, "size_bytes": sub.size_bytes,
        "validating_at": sub.validating_at, "queued_at": sub.queued_at, "started_at": sub.started_at,
        "updated_at": sub.updated_at, "evaluator_version": sub.evaluator_version,
        "protocol_id": sub.protocol_id, "gt_sha256": sub.gt_sha256,
        "events": [{"run": e.run, "from_status": e.from_status, "to_status": e.to_status, "reason": e.reason,
                    "at": e.at} for e in events],
        "validation_report": sub.validation_report if access.can_see_report(sub, user) else None,
        "results": results_of(session, sub, access.can_see_scenes(sub.benchmark, user)),
    })
    return out
