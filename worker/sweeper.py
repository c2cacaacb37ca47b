"""The periodic sweep as a thread of the beat process (``--beat`` or ``celery beat``).

The beat also sends ``suctionboard.reap`` through the queue, but a queued reap waits behind the
scoring tasks when every worker process is busy — exactly when a lost worker must be noticed.
So the process that runs beat also sweeps by itself, every ``reaper_interval`` s, whatever the
queue holds: expired leases, a lost aggregate, a broker that lost its data, stuck submissions
(:func:`worker.reaper.sweep`). Two sweepers (two beats, or the thread and a queued reap) are
harmless: every re-queue is claimed by a conditional UPDATE, and every step is idempotent.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

log = logging.getLogger(__name__)

_started: list[threading.Thread] = []


def sweep_once() -> None:
    """One sweep pass with the process's settings, sending tasks through ``worker.tasks``."""
    from server.settings import get_settings
    from worker import tasks
    from worker.reaper import sweep

    settings = get_settings()
    try:
        sweep(settings, enqueue=lambda sid, run: tasks.process_submission.delay(sid, run),
              enqueue_step=tasks.enqueue_step, broker_marker=tasks._broker_marker)
    finally:
        sweep_view_stores(settings)


def sweep_view_stores(settings: Any) -> int:
    """Remove orphan view stores (:func:`worker.view_store.sweep`): of submissions gone, of runs
    that are not their submission's live run (terminal, superseded), older than a day. Returns
    how many folders were removed; a database hiccup is logged and retried at the next sweep."""
    from sqlalchemy import select

    from server.db import session_scope
    from server.models import TERMINAL_STATUSES, Submission
    from worker import view_store

    def live_runs(ids: Any) -> dict[int, int]:
        ids, out = list(ids), {}
        with session_scope(settings) as s:
            for i in range(0, len(ids), 500):
                rows = s.execute(select(Submission.id, Submission.run).where(
                    Submission.id.in_(ids[i:i + 500]), Submission.status.not_in(list(TERMINAL_STATUSES)))).all()
                out.update({int(sid): int(run) for sid, run in rows})
        return out

    try:
        removed = view_store.sweep(view_store.store_root(settings.archives_dir), live_runs)
    except Exception as exc:  # noqa: BLE001 -- database away or a folder vanished meanwhile: next time
        log.warning("view store sweep failed: %s", str(exc).splitlines()[0][:300])
        return 0
    if removed:
        log.info("view store sweep removed %d orphan folder(s)", len(removed))
    return len(removed)


def _loop(interval: float, stop: threading.Event) -> None:
    while True:
        try:
            sweep_once()
        except Exception as exc:  # noqa: BLE001 -- database or broker away: try again next time
            log.warning("sweep failed (next try in %.0f s): %s", interval, str(exc).splitlines()[0][:300])
        if stop.wait(interval):
            return


def start(interval: float, stop: threading.Event | None = None) -> threading.Thread:
    """Start the sweeper thread (once per process); the first pass runs at once."""
    if _started and _started[0].is_alive():
        return _started[0]
    from server import db

    db.dispose_engines(close=False)  # connections inherited from a fork are not ours
    thread = threading.Thread(target=_loop, args=(interval, stop or threading.Event()),
                              name="suctionboard-sweeper", daemon=True)
    thread.start()
    _started[:] = [thread]
    log.info("sweeper thread started (every %.0f s)", interval)
    return thread


def on_beat_init(**_: Any) -> None:
    """``celery.signals.beat_init`` handler."""
    from server.settings import get_settings

    start(float(get_settings().reaper_interval))
