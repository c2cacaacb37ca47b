"""The Celery application, configured from the server's ``Settings``.

``celery -A worker.app worker`` and ``suctionboard worker`` both use the module-level ``app``.
Reliability settings: late acks, re-delivery when a worker process dies, prefetch of one task,
soft/hard time limits per task, endless broker reconnection, and a beat schedule for the reaper;
the process running beat also runs the sweep in a thread of its own (``worker/sweeper.py``).
No result backend is needed: the database holds every state and result.
"""

from __future__ import annotations

from typing import Any

from celery import Celery
from celery.signals import beat_init, worker_process_init

from server.queue import AGGREGATE_TASK, PROCESS_TASK, REAP_TASK, SCENE_TASK  # noqa: F401 -- names: server/queue.py
from server.settings import Settings, get_settings

#: seconds added to the hard time limit to get the Redis visibility timeout (an unacked message
#: of a dead worker is re-delivered after this long; it must exceed the longest task)
VISIBILITY_MARGIN_S = 60


def visibility_timeout(settings: Settings) -> int:
    """Redis visibility timeout in seconds (``broker_visibility_timeout`` if the settings have it)."""
    explicit = settings.broker_visibility_timeout
    if explicit:
        return int(explicit)
    return int(settings.task_time_limit) + VISIBILITY_MARGIN_S


def celery_config(settings: Settings) -> dict[str, Any]:
    """The Celery configuration mapping for ``settings``."""
    transport_options: dict[str, Any] = {}
    if settings.broker_url.startswith(("redis://", "rediss://", "unix://")):
        transport_options = {
            "visibility_timeout": visibility_timeout(settings),
            "socket_timeout": 30,
            "socket_connect_timeout": 10,
            "retry_on_timeout": True,
        }
    return {
        "broker_url": settings.broker_url,
        "result_backend": settings.result_backend,
        "task_ignore_result": True,
        "task_acks_late": True,
        "task_reject_on_worker_lost": True,
        "task_acks_on_failure_or_timeout": True,
        "worker_prefetch_multiplier": 1,
        "task_soft_time_limit": settings.task_soft_time_limit,
        "task_time_limit": settings.task_time_limit,
        "broker_connection_retry_on_startup": True,
        "broker_connection_max_retries": None,  # reconnect forever (redis restarts)
        "broker_transport_options": transport_options,
        "worker_cancel_long_running_tasks_on_connection_loss": False,
        "task_serializer": "json",
        "accept_content": ["json"],
        "worker_hijack_root_logger": False,
        "worker_send_task_events": False,
        "beat_schedule": {
            "suctionboard-reaper": {
                "task": REAP_TASK, "schedule": float(settings.reaper_interval),
                # a reap that could not start before the next one is due is dropped, not piled up
                "options": {"expires": float(settings.reaper_interval)},
            },
        },
        "beat_schedule_filename": str((settings.data_dir / "celerybeat-schedule").resolve()),
        "timezone": "UTC",
        "enable_utc": True,
    }


def make_celery(settings: Settings | None = None) -> Celery:
    """A Celery app for ``settings`` (default: the environment's settings) with the tasks registered."""
    settings = settings or get_settings()
    celery_app = Celery("suctionboard")
    celery_app.conf.update(celery_config(settings))
    celery_app.conf.include = ["worker.tasks", "worker.view3d"]
    return celery_app


@worker_process_init.connect
def _reset_db_after_fork(**_: Any) -> None:
    """Forked pool processes must not share the parent's database connections."""
    from server import db

    db.dispose_engines(close=False)


app: Celery = make_celery()


@beat_init.connect
def _start_sweeper(**kwargs: Any) -> None:
    """The process running beat also sweeps by itself (``worker/sweeper.py``)."""
    from worker import sweeper

    sweeper.on_beat_init(**kwargs)
