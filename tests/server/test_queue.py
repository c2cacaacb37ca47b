"""The enqueuer sends task NAME ``suctionboard.process_submission`` with ``[id, run]`` to the broker."""

from __future__ import annotations

from kombu import Connection

from server.queue import PROCESS_TASK, enqueue_submission, revoke_submission, task_id
from server.settings import Settings
from tests.fixtures.services import free_port


def test_enqueue_sends_named_task_with_args(tmp_path) -> None:  # type: ignore[no-untyped-def]
    settings = Settings(data_dir=tmp_path, broker_url="memory://")
    enqueue_submission(7, 3, settings)
    with Connection("memory://") as conn:
        q = conn.SimpleQueue("celery")
        msg = q.get(timeout=5)
        assert msg.headers["task"] == PROCESS_TASK == "suctionboard.process_submission"
        assert msg.headers["id"] == task_id(7, 3) == "submission-7-run-3"
        args, kwargs, _embed = msg.payload
        assert (args, kwargs) == ([7, 3], {})
        msg.ack()
        q.close()


def test_revoke_broadcasts_the_runs_task_id_to_the_workers(redis_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    """On a real redis broker: the revoke is the Celery broadcast every worker obeys (``celery.pidbox``
    fanout, method ``revoke``) naming exactly this run's task id; an unreachable broker gives False."""

    from kombu import Connection as Conn, Consumer, Exchange, Queue

    settings = Settings(data_dir=tmp_path, broker_url=redis_url)
    got: list[dict] = []  # type: ignore[type-arg]
    with Conn(redis_url) as conn:
        queue = Queue("test-pidbox", Exchange("celery.pidbox", type="fanout"), auto_delete=True, exclusive=True)
        with Consumer(conn, [queue], callbacks=[lambda body, msg: (got.append(body), msg.ack())], accept=["json"]):
            try:  # subscribe before the broadcast (a fanout reaches only present listeners)
                conn.drain_events(timeout=0.3)
            except TimeoutError:
                pass
            assert revoke_submission(7, 3, settings) is True
            for _ in range(20):
                if got:
                    break
                try:
                    conn.drain_events(timeout=0.5)
                except TimeoutError:
                    pass
    assert len(got) == 1, got
    assert got[0]["method"] == "revoke" and got[0]["arguments"]["task_id"] == "submission-7-run-3"
    dead = Settings(data_dir=tmp_path, broker_url=f"redis://127.0.0.1:{free_port()}/0")  # nothing listens there
    assert revoke_submission(7, 3, dead) is False  # best effort: reported, never raised


def test_settings_env_prefix_and_derived_paths(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("SUCTIONBOARD_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("SUCTIONBOARD_QUOTA_PER_DAY", "4")
    monkeypatch.setenv("SUCTIONBOARD_BROKER_URL", "sqla+sqlite:///" + str(tmp_path / "broker.db"))
    s = Settings()
    assert s.database_url == f"sqlite:///{tmp_path / 'd' / 'suctionboard.db'}"
    assert s.archives_dir == tmp_path / "d" / "archives" and s.quota_per_day == 4
    assert s.broker_url.startswith("sqla+sqlite:///")
