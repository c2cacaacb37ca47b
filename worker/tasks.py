"""Celery tasks: ``process_submission`` -> ``score_scene`` × S -> ``aggregate`` (+ the periodic sweep).

Task names are the contract with ``server/queue.py`` (which enqueues by NAME). Each task wraps a
step of ``worker.pipeline``:

- a transient error (database locked / read-only / restarting, broker away) is retried with
  exponential backoff (1 s doubling to ``transient_retry_max_backoff``, ``transient_max_retries``
  times); if the step's attempt could not be taken back, the retry takes it back first
  (``release``), so a hiccup never counts as a crash;
- a :class:`~worker.errors.PermanentFailure`, a permanent database error (missing table, schema
  mismatch) or any unexpected error fails the submission at once with a stated reason;
- a task that ends its submission as ``failed`` raises :class:`~worker.errors.SubmissionFailed`,
  so Celery records a FAILURE (monitoring sees it); it is acknowledged, never retried, and a
  duplicate message later finds the submission terminal and returns quietly;
- a cancelled or superseded run makes the task return quietly.
"""

from __future__ import annotations

import logging
import random
from typing import Any

from celery import Task, group
from celery.exceptions import SoftTimeLimitExceeded

from server.models import AGGREGATION_STEP, VALIDATION_STEP
from server.settings import Settings, get_settings
from worker import pipeline
from worker.app import AGGREGATE_TASK, PROCESS_TASK, REAP_TASK, SCENE_TASK, app
from worker.errors import SubmissionFailed, TransientStepError, is_permanent_db_error, is_transient

log = logging.getLogger(__name__)

TASK_OPTIONS: dict[str, Any] = {"bind": True, "throws": (SubmissionFailed,), "max_retries": None}


def retry_countdown(settings: Settings, retries: int) -> float:
    """Seconds before transient-error retry number ``retries`` + 1: 1, 2, 4, … capped, with jitter."""
    return min(settings.transient_retry_max_backoff, 2.0 ** retries) * random.uniform(0.5, 1.0)


def _failed(settings: Settings, submission_id: int, run: int, reason: str) -> None:
    """Fail the run with ``reason`` and report the task as failed (unless it was already terminal)."""
    try:
        changed = pipeline.fail(settings, submission_id, run, reason)
    except Exception:  # e.g. the submissions table itself is missing
        log.exception("submission %s run %s: could not record the failure: %s", submission_id, run, reason)
        raise SubmissionFailed(reason) from None
    if changed:
        raise SubmissionFailed(reason)


def _guard(task: Task, submission_id: int, run: int, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """Run a pipeline step; retry transient errors; turn permanent ones into a failed submission."""
    settings = get_settings()
    try:
        return fn(settings, submission_id, run, *args, **kwargs)
    except pipeline.Stop:
        log.info("submission %s run %s: %s stopped (cancelled or superseded)", submission_id, run, what)
        return None
    except SubmissionFailed:
        raise
    except pipeline.PermanentFailure as exc:
        _failed(settings, submission_id, run, str(exc))
        return None
    except SoftTimeLimitExceeded:
        _failed(settings, submission_id, run, f"{what} exceeded the soft time limit of {settings.task_soft_time_limit} s")
        return None
    except Exception as exc:  # never leave a submission stuck on a bug
        if is_transient(exc):
            release = exc.step if isinstance(exc, TransientStepError) else None
            retries = task.request.retries
            if retries >= settings.transient_max_retries:
                _failed(settings, submission_id, run,
                        f"{what}: the database or broker stayed unavailable through {retries} retries: {exc}")
                return None
            log.warning("submission %s run %s: %s hit a transient error (retry %s): %s", submission_id, run,
                        what, retries + 1, str(exc).splitlines()[0][:300])
            new_kwargs = {k: v for k, v in task.request.kwargs.items() if k != "release"}
            if release is not None:
                new_kwargs["release"] = release
            raise task.retry(exc=exc, countdown=retry_countdown(settings, retries), kwargs=new_kwargs,
                             max_retries=None) from None
        if is_permanent_db_error(exc):
            detail = str(getattr(exc, "orig", exc)).splitlines()[0][:500]
            log.error("submission %s run %s: %s: permanent database error: %s", submission_id, run, what, detail)
            _failed(settings, submission_id, run,
                    f"{what}: permanent database error (missing table or schema mismatch?): {type(exc).__name__}: {detail}")
            return None
        log.exception("submission %s run %s: %s crashed", submission_id, run, what)
        _failed(settings, submission_id, run, f"{what} failed unexpectedly: {type(exc).__name__}: {exc}")
        return None


def send_scenes(submission_id: int, run: int, scenes: list[int]) -> None:
    """One ``score_scene`` message per scene."""
    if scenes:
        group(score_scene.si(submission_id, run, scene_id) for scene_id in scenes).apply_async()


@app.task(name=PROCESS_TASK, **TASK_OPTIONS)
def process_submission(self: Task, submission_id: int, run: int, release: int | None = None) -> None:
    """Validate a stored submission, then fan out one ``score_scene`` task per scene still missing."""
    plan = _guard(self, submission_id, run, "validation", pipeline.prepare, release=release)
    if plan is None:
        return
    send_scenes(submission_id, run, plan.scenes)
    if plan.aggregate:
        aggregate.delay(submission_id, run)


@app.task(name=SCENE_TASK, **TASK_OPTIONS)
def score_scene(self: Task, submission_id: int, run: int, scene_id: int, release: int | None = None) -> None:
    """Score one scene; the task that completes the last scene triggers the aggregate."""
    complete = _guard(self, submission_id, run, f"scene {scene_id}", pipeline.score, scene_id, release=release)
    if complete:
        aggregate.delay(submission_id, run)


@app.task(name=AGGREGATE_TASK, **TASK_OPTIONS)
def aggregate(self: Task, submission_id: int, run: int, release: int | None = None) -> None:
    """Per-split metrics, bootstrap CIs and curves; the submission becomes ``finished``."""
    _guard(self, submission_id, run, "aggregation", pipeline.finish, release=release)


def enqueue_step(submission_id: int, run: int, step: int) -> None:
    """Send the task that redoes ``step`` of a run (validation, one scene, or aggregation)."""
    if step == VALIDATION_STEP:
        process_submission.delay(submission_id, run)
    elif step == AGGREGATION_STEP:
        aggregate.delay(submission_id, run)
    else:
        score_scene.delay(submission_id, run, step)


@app.task(name=REAP_TASK, ignore_result=True)
def reap() -> None:
    """Periodic sweep: expired leases, a broker that lost its messages, stuck submissions."""
    from worker.reaper import sweep

    sweep(get_settings(), enqueue=lambda sid, run: process_submission.delay(sid, run),
          enqueue_step=enqueue_step, broker_marker=_broker_marker)


def _broker_marker(token: str) -> bool | None:
    """``SET NX`` a marker key on a Redis broker: True if it was absent (new or wiped broker),
    False if present, None for other transports (their queue lives in a database)."""
    from worker.reaper import BROKER_MARKER_KEY

    with app.connection_for_write() as conn:
        client = getattr(conn.default_channel, "client", None)
        if client is None or not hasattr(client, "set"):
            return None
        return bool(client.set(BROKER_MARKER_KEY, token, nx=True))
