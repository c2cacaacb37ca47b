"""End to end: real ``redis-server``, real worker processes, SQLite and PostgreSQL, the server's
real enqueuer; plus the embedded kombu SQLAlchemy transport over SQLite. The numbers must equal
``evaluator.evaluate.evaluate`` on the same files."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.fixtures.results_schema import assert_valid_results
from tests.fixtures.services import wait_for
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference

pytestmark = pytest.mark.e2e

FINISH_TIMEOUT = 120


def _wait_terminal(settings, sid: int, timeout: float = FINISH_TIMEOUT) -> dict:  # type: ignore[no-untyped-def]
    return wait_for(lambda: (st := helpers.state(settings, sid))["status"] in ("finished", "failed", "cancelled") and st,
                    timeout, 0.3, f"submission {sid} to finish")


def test_upload_through_the_api_two_workers_score_like_evaluate(  # type: ignore[no-untyped-def]
        database_url: str, redis_url: str, service_factory, worker_factory, tiny_zip: Path, reference) -> None:
    from fastapi.testclient import TestClient

    from server.main import create_app

    svc = service_factory(database_url, redis_url)
    worker_factory(svc.env, concurrency=2, beat=True)
    token = helpers.api_token(svc.settings)
    with TestClient(create_app(svc.settings, include_web=False)) as client:
        r = client.post("/api/v1/submissions", headers={"Authorization": f"Bearer {token}"},
                        files={"file": ("normal-std.zip", tiny_zip.read_bytes(), "application/zip")},
                        data={"benchmark": "tiny", "camera": "realsense", "method_name": "Normal-STD"})
        assert r.status_code == 202, r.text
        sid = r.json()["id"]
        body = wait_for(lambda: (b := client.get(f"/api/v1/submissions/{sid}",
                                                 headers={"Authorization": f"Bearer {token}"}).json())
                        ["status"] in ("finished", "failed") and b, FINISH_TIMEOUT, 0.5, "the submission to finish")
    assert body["status"] == "finished", body
    assert body["progress"] == {"done": len(reference["scene_ids"]), "total": len(reference["scene_ids"])}
    assert_finished_like_reference(svc.settings, sid, reference)
    assert_valid_results(body["results"])  # the worker's results, as the API serves them
    api_all = body["results"]["splits"]["all"]["metrics"]  # the owner sees the hidden scenes' metrics rounded
    for name, value in reference["summary"]["splits"]["all"]["metrics"].items():
        assert api_all[name] == round(value, svc.settings.hidden_metric_decimals), name


def test_embedded_sqlalchemy_broker_over_sqlite(sqlite_url: str, service_factory, worker_factory,  # type: ignore[no-untyped-def]
                                                tiny_zip_of, reference_of, tmp_path: Path) -> None:
    reference = reference_of(["test_seen"])
    broker = f"sqla+sqlite:///{tmp_path / 'broker.sqlite'}"
    svc = service_factory(sqlite_url, broker)
    worker_factory(svc.env, concurrency=1)
    sid = svc.submit(tiny_zip_of(["test_seen"]), splits=["test_seen"])
    st = _wait_terminal(svc.settings, sid)
    assert st["status"] == "finished", st
    assert_finished_like_reference(svc.settings, sid, reference)


def test_cancel_mid_run_stops_the_tasks(sqlite_url: str, redis_url: str, service_factory, worker_factory,  # type: ignore[no-untyped-def]
                                        tiny_zip: Path) -> None:
    import time

    from server.db import session_scope
    from server.models import Submission
    from server.queue import revoke_submission
    from server.states import transition
    from tests.worker.conftest import FAULT_WORKER

    svc = service_factory(sqlite_url, redis_url)
    worker = worker_factory({**svc.env, "SB_FAULTS": "hang:score:3"}, concurrency=1, launcher=FAULT_WORKER)
    sid = svc.submit(tiny_zip)
    wait_for(lambda: (svc.tmp / "hang-score.hanging").exists(), 60, 0.1, "the first scene to start")
    with session_scope(svc.settings) as s:  # what POST /submissions/{id}/cancel does
        transition(s, s.get(Submission, sid), "cancelled", "cancelled by the owner")
    revoke_submission(sid, 1, svc.settings)
    # every scene task (the hanging one and the queued ones) must see the status and drop its work
    wait_for(lambda: worker.log_text().count("suctionboard.score_scene[") >= 2 * 3, 60, 0.3, "scene tasks to end")
    time.sleep(0.5)
    st = helpers.state(svc.settings, sid)
    assert st["status"] == "cancelled" and st["scene_rows"] == 0, st
    assert "suctionboard.aggregate[" not in worker.log_text()
    assert "scene 100 stopped (cancelled or superseded)" in worker.log_text() or "stopped (cancelled" in worker.log_text()
