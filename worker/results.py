"""Idempotent database writes of the worker: per-scene and per-split results, submission locking.

Every write is an upsert keyed by a UNIQUE constraint — ``(submission_id, run, scene_id)`` for
``SceneResult`` and ``(submission_id, run, split)`` for ``SplitResult`` — so re-running a task
(re-delivery after a crash, a reaper re-queue, a duplicate message) changes nothing. Older runs
are never touched: a rerun writes rows with the new run number and the old ones stay as history.
"""

from __future__ import annotations

import datetime as dt
import io
from collections.abc import Mapping
from typing import Any

import numpy as np
from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from evaluator.jsonsafe import json_safe
from server.models import SceneAttempt, SceneResult, SplitResult, Submission, utcnow


def encode_res(res: np.ndarray) -> bytes:
    """``np.save`` bytes of a float64 (V, 50, 4) precision array."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(res, dtype=np.float64), allow_pickle=False)
    return buf.getvalue()


def decode_res(blob: bytes) -> np.ndarray:
    """Inverse of :func:`encode_res`: float64 (V, 50, 4)."""
    return np.load(io.BytesIO(blob), allow_pickle=False)


def lock_submission(session: Session, submission_id: int) -> Submission | None:
    """Lock the submission row for the rest of the transaction and return it fresh (None if gone).

    The lock is taken by a first-statement UPDATE of ``heartbeat_at`` (a row lock on PostgreSQL,
    the database write lock on SQLite), so concurrent scene tasks of one submission serialise
    their "count finished scenes / change status" steps, and the heartbeat tells the reaper the
    submission is alive.
    """
    result = session.execute(
        update(Submission).where(Submission.id == submission_id).values(heartbeat_at=utcnow())
        .execution_options(synchronize_session=False)
    )
    if result.rowcount == 0:
        return None
    return session.execute(
        select(Submission).where(Submission.id == submission_id).execution_options(populate_existing=True)
    ).scalar_one()


def attempts_unfinished(session: Session, submission_id: int, run: int, step: int) -> int:
    """Attempts at this step (scene id, or ``VALIDATION_STEP`` / ``AGGREGATION_STEP``) that started
    and never ended (worker deaths)."""
    row = session.get(SceneAttempt, (submission_id, run, step))
    return int(row.unfinished) if row is not None else 0


def begin_attempt(session: Session, submission_id: int, run: int, step: int,
                  lease_until: dt.datetime | None = None, holder: str | None = None) -> None:
    """Count an attempt as started and give it a lease until ``lease_until`` (UTC). Call with the
    submission locked (:func:`lock_submission`): the lock serialises the get-or-create."""
    row = session.get(SceneAttempt, (submission_id, run, step))
    if row is None:
        session.add(SceneAttempt(submission_id=submission_id, run=run, scene_id=step, unfinished=1,
                                 lease_until=lease_until, holder=holder))
    else:
        row.unfinished = int(row.unfinished) + 1
        row.lease_until, row.holder = lease_until, holder


def end_attempt(session: Session, submission_id: int, run: int, step: int) -> None:
    """Take back an attempt that ended in a way the worker saw (never below zero); drops the lease."""
    session.execute(
        update(SceneAttempt)
        .where(SceneAttempt.submission_id == submission_id, SceneAttempt.run == run,
               SceneAttempt.scene_id == step, SceneAttempt.unfinished > 0)
        .values(unfinished=SceneAttempt.unfinished - 1, lease_until=None, updated_at=utcnow())
    )


def renew_lease(session: Session, submission_id: int, run: int, step: int, lease_until: dt.datetime) -> bool:
    """Push a running attempt's lease to ``lease_until``; False if no attempt is open any more."""
    result = session.execute(
        update(SceneAttempt)
        .where(SceneAttempt.submission_id == submission_id, SceneAttempt.run == run,
               SceneAttempt.scene_id == step, SceneAttempt.unfinished > 0)
        .values(lease_until=lease_until)
        .execution_options(synchronize_session=False)
    )
    return bool(result.rowcount)


def expired_leases(session: Session, now: dt.datetime) -> list[tuple[int, int, int]]:
    """(submission, run, step) of open attempts whose lease ran out before ``now``."""
    rows = session.execute(
        select(SceneAttempt.submission_id, SceneAttempt.run, SceneAttempt.scene_id)
        .where(SceneAttempt.unfinished > 0, SceneAttempt.lease_until.is_not(None), SceneAttempt.lease_until < now)
        .order_by(SceneAttempt.submission_id, SceneAttempt.run, SceneAttempt.scene_id)
    ).all()
    return [(int(a), int(b), int(c)) for a, b, c in rows]


def _live_lease(submission_id: int, run: int, now: dt.datetime) -> tuple:
    """The WHERE clauses of this run's open attempts whose lease has not run out at ``now``."""
    return (SceneAttempt.submission_id == submission_id, SceneAttempt.run == run, SceneAttempt.unfinished > 0,
            SceneAttempt.lease_until.is_not(None), SceneAttempt.lease_until >= now)


def live_leases(session: Session, submission_id: int, run: int, now: dt.datetime) -> set[int]:
    """Steps of this run whose attempt holds a lease that has not run out."""
    return {int(step) for step in session.execute(
        select(SceneAttempt.scene_id).where(*_live_lease(submission_id, run, now))
    ).scalars()}


def live_holder(session: Session, submission_id: int, run: int, step: int, now: dt.datetime) -> str | None:
    """``host:pid`` of the process holding this step's open attempt while its lease has not run out
    (``""`` if it recorded none); None when no attempt holds a live lease."""
    row = session.execute(
        select(SceneAttempt.holder).where(SceneAttempt.scene_id == step, *_live_lease(submission_id, run, now))
    ).first()
    return None if row is None else (row[0] or "")


def claim_expired_lease(session: Session, submission_id: int, run: int, step: int, now: dt.datetime) -> bool:
    """Clear an expired lease; True for exactly one caller (two sweepers never both re-queue it)."""
    result = session.execute(
        update(SceneAttempt)
        .where(SceneAttempt.submission_id == submission_id, SceneAttempt.run == run,
               SceneAttempt.scene_id == step, SceneAttempt.unfinished > 0,
               SceneAttempt.lease_until.is_not(None), SceneAttempt.lease_until < now)
        .values(lease_until=None)
        .execution_options(synchronize_session=False)
    )
    return result.rowcount == 1


# the names of the scene-only API (a scene's step is its id)
scene_attempts_unfinished = attempts_unfinished
begin_scene_attempt = begin_attempt
end_scene_attempt = end_attempt


def scene_ids_done(session: Session, submission_id: int, run: int) -> set[int]:
    """Scene ids that already have a result row for this run."""
    rows = session.execute(
        select(SceneResult.scene_id).where(SceneResult.submission_id == submission_id, SceneResult.run == run)
    ).scalars()
    return {int(s) for s in rows}


def count_scene_results(session: Session, submission_id: int, run: int) -> int:
    return int(session.execute(
        select(func.count(SceneResult.id)).where(SceneResult.submission_id == submission_id, SceneResult.run == run)
    ).scalar_one())


def scene_results(session: Session, submission_id: int, run: int) -> list[SceneResult]:
    """This run's scene rows, ordered by scene id."""
    return list(session.execute(
        select(SceneResult).where(SceneResult.submission_id == submission_id, SceneResult.run == run)
        .order_by(SceneResult.scene_id)
    ).scalars())


def _upsert(session: Session, model: type, key: Mapping[str, Any], values: Mapping[str, Any]) -> Any:
    """Insert or update the single ``model`` row with the unique ``key`` columns."""
    stmt = select(model).filter_by(**key)
    row = session.execute(stmt).scalar_one_or_none()
    if row is None:
        try:
            with session.begin_nested():
                row = model(**key, **values)
                session.add(row)
        except IntegrityError:  # inserted concurrently: fall through to update
            row = session.execute(stmt).scalar_one()
        else:
            return row
    for name, value in values.items():
        setattr(row, name, value)
    return row


def upsert_scene_result(session: Session, *, submission_id: int, run: int, scene_id: int, split: str,
                        evaluator_version: str, res: np.ndarray, metrics: Mapping[str, float],
                        breakdown: Mapping[str, Any] | None) -> SceneResult:
    """Write one scene's result (``res`` float64 (V, 50, 4)); the same call twice leaves one row."""
    return _upsert(
        session, SceneResult,
        {"submission_id": submission_id, "run": run, "scene_id": int(scene_id)},
        {"split": split, "evaluator_version": evaluator_version, "res": encode_res(res),
         "metrics": json_safe(metrics),
         "breakdown": json_safe(breakdown) if breakdown is not None else None},
    )


def upsert_split_result(session: Session, *, submission_id: int, run: int, split: str, evaluator_version: str,
                        metrics: Mapping[str, float | None], ci: Mapping[str, list[float | None]] | None,
                        curve: list[list[float | None]] | None, failures: Mapping[str, int] | None,
                        n_scenes: int) -> SplitResult:
    """Write one split's aggregate (``split`` in ``server.models.RESULT_SPLITS``): the fields of an
    :class:`evaluator.results.SplitResults` (undefined values stored as null)."""
    return _upsert(
        session, SplitResult,
        {"submission_id": submission_id, "run": run, "split": split},
        {"evaluator_version": evaluator_version, "metrics": json_safe(metrics),
         "ci": json_safe(ci) if ci is not None else None,
         "curve": json_safe(curve) if curve is not None else None,
         "failures": json_safe(failures) if failures is not None else None,
         "n_scenes": int(n_scenes)},
    )
