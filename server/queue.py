"""Hand submissions to the worker by Celery task NAME (the server never imports ``worker``).

``enqueue_submission(id, run)`` sends ``suctionboard.process_submission`` with args ``[id, run]``
to the broker in the settings; the task id is ``submission-<id>-run-<run>`` so it can be revoked.
Every route that enqueues goes through :func:`enqueue_or_fail`: broker down -> the submission is
``failed`` with the reason and the route answers 503.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

from server.settings import Settings, get_settings

#: Celery task names: defined HERE only (the worker registers its tasks under these names,
#: ``worker/app.py`` and ``worker/view3d.py`` import them; the server and the web layer send by name)
PROCESS_TASK = "suctionboard.process_submission"
SCENE_TASK = "suctionboard.score_scene"
AGGREGATE_TASK = "suctionboard.aggregate"
REAP_TASK = "suctionboard.reap"
VIEW_TASK = "suctionboard.view_outcomes"

Enqueuer = Callable[[int, int], None]

log = logging.getLogger(__name__)

_clients: dict[tuple[str, str | None], Any] = {}
_lock = threading.Lock()


def task_id(submission_id: int, run: int) -> str:
    """Deterministic Celery task id of a submission run."""
    return f"submission-{submission_id}-run-{run}"


def celery_client(settings: Settings | None = None) -> Any:
    """Module-level, lazily built ``celery.Celery`` client for the settings' broker."""
    settings = settings or get_settings()
    key = (settings.broker_url, settings.result_backend)
    with _lock:
        client = _clients.get(key)
        if client is None:
            from celery import Celery

            client = Celery("suctionboard-server", broker=settings.broker_url, backend=settings.result_backend)
            client.conf.broker_connection_retry_on_startup = False
            client.conf.broker_connection_max_retries = 2
            client.conf.task_default_queue = "celery"
            _clients[key] = client
        return client


def enqueue_submission(submission_id: int, run: int, settings: Settings | None = None) -> None:
    """Send ``suctionboard.process_submission(submission_id, run)`` to the broker."""
    celery_client(settings).send_task(
        PROCESS_TASK, args=[submission_id, run], task_id=task_id(submission_id, run),
        retry=True, retry_policy={"max_retries": 2, "interval_start": 0.2, "interval_step": 0.5},
    )


def revoke_submission(submission_id: int, run: int, settings: Settings | None = None) -> bool:
    """Best-effort revoke of a queued run (the worker also checks the status); False on broker errors."""
    try:
        celery_client(settings).control.revoke(task_id(submission_id, run))
        return True
    except Exception:  # noqa: BLE001 -- best effort; the worker re-checks status before doing work
        return False


def make_enqueuer(settings: Settings) -> Enqueuer:
    """The default enqueuer bound to ``settings`` (the API's dependency; tests may replace it)."""
    return lambda submission_id, run: enqueue_submission(submission_id, run, settings)


def enqueue_or_fail(session: Any, submissions: list[Any], enqueue: Enqueuer) -> str | None:
    """THE enqueue guard of upload, rerun and bulk rerun: hand each submission's current run to
    the queue (their state already committed). If the broker refuses, that submission and every
    one not yet sent are moved to ``failed`` with the reason (committed; an admin can rerun them)
    and the reason is returned, for a 503; None when every one was sent."""
    from server.states import transition

    for i, sub in enumerate(submissions):
        try:
            enqueue(sub.id, sub.run)
        except Exception as exc:  # noqa: BLE001 -- any broker error: fail visibly instead of waiting forever
            reason = f"could not hand the submission to the worker queue (broker unavailable): {type(exc).__name__}: {exc}"
            log.error("enqueue of submission %s run %s failed: %s", sub.id, sub.run, exc)
            for left in submissions[i:]:
                transition(session, left, "failed", reason[:2000])
            session.commit()
            return reason
    return None


def unavailable_detail(submission_ids: list[int], reason: str) -> str:
    """The 503 message naming the failed submissions."""
    ids = ", ".join(str(i) for i in submission_ids)
    return f"submission(s) {ids} stored but the evaluation queue is unavailable; marked failed (an admin can rerun them): {reason}"
