"""Submission bookkeeping used by the API: quota, duplicates, reuse, serialisation, and the
upload's business logic (section "uploads" at the end: the route only translates).

Nothing here scores anything: results are written by the worker (``SceneResult``/``SplitResult``)
and only copied when an identical archive reuses an earlier evaluation.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pydantic import ValidationError
from sqlalchemy import func, or_, select, update
from sqlalchemy.orm import Session, object_session
from starlette.concurrency import run_in_threadpool

from evaluator.protocol import PROTOCOL_ID
from evaluator.results import Results, SceneResults, SplitResults, split_order
from server import access, holdout
from server.disclosure import Policy, disclose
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

if TYPE_CHECKING:
    from server.uploads import ReceivedUpload


class QuotaExceeded(Exception):
    def __init__(self, message: str, retry_after: int | None) -> None:
        super().__init__(message)
        self.message, self.retry_after = message, retry_after


def day_start(now: dt.datetime) -> dt.datetime:
    """Midnight UTC of ``now``'s day (quota window start)."""
    return now.astimezone(dt.UTC).replace(hour=0, minute=0, second=0, microsecond=0)


def check_quota(session: Session, user: User, benchmark: Benchmark, settings: Settings,
                now: dt.datetime | None = None) -> None:
    """Raise ``QuotaExceeded`` if ``user`` used today's quota on ``benchmark`` or has too many in flight.

    Failed submissions count in the daily quota too (a failed one is feedback: the probing budget)
    unless ``settings.quota_counts_failed`` is off; they never count as in flight. Admins are exempt.
    """
    if user.is_admin:
        return
    now = now or utcnow()
    start = day_start(now)
    counted = [Submission.owner_id == user.id, Submission.benchmark_id == benchmark.id, Submission.submitted_at >= start]
    if not settings.quota_counts_failed:
        counted.append(Submission.status != "failed")
    used = session.scalar(select(func.count(Submission.id)).where(*counted)) or 0
    if used >= settings.quota_per_day:
        reset = start + dt.timedelta(days=1)
        which = "failed ones count too" if settings.quota_counts_failed else "failed ones don't count"
        raise QuotaExceeded(
            f"daily quota of {settings.quota_per_day} submissions on benchmark {benchmark.name!r} reached "
            f"({used} today; {which}); it resets at {reset.strftime('%Y-%m-%dT%H:%M:%SZ')}",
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


def policy_for(sub: Submission, user: User | None, settings: Settings | None) -> Policy:
    """What ``user`` may see of ``sub``'s results (:mod:`server.disclosure`)."""
    return Policy.of(sub.benchmark.detail_level, user, settings)


def brief(sub: Submission, user: User | None = None, settings: Settings | None = None) -> dict[str, Any]:
    """List-view JSON of a submission as ``user`` may see it."""
    return {
        "id": sub.id, "status": sub.status, "status_reason": sub.status_reason, "progress": _progress(sub),
        "benchmark": sub.benchmark.name, "camera": sub.camera, "owner": sub.owner.name,
        "method_name": sub.method_name, "is_public": sub.is_public, "is_baseline": sub.is_baseline,
        "hidden": sub.hidden, "run": sub.run, "submitted_at": sub.submitted_at, "finished_at": sub.finished_at,
        "reused_from": visible_reuse_source(sub, user), "summary": summary_of(sub, policy_for(sub, user, settings)),
    }


def summary_of(sub: Submission, policy: Policy) -> dict[str, Any] | None:
    """The stored list-view summary (:meth:`evaluator.results.Results.brief`) of the latest run as
    ``policy`` shows it, or None (not finished, or a summary stored in the layout used before ``Results``)."""
    if not sub.summary:
        return None
    session = object_session(sub) if isinstance(sub, Submission) else None
    if not policy.admin and session is not None and holdout.options_of(session, sub.benchmark) is not None:
        # the stored summary covers every scene: under the hidden-set options it is rebuilt from the rows
        full = results_of(session, sub, policy)
        return None if full is None else Results.model_validate(full).brief()
    try:
        return disclose(Results.model_validate(sub.summary), policy).model_dump(mode="json")
    except ValidationError:
        return None


def results_of(session: Session, sub: Submission, policy: Policy) -> dict[str, Any] | None:
    """The current run's :class:`evaluator.results.Results` (JSON) read back from the worker's
    ``SplitResult``/``SceneResult`` rows, cut to what ``policy`` shows (:func:`server.disclosure.disclose`),
    or None."""
    hold = None if policy.admin else holdout.options_of(session, sub.benchmark)
    with_scenes = policy.shows.scenes or (hold is not None and (hold.private_split or hold.ladder))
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
    results = Results(
        protocol_id=sub.protocol_id or PROTOCOL_ID, evaluator_version=version,
        benchmark=sub.benchmark.name, camera=sub.camera, gt_sha256=sub.gt_sha256, run=sub.run,
        splits=splits, scenes=scenes,
    )
    if hold is not None:
        results = holdout.feedback(session, sub, results, policy.private_fraction, policy.ladder_margin)
    return disclose(results, policy).model_dump(mode="json")


def detail(session: Session, sub: Submission, user: User | None, settings: Settings | None = None) -> dict[str, Any]:
    """Full JSON of one submission as ``user`` may see it (per-suction outcomes never included)."""
    events = session.scalars(
        select(SubmissionEvent).where(SubmissionEvent.submission_id == sub.id).order_by(SubmissionEvent.id)
    ).all()
    out = brief(sub, user, settings)
    out.update({
        "splits": list(sub.splits), "description": sub.description, "paper_url": sub.paper_url,
        "code_url": sub.code_url, "sha256": sub.sha256, "size_bytes": sub.size_bytes,
        "validating_at": sub.validating_at, "queued_at": sub.queued_at, "started_at": sub.started_at,
        "updated_at": sub.updated_at, "evaluator_version": sub.evaluator_version,
        "protocol_id": sub.protocol_id, "gt_sha256": sub.gt_sha256,
        "events": [{"run": e.run, "from_status": e.from_status, "to_status": e.to_status, "reason": e.reason,
                    "at": e.at} for e in events],
        "validation_report": sub.validation_report if access.can_see_report(sub, user) else None,
        "results": results_of(session, sub, policy_for(sub, user, settings)),
    })
    return out


# =============================================================================== uploads
# The upload's business logic (the route ``POST /submissions`` only translates): metadata checks,
# quota, archive checks, duplicates and reuse, the row, the stored archive, the hand-off to the
# queue. The body is streamed by ``server.uploads``; every blocking step (database, archive
# checks, fsync, rename) runs in a worker thread, never on the event loop.

UPLOAD_TRUE_WORDS = frozenset({"1", "true", "yes", "on"})
UPLOAD_FALSE_WORDS = frozenset({"0", "false", "no", "off", ""})
MAX_DESCRIPTION_CHARS = 10_000
#: the headers of an answer sent before the request body was read in full
CLOSE_CONNECTION = {"Connection": "close"}


class UploadRejected(Exception):
    """The upload is refused: HTTP ``status_code``, ``message``, extra response ``headers``."""

    def __init__(self, status_code: int, message: str, headers: dict[str, str] | None = None) -> None:
        super().__init__(message)
        self.status_code, self.message, self.headers = status_code, message, dict(headers or {})


@dataclass
class UploadOutcome:
    """What an accepted upload became: the new row, the evaluation it reused (or None), the
    message for the client, and the broker's refusal (None when queued or reused)."""

    submission: Submission
    reused: Submission | None
    message: str
    refused: str | None = None


def upload_bool(value: str | None, default: bool, name: str) -> bool:
    """A form/query boolean (``true``/``false``, ``1``/``0``, ``yes``/``no``, ``on``/``off``)."""
    if value is None:
        return default
    v = value.strip().lower()
    if v in UPLOAD_TRUE_WORDS:
        return True
    if v in UPLOAD_FALSE_WORDS:
        return False
    raise UploadRejected(422, f"{name}: expected true or false, got {value!r}")


def upload_metadata(session: Session, fields: dict[str, str]) -> dict[str, Any]:
    """Validate the upload's form/query fields: 404 unknown benchmark, 422 bad values."""
    from server.schemas import check_method_name, check_url

    missing = [k for k in ("benchmark", "camera", "method_name") if not (fields.get(k) or "").strip()]
    if missing:
        raise UploadRejected(422, f"missing required field(s): {', '.join(missing)}")
    name = fields["benchmark"].strip()
    bench = session.scalar(select(Benchmark).where(Benchmark.name == name))
    if bench is None:
        raise UploadRejected(404, f"benchmark {name!r} not found")
    camera = fields["camera"].strip()
    if camera not in bench.cameras:
        raise UploadRejected(422, f"camera {camera!r} is not one of {', '.join(bench.cameras)} for benchmark {bench.name!r}")
    try:
        method_name = check_method_name(fields["method_name"])
        paper_url = check_url(fields.get("paper_url"))
        code_url = check_url(fields.get("code_url"))
    except ValueError as exc:
        raise UploadRejected(422, str(exc)) from None
    description = fields.get("description") or ""
    if len(description) > MAX_DESCRIPTION_CHARS:
        raise UploadRejected(422, f"description longer than {MAX_DESCRIPTION_CHARS} characters")
    splits = list(bench.splits)
    if (fields.get("splits") or "").strip():
        wanted = [s.strip() for s in fields["splits"].split(",") if s.strip()]
        unknown = [s for s in wanted if s not in bench.splits]
        if unknown:
            raise UploadRejected(422, f"unknown split(s) {', '.join(unknown)}; benchmark has {', '.join(bench.splits)}")
        splits = [s for s in bench.splits if s in wanted]
    return {"benchmark": bench, "camera": camera, "method_name": method_name, "paper_url": paper_url,
            "code_url": code_url, "description": description, "splits": splits,
            "is_public": upload_bool(fields.get("is_public"), True, "is_public")}


def quota_or_reject(session: Session, user: User, bench: Benchmark, settings: Settings, close: bool = False) -> None:
    """429 with Retry-After when the quota is used; ``close``: the body was not read, close the connection."""
    try:
        check_quota(session, user, bench, settings)
    except QuotaExceeded as exc:
        headers = {"Retry-After": str(exc.retry_after)} if exc.retry_after else {}
        raise UploadRejected(429, exc.message, {**headers, **(CLOSE_CONNECTION if close else {})}) from None


def early_quota_check(session: Session, user: User, benchmark: str | None, settings: Settings) -> None:
    """Refuse before the body is read (connection closed) when the named benchmark's quota is used."""
    if not benchmark:
        return
    bench = session.scalar(select(Benchmark).where(Benchmark.name == benchmark))
    if bench is not None:
        quota_or_reject(session, user, bench, settings, close=True)


def store_archive(upload_path: Path, settings: Settings, sub_id: int, sha256: str, ext: str) -> Path:
    """Move the received archive to ``archives_dir/<id>-<sha16><ext>`` (atomic: same filesystem)."""
    final = settings.archives_dir / f"{sub_id:08d}-{sha256[:16]}{ext}"
    final.parent.mkdir(parents=True, exist_ok=True)
    os.replace(upload_path, final)
    return final


def register_upload(session: Session, user: User, settings: Settings, upload: ReceivedUpload) -> UploadOutcome:
    """Validate metadata, quota, archive and duplicates; insert the row and store the archive (blocking:
    call in a thread). On any error nothing is left behind: the transaction is rolled back and the
    stored archive removed (the caller drops the temporary file)."""
    from server.archive_checks import ArchiveLimits, ArchiveRejected, check_archive
    from server.states import record_created, transition

    final: Path | None = None
    try:
        meta = upload_metadata(session, upload.fields)
        bench = meta["benchmark"]
        quota_or_reject(session, user, bench, settings)  # cheap early refusal, before reading the archive
        limits = ArchiveLimits(settings.max_archive_members, settings.max_uncompressed_bytes,
                               settings.max_compression_ratio)
        try:
            info = check_archive(upload.path, limits)
        except ArchiveRejected as exc:
            raise UploadRejected(exc.status_code, exc.message) from None
        # quota, duplicates and the insert are one transaction serialised per user (no race)
        session.commit()  # end the read transaction: the lock must be the next one's first statement
        lock_owner(session, user.id)
        quota_or_reject(session, user, bench, settings)
        dup = find_duplicate_of_owner(session, user, bench, meta["camera"], upload.sha256)
        if dup is not None:
            raise UploadRejected(409, (
                f"identical archive (sha256 {upload.sha256[:12]}…) already submitted as submission {dup.id} "
                f"({dup.status}) on {bench.name}/{meta['camera']}"))
        reusable = find_reusable(session, user, bench, meta["camera"], upload.sha256)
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
            final = store_archive(upload.path, settings, sub.id, upload.sha256, info.extension)
            sub.archive_path = str(final.resolve())
            message = "accepted; queued for validation and scoring"
        else:
            copy_results(session, reusable, sub)
            transition(session, sub, "finished", f"reused the evaluation of submission {reusable.id} (identical archive)")
            message = f"identical archive already evaluated: reused the evaluation of submission {reusable.id}"
        session.commit()
        return UploadOutcome(sub, reusable, message)
    except BaseException:
        session.rollback()
        if final is not None:
            final.unlink(missing_ok=True)
        raise


async def accept_upload(session: Session, user: User, settings: Settings, enqueue: Callable[[int, int], None],
                        stream: AsyncIterator[bytes], content_type: str | None, content_length: str | None,
                        query_fields: dict[str, str]) -> UploadOutcome:
    """The whole upload: early quota refusal, the streamed body (``server.uploads``), registration
    and, unless an earlier evaluation is reused, the hand-off to the queue (``refused`` set when the
    broker is down: the submission is then failed with the reason, archive kept for a rerun).
    Raises :class:`UploadRejected`; only the body's streaming runs on the event loop."""
    from server.queue import enqueue_or_fail
    from server.uploads import BodyLimits, UploadError, receive_upload

    await run_in_threadpool(early_quota_check, session, user, query_fields.get("benchmark"), settings)
    body_limits = BodyLimits(settings.upload_idle_timeout, settings.upload_max_seconds, settings.upload_min_rate,
                             settings.upload_rate_grace)
    try:
        upload = await receive_upload(stream, content_type, content_length, directory=settings.incoming_dir,
                                      max_bytes=settings.max_upload_bytes, query_fields=query_fields,
                                      body_limits=body_limits)
    except UploadError as exc:  # the rest of the body is not read: the connection is closed
        raise UploadRejected(exc.status_code, exc.message, CLOSE_CONNECTION) from None
    try:
        outcome = await run_in_threadpool(register_upload, session, user, settings, upload)
    finally:
        await run_in_threadpool(upload.discard)  # no-op once renamed
    if outcome.reused is None:
        outcome.refused = await run_in_threadpool(enqueue_or_fail, session, [outcome.submission], enqueue)
    return outcome
