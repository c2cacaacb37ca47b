"""The enqueuer sends task NAME ``suctionboard.process_submission`` with ``[id, run]`` to the broker."""

from __future__ import annotations

from kombu import Connection

from server.queue import PROCESS_TASK, enqueue_submission, revoke_submission, task_id
from server.settings import Settings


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
    assert revoke_submission(7, 3, settings) in (True, False)  # best effort, never raises


def test_settings_env_prefix_and_derived_paths(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("SUCTIONBOARD_DATA_DIR", str(tmp_path / "d"))
    monkeypatch.setenv("SUCTIONBOARD_QUOTA_PER_DAY", "4")
    monkeypatch.setenv("SUCTIONBOARD_BROKER_URL", "sqla+sqlite:///" + str(tmp_path / "broker.db"))
    s = Settings()
    assert s.database_url == f"sqlite:///{tmp_path / 'd' / 'suctionboard.db'}"
    assert s.archives_dir == tmp_path / "d" / "archives" and s.quota_per_day == 4
    assert s.broker_url.startswith("sqla+sqlite:///")
    assert (s.max_upload_bytes, s.max_archive_members, s.max_in_flight, s.max_rows_per_view) == (2 * 1024**3, 300_000, 3, 4096)
