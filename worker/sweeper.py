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

    sweep(get_settings(), enqueue=lambda sid, run: tasks.process_submission.delay(sid, run),
          enqueue_step=tasks.enqueue_step, broker_marker=tasks._broker_marker)


def _loop(interval: float, stop: threading.Event) -> None:
    while True:
        try:
            sweep_once()
        except Exception as exc:  # noqa: BLE001 - database or broker away: try again next time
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
