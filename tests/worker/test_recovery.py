"""Recovery pieces in isolation (real databases, SQLite and PostgreSQL; no worker processes):
error classification, attempt leases and the sweep (a duplicate sweeper re-queues once), database
hiccups never counted as crashes, permanent errors failing at once, validation attempts counted,
the one enqueue guard (503 + failed), the client's retries, and the sweep in every shipped setup."""

from __future__ import annotations

import datetime as dt
import os
import socket
import sqlite3
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import InternalError, OperationalError, ProgrammingError

from server.db import session_scope
from server.models import VALIDATION_STEP, SceneAttempt, Submission, utcnow
from tests.fixtures.services import free_port
from tests.server.helpers import BENCH, Env, env, fake_finish, zip_archive  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference
from worker import pipeline, reaper, results, tasks
from worker.errors import SubmissionFailed, TransientStepError, is_permanent_db_error, is_transient

REPO = Path(__file__).resolve().parents[2]


class _PgOrig(Exception):
    def __init__(self, code: str) -> None:
        super().__init__(f"pg error {code}")
        self.pgcode = code


@pytest.mark.parametrize(("exc", "transient"), [
    (OperationalError("UPDATE x", {}, sqlite3.OperationalError("database is locked")), True),
    (OperationalError("UPDATE x", {}, sqlite3.OperationalError("attempt to write a readonly database")), True),
    (OperationalError("SELECT x", {}, sqlite3.OperationalError("no such table: scene_attempts")), False),
    (OperationalError("INSERT x", {}, sqlite3.OperationalError("table scene_attempts has no column named lease_until")), False),
    (InternalError("UPDATE x", {}, _PgOrig("25006")), True),  # read-only transaction
    (OperationalError("UPDATE x", {}, _PgOrig("57P01")), True),  # terminated by the administrator
    (OperationalError("UPDATE x", {}, _PgOrig("40P01")), True),  # deadlock
    (ProgrammingError("SELECT x", {}, _PgOrig("42P01")), False),  # undefined table
    (ProgrammingError("SELECT x", {}, _PgOrig("42703")), False),  # undefined column
    (ConnectionRefusedError("broker"), True),
    (ValueError("a bug"), False),
])
def test_transient_and_permanent_errors_are_told_apart(exc: BaseException, transient: bool) -> None:
    assert is_transient(exc) is transient
    assert is_permanent_db_error(exc) is (not transient and hasattr(exc, "orig"))


@pytest.fixture
def svc(service_factory, database_url: str):  # type: ignore[no-untyped-def]
    return service_factory(database_url, "memory://", lease_seconds=3.0, lease_renew_seconds=1.0,
                           db_retry_seconds=0.0, stuck_after_seconds=1800)


def _running_with_lease(svc: Any, tiny_zip: Path, lease_until: dt.datetime, holder: str = "gone:1") -> tuple[int, int]:
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    plan = pipeline.prepare(svc.settings, sid, 1)
    scene = plan.scenes[0]
    with session_scope(svc.settings) as s:
        sub = results.lock_submission(s, sid)
        from server.states import transition

        transition(s, sub, "running")
        results.begin_attempt(s, sid, 1, scene, lease_until=lease_until, holder=holder)
    return sid, scene


def test_expired_lease_is_requeued_once_even_by_two_sweepers(svc, tiny_zip: Path) -> None:  # type: ignore[no-untyped-def]
    sid, scene = _running_with_lease(svc, tiny_zip, utcnow() - dt.timedelta(seconds=1))
    live, live_scene = _running_with_lease(svc, tiny_zip, utcnow() + dt.timedelta(seconds=60))
    sent: list[tuple[int, int, int]] = []
    barrier = threading.Barrier(2)

    def sweeper() -> None:
        barrier.wait()
        reaper.sweep_leases(svc.settings, lambda *a: sent.append(a))

    threads = [threading.Thread(target=sweeper) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sent == [(sid, 1, scene)]  # the dead attempt, exactly once; the live one left alone
    assert reaper.sweep_leases(svc.settings, lambda *a: sent.append(a)) == []  # claimed: not again
    reasons = [e[2] or "" for e in helpers.events(svc.settings, sid)]
    assert sum(r.startswith("sweep: lease expired for scene") for r in reasons) == 1
    assert [e for e in helpers.events(svc.settings, live) if (e[2] or "").startswith("sweep:")] == []


def test_holder_alive_tells_live_processes_from_dead_ones() -> None:
    host = socket.gethostname()
    live = subprocess.Popen(["sleep", "60"])
    zombie = subprocess.Popen(["true"])
    reaped = subprocess.Popen(["true"])
    reaped.wait()
    try:
        deadline = time.monotonic() + 10
        while Path(f"/proc/{zombie.pid}/stat").read_text().rpartition(")")[2].split()[0] != "Z":
            assert time.monotonic() < deadline, "the child never exited"
            time.sleep(0.01)
        assert pipeline.holder_alive(f"{host}:{live.pid}") is True
        assert pipeline.holder_alive(f"{host}:{zombie.pid}") is False  # exited, not yet reaped
        assert pipeline.holder_alive(f"{host}:{reaped.pid}") is False
        assert pipeline.holder_alive(f"{host}:{os.getpid()}") is False  # this process is not running it
        assert pipeline.holder_alive(f"elsewhere-{host}:{reaped.pid}") is True  # another host: the lease decides
        assert pipeline.holder_alive("") is True
    finally:
        live.kill()
        live.wait()
        zombie.wait()


def test_a_duplicate_message_never_starts_a_second_attempt_beside_a_live_one(svc, tiny_zip: Path) -> None:  # type: ignore[no-untyped-def]
    """A scene whose live attempt is held by a live process (here: a live pid on this host) is not
    scored again by a duplicate message (a reaper re-queue, a re-delivery): a second open attempt
    would count as a crash when either ends badly. Once the holder is dead, the scene is scored
    and only that one death is counted."""
    holder = subprocess.Popen(["sleep", "60"])
    try:
        sid, scene = _running_with_lease(svc, tiny_zip, utcnow() + dt.timedelta(seconds=60),
                                         holder=f"{socket.gethostname()}:{holder.pid}")
        assert pipeline.score(svc.settings, sid, 1, scene) is False
        with session_scope(svc.settings) as s:
            assert results.attempts_unfinished(s, sid, 1, scene) == 1
            assert scene not in results.scene_ids_done(s, sid, 1)
    finally:
        holder.kill()
        holder.wait()
    pipeline.score(svc.settings, sid, 1, scene)
    with session_scope(svc.settings) as s:
        assert scene in results.scene_ids_done(s, sid, 1)
        assert results.attempts_unfinished(s, sid, 1, scene) == 1  # the dead holder's attempt only


def test_the_lease_is_renewed_while_the_attempt_runs(svc, tiny_zip: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """A scoring slower than the lease keeps its lease (the sweep finds nothing to re-queue)."""
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    scene = pipeline.prepare(svc.settings, sid, 1).scenes[0]
    original = pipeline._score_scene
    swept: list[Any] = []

    def slow(settings, job, scene_id):  # type: ignore[no-untyped-def]
        import time

        for _ in range(5):  # 5 s > lease_seconds = 3 s
            time.sleep(1.0)
            swept.extend(reaper.sweep_leases(settings, lambda *a: None))
        return original(settings, job, scene_id)

    monkeypatch.setattr(pipeline, "_score_scene", slow)
    pipeline.score(svc.settings, sid, 1, scene)
    assert swept == []
    with session_scope(svc.settings) as s:
        row = s.get(SceneAttempt, (sid, 1, scene))
        assert row.unfinished == 0 and row.lease_until is None


def test_database_hiccups_never_count_as_crashes(svc, tiny_zip: Path, monkeypatch, reference) -> None:  # type: ignore[no-untyped-def]
    """More hiccups than ``max_scene_crashes``, each one also hitting the end of the attempt: the
    retry takes the attempt back, and the scene is scored normally."""
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    scenes = pipeline.prepare(svc.settings, sid, 1).scenes
    locked = OperationalError("UPDATE scene_attempts", {}, sqlite3.OperationalError("database is locked"))
    hiccups = {"left": svc.settings.max_scene_crashes + 2}
    real_upsert, real_end = results.upsert_scene_result, pipeline._end_scene_attempt

    def upsert(*a, **k):  # type: ignore[no-untyped-def]
        if hiccups["left"] > 0:
            raise locked
        return real_upsert(*a, **k)

    def end(*a, **k):  # type: ignore[no-untyped-def]
        if hiccups["left"] > 0:
            hiccups["left"] -= 1
            raise locked
        return real_end(*a, **k)

    monkeypatch.setattr(results, "upsert_scene_result", upsert)
    monkeypatch.setattr(pipeline, "_end_scene_attempt", end)
    release = None
    tries = 0
    while True:
        tries += 1
        try:
            pipeline.score(svc.settings, sid, 1, scenes[0], release=release)
            break
        except TransientStepError as exc:  # what the task retries with
            assert is_transient(exc) and exc.step == scenes[0]
            release = exc.step
    assert tries == svc.settings.max_scene_crashes + 3
    for scene in scenes[1:]:
        pipeline.score(svc.settings, sid, 1, scene)
    assert pipeline.finish(svc.settings, sid, 1)
    with session_scope(svc.settings) as s:
        assert s.execute(select(func.sum(SceneAttempt.unfinished)).where(SceneAttempt.submission_id == sid)).scalar_one() == 0
    assert_finished_like_reference(svc.settings, sid, reference)


class _FakeTask:
    class request:  # mimics celery's Task.request
        retries = 0
        kwargs: dict[str, Any] = {}

    def retry(self, **kwargs: Any) -> Exception:
        self.retried = kwargs
        return RuntimeError("retry")


def test_permanent_database_error_fails_at_once_and_is_a_task_failure(svc, tiny_zip: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)
    monkeypatch.setattr(tasks, "get_settings", lambda: svc.settings)
    missing = OperationalError("SELECT scene_attempts", {}, sqlite3.OperationalError("no such table: scene_attempts"))

    def broken(*_a: Any, **_k: Any) -> None:
        raise missing

    task = _FakeTask()
    with pytest.raises(SubmissionFailed):
        tasks._guard(task, sid, 1, "validation", broken)
    assert not hasattr(task, "retried")  # not retried
    st = helpers.state(svc.settings, sid)
    assert st["status"] == "failed" and "permanent database error" in st["reason"] and "no such table" in st["reason"]
    # a duplicate message afterwards: nothing to do, and no second failure reported
    assert tasks._guard(task, sid, 1, "validation", pipeline.prepare) == pipeline.Plan([])
    assert helpers.state(svc.settings, sid)["status"] == "failed"

    locked = OperationalError("UPDATE x", {}, sqlite3.OperationalError("database is locked"))

    def hiccup(*_a: Any, **_k: Any) -> None:
        raise TransientStepError(VALIDATION_STEP, locked)

    other = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip, user="bob")
    with pytest.raises(RuntimeError, match="retry"):
        tasks._guard(task, other, 1, "validation", hiccup)
    assert task.retried["kwargs"] == {"release": VALIDATION_STEP}  # the retry takes the attempt back
    assert helpers.state(svc.settings, other)["status"] == "uploaded"


def test_validation_attempts_are_counted(svc, tiny_zip: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """Validations whose end is never recorded (the process was killed) accumulate; at
    ``max_validation_crashes`` the submission fails with the reason, without validating again."""
    sid = helpers.create_submission(svc.settings, svc.benchmark_id, tiny_zip)

    def killed(*_a: Any) -> None:
        raise RuntimeError("the process died here")

    monkeypatch.setattr(pipeline, "_run_validator", killed)
    monkeypatch.setattr(pipeline, "_end_scene_attempt", lambda *_a: None)  # a death records no end
    for _ in range(svc.settings.max_validation_crashes):
        with pytest.raises(RuntimeError):
            pipeline.prepare(svc.settings, sid, 1)
        assert helpers.state(svc.settings, sid)["status"] == "validating"
    with pytest.raises(SubmissionFailed):
        pipeline.prepare(svc.settings, sid, 1)
    st = helpers.state(svc.settings, sid)
    assert st["status"] == "failed"
    assert f"validation was interrupted {svc.settings.max_validation_crashes} times" in st["reason"]


# ------------------------------------------------------------------------------ the enqueue guard
def _dead_broker(env: Env) -> None:
    from server.queue import make_enqueuer
    from server.settings import Settings

    dead = Settings(data_dir=env.settings.data_dir, database_url=env.settings.database_url,
                    broker_url=f"redis://127.0.0.1:{free_port()}/0")
    env.client.app.state.enqueuer = make_enqueuer(dead)


def _status(env: Env, sid: int) -> tuple[str, str | None]:
    with env.session() as s:
        sub = s.get(Submission, sid)
        return sub.status, sub.status_reason


def test_upload_rerun_and_bulk_rerun_answer_503_and_fail_when_the_broker_is_down(env: Env) -> None:
    ok = [env.upload(zip_archive(seed=i), who=w) for i, w in enumerate(["alice", "bob"])]
    ids = [int(r.json()["id"]) for r in ok]
    for sid in ids:
        fake_finish(env.settings, sid, 10.0)
    _dead_broker(env)

    r = env.upload(zip_archive(seed=7))
    assert r.status_code == 503, r.text
    with env.session() as s:
        newest = s.execute(select(Submission).order_by(Submission.id.desc())).scalars().first()
        assert newest.status == "failed" and "broker unavailable" in newest.status_reason
        up = newest.id
    assert str(up) in r.json()["detail"]

    r = env.client.post(f"/api/v1/submissions/{ids[0]}/rerun", headers=env.auth("admin"))
    assert r.status_code == 503, r.text
    status, reason = _status(env, ids[0])
    assert status == "failed" and "broker unavailable" in (reason or "")

    r = env.client.post(f"/api/v1/benchmarks/{BENCH}/rerun", headers=env.auth("admin"))
    assert r.status_code == 503, r.text
    assert str(ids[1]) in r.json()["detail"]
    status, reason = _status(env, ids[1])
    assert status == "failed" and "broker unavailable" in (reason or "")
    with env.session() as s:  # nothing left waiting for a message that was never sent
        waiting = s.execute(select(func.count(Submission.id)).where(
            Submission.status.in_(["uploaded", "validating", "queued", "running"]))).scalar_one()
        assert waiting == 0


# ------------------------------------------------------------------------------ client retries
def test_client_retries_network_errors_with_backoff() -> None:
    import httpx

    from suctionboard.client import with_retries

    calls: list[int] = []
    sleeps: list[float] = []
    answers: list[Any] = [httpx.ConnectError("refused"), httpx.RemoteProtocolError("dropped"),
                          httpx.Response(503), httpx.Response(200, json={"ok": True})]

    def call() -> httpx.Response:
        calls.append(1)
        a = answers.pop(0)
        if isinstance(a, Exception):
            raise a
        return a

    resp = with_retries(call, 60, what="GET", sleep=sleeps.append)
    assert resp.status_code == 200 and len(calls) == 4
    assert sleeps == [0.5, 1.0, 2.0]  # exponential backoff

    def down() -> httpx.Response:
        raise httpx.ConnectError("refused")

    with pytest.raises(httpx.ConnectError):
        with_retries(down, 0.0, what="GET", sleep=sleeps.append)  # the budget is spent: the error shows
    with pytest.raises(ValueError):
        with_retries(lambda: (_ for _ in ()).throw(ValueError("bug")), 60, what="GET", sleep=sleeps.append)
    upload = with_retries(lambda: httpx.Response(503), 60, what="upload", retry_statuses=(), sleep=sleeps.append)
    assert upload.status_code == 503  # an upload's 503 is final (stored and failed)


def test_status_rides_out_a_server_that_comes_up_late(tmp_path: Path, capsys, sqlite_url: str) -> None:  # type: ignore[no-untyped-def]
    """``suctionboard status`` against a port where the server only starts 2 s later."""
    import time

    import uvicorn

    from server.main import create_app
    from suctionboard.cli import main
    from tests.server.helpers import make_settings, seed

    settings = make_settings(sqlite_url, tmp_path)
    tokens = seed(settings)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(settings, include_web=False), host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="off"))
    late = threading.Thread(target=lambda: (time.sleep(2.0), server.run()), daemon=True)
    late.start()
    try:
        with session_scope(settings) as s:
            from server.models import Benchmark, User

            owner = s.execute(select(User).where(User.name == "alice")).scalar_one()
            bench = s.execute(select(Benchmark)).scalar_one()
            sub = Submission(owner_id=owner.id, benchmark_id=bench.id, camera="realsense", splits=["test_seen"],
                             method_name="late", status="uploaded", sha256="0" * 64, size_bytes=1)
            s.add(sub)
            s.flush()
            sid = sub.id
        rc = main(["status", "--server", f"http://127.0.0.1:{port}", "--token", tokens["alice"], str(sid),
                   "--retry-for", "30"])
        captured = capsys.readouterr()
        assert rc == 0, captured.err
        assert f"submission {sid}" in captured.out and "uploaded" in captured.out
        assert "retrying" in captured.err
    finally:
        server.should_exit = True
        late.join(10)


# ------------------------------------------------------------------------------ shipped setups
def test_the_sweep_runs_exactly_once_in_every_shipped_setup() -> None:
    import yaml

    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())["services"]
    beats = [name for name, svc in compose.items() if "beat" in " ".join(map(str, svc.get("command", [])))]
    assert beats == ["beat"], beats  # one beat service...
    assert "deploy" not in compose["beat"]  # ...never replicated
    assert "--beat" not in compose["worker"]["command"]  # the scalable workers do not run beat
    launcher = (REPO / "suctionboard" / "launcher.py").read_text()
    assert '"worker", "--concurrency", str(args.concurrency), "--beat"]' in launcher  # `suctionboard up`
    readme = (REPO / "worker" / "README.md").read_text()
    assert "suctionboard worker --concurrency 8 --beat" in readme  # the manual commands

    from server.settings import Settings

    d = Settings()
    assert d.lease_seconds + d.reaper_interval <= 30  # a lost attempt is noticed within 30 s by default
    assert d.lease_renew_seconds < d.lease_seconds
