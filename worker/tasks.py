"""Celery tasks: ``process_submission`` -> ``score_scene`` × S -> ``aggregate`` (+ the periodic reaper).

Task names are the contract with ``server/queue.py`` (which enqueues by NAME). Each task wraps a
step of ``worker.pipeline``: transient database/broker errors are retried with exponential
backoff; a :class:`~worker.pipeline.PermanentFailure` or any unexpected error fails the
submission with a stated reason; a cancelled or superseded run makes the task return quietly.
"""

from __future__ import annotations

import logging
from typing import Any

from celery import group
from celery.exceptions import SoftTimeLimitExceeded

from server.settings import get_settings
from worker import pipeline
from worker.app import AGGREGATE_TASK, PROCESS_TASK, REAP_TASK, SCENE_TASK, app
from worker.errors import TRANSIENT_ERRORS

log = logging.getLogger(__name__)

RETRY_OPTIONS: dict[str, Any] = {
    "autoretry_for": TRANSIENT_ERRORS,
    "retry_backoff": 1,  # 1 s, 2 s, 4 s, ... (with jitter)
    "retry_backoff_max": 60,
    "retry_jitter": True,
    "max_retries": 8,
}


def _guard(submission_id: int, run: int, what: str, fn: Any, *args: Any) -> Any:
    """Run a pipeline step; turn permanent errors and time-outs into a failed submission."""
    settings = get_settings()
    try:
        return fn(settings, submission_id, run, *args)
    except pipeline.Stop:
        log.info("submission %s run %s: %s stopped (cancelled or superseded)", submission_id, run, what)
        return None
    except TRANSIENT_ERRORS:
        raise  # retried by Celery
    except pipeline.PermanentFailure as exc:
        pipeline.fail(settings, submission_id, run, str(exc))
        return None
    except SoftTimeLimitExceeded:
        pipeline.fail(settings, submission_id, run,
                      f"{what} exceeded the soft time limit of {settings.task_soft_time_limit} s")
        return None
    except Exception as exc:  # noqa: BLE001 - never leave a submission stuck on a bug
        log.exception("submission %s run %s: %s crashed", submission_id, run, what)
        pipeline.fail(settings, submission_id, run, f"{what} failed unexpectedly: {type(exc).__name__}: {exc}")
        return None


@app.task(name=PROCESS_TASK, **RETRY_OPTIONS)
def process_submission(submission_id: int, run: int) -> None:
    """Validate a stored submission, then fan out one ``score_scene`` task per scene still missing."""
    plan = _guard(submission_id, run, "validation", pipeline.prepare)
    if plan is None:
        return
    if plan.scenes:
        group(score_scene.si(submission_id, run, scene_id) for scene_id in plan.scenes).apply_async()
    if plan.aggregate:
        aggregate.delay(submission_id, run)


@app.task(name=SCENE_TASK, **RETRY_OPTIONS)
def score_scene(submission_id: int, run: int, scene_id: int) -> None:
    """Score one scene; the task that completes the last scene triggers the aggregate."""
    complete = _guard(submission_id, run, f"scene {scene_id}", pipeline.score, scene_id)
    if complete:
        aggregate.delay(submission_id, run)


@app.task(name=AGGREGATE_TASK, **RETRY_OPTIONS)
def aggregate(submission_id: int, run: int) -> None:
    """Per-split metrics, bootstrap CIs and curves; the submission becomes ``finished``."""
    _guard(submission_id, run, "aggregation", pipeline.finish)


@app.task(name=REAP_TASK, ignore_result=True)
def reap() -> None:
    """Periodic: re-queue, finish or fail submissions stuck beyond ``stuck_after_seconds``."""
    from worker.reaper import reap_stuck

    reap_stuck(get_settings(), enqueue=lambda sid, run: process_submission.delay(sid, run))
