"""Celery configuration and the ``suctionboard worker`` command line."""

from __future__ import annotations

import argparse
from pathlib import Path

from server.settings import Settings
from worker.app import PROCESS_TASK, celery_config, make_celery, visibility_timeout
from worker.cli import build_argv, register


def test_reliability_settings_come_from_the_server_settings(tmp_path: Path) -> None:
    s = Settings(data_dir=tmp_path, broker_url="redis://127.0.0.1:1/0", task_soft_time_limit=11,
                 task_time_limit=22, reaper_interval=7)
    conf = celery_config(s)
    assert (conf["task_soft_time_limit"], conf["task_time_limit"]) == (11, 22)
    assert conf["broker_transport_options"]["visibility_timeout"] == visibility_timeout(s) > 22
    assert conf["beat_schedule"]["suctionboard-reaper"]["schedule"] == 7.0
    assert conf["broker_url"] == "redis://127.0.0.1:1/0" and conf["task_ignore_result"]


def test_sqlalchemy_broker_has_no_redis_options(tmp_path: Path) -> None:
    s = Settings(data_dir=tmp_path, broker_url=f"sqla+sqlite:///{tmp_path}/b.sqlite")
    assert celery_config(s)["broker_transport_options"] == {}


def test_tasks_are_registered_under_the_contract_names(tmp_path: Path) -> None:
    import worker.tasks  # noqa: F401 -- imported for its side effect: registering the tasks

    from worker.app import app

    assert {PROCESS_TASK, "suctionboard.score_scene", "suctionboard.aggregate", "suctionboard.reap"} <= set(app.tasks)
    assert make_celery(Settings(data_dir=tmp_path)).conf.task_acks_late


def test_worker_subcommand_options() -> None:
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["worker", "--concurrency", "3", "--beat"])
    argv = build_argv(args)
    assert argv[0] == "worker" and "--concurrency=3" in argv and "--beat" in argv
    assert callable(args.func)
    assert "--beat" not in build_argv(parser.parse_args(["worker"]))
