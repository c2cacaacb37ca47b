"""The fault matrix: every fault of issue 13 at several kill points, on SQLite and PostgreSQL,
with real redis-server, real worker processes (and a real server process for the upload fault).

Every run checks: nothing lost (the submission ends ``finished`` with one row per scene),
nothing double-counted (exactly one scene row per scene, no crash attempt left behind by a
fault that is not a death), the AP and every metric identical to the offline evaluator on the
same files (an undisturbed run), and the recovery time fault -> finished (or failed, for the
validation OOM loop) within a generous ``RECOVERY_BOUND_S``. Runs marked ``defaults`` use the
DEFAULT lease/sweep settings (lease 15 s, renewal 5 s, sweep every 10 s) to prove the bound as
shipped; the others use short leases (correctness, not timing). The runs of a group (``GROUPS``)
go side by side, each with its own database, Redis database, data dir and workers, so the
matrix costs about the sum of its slowest runs. The stuck-submission reaper is
kept out of the way (``stuck_after_seconds`` = 1800 everywhere): recovery comes from leases,
the sweep and Celery's re-delivery of a lost pool process's task, never from the broker's
visibility timeout (960 s by default).

Each run prints ``RECOVERY <json>`` and, with ``SB_RECOVERY_LOG=<file>``, appends the same JSON
line there (``bench/recovery.py`` runs this file and prints the table).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, select

from tests.fixtures.postgres import PostgresServer, _fresh
from tests.fixtures.services import REPO_ROOT, RedisServer, free_port, wait_for
from tests.worker import helpers
from tests.worker.checks import assert_finished_like_reference
from tests.worker.conftest import FAULT_WORKER

pytestmark = pytest.mark.e2e

RECOVERY_BOUND_S = 60.0
SPLITS = ["test_seen", "test_novel"]  # four scenes: a kill point leaves work queued behind it
DB_FAULT_S = 30.0
#: short leases for the runs about correctness (the ``defaults`` runs use Settings' defaults)
SHORT = {"lease_seconds": 3.0, "lease_renew_seconds": 1.0, "reaper_interval": 1}
DEFAULTS = {"lease_seconds": 15.0, "lease_renew_seconds": 5.0, "reaper_interval": 10}
COMMON = {"stuck_after_seconds": 1800, "db_retry_seconds": 60.0}


@dataclasses.dataclass(frozen=True)
class Run:
    fault: str  # child-kill | main-kill | host-kill | server-kill | redis-restart | redis-wipe | db-locked | db-readonly | validation-oom
    point: str  # validate | score | finish | upload | mid-run
    db: str  # sqlite | postgres
    defaults: bool = False

    @property
    def id(self) -> str:
        return f"{self.fault}-{self.point}-{self.db}" + ("-defaults" if self.defaults else "")


#: groups of runs done SIDE BY SIDE (each its own database, Redis database, data dir and
#: workers; one fault event for a Redis group): the matrix costs about its slowest runs, not their sum
GROUPS: list[tuple[str, list[Run]]] = [
    ("child-kill", [Run("child-kill", "validate", "sqlite", True), Run("child-kill", "score", "postgres", True),
                    Run("child-kill", "score", "sqlite", True), Run("child-kill", "finish", "sqlite", True)]),
    ("main-kill", [Run("main-kill", "validate", "sqlite"), Run("main-kill", "score", "sqlite", True),
                   Run("main-kill", "finish", "postgres")]),
    ("host-kill-a", [Run("host-kill", "validate", "sqlite"), Run("host-kill", "score", "sqlite", True),
                     Run("host-kill", "finish", "sqlite")]),
    ("host-kill-b", [Run("host-kill", "score", "postgres"), Run("host-kill", "validate", "postgres")]),
    ("server-kill-sqlite", [Run("server-kill", "upload", "sqlite", True)]),
    ("server-kill-postgres", [Run("server-kill", "upload", "postgres", True)]),
    ("redis-restart", [Run("redis-restart", "mid-run", "sqlite", True), Run("redis-restart", "mid-run", "postgres")]),
    ("redis-wipe", [Run("redis-wipe", "mid-run", "sqlite", True), Run("redis-wipe", "mid-run", "postgres", True)]),
    ("db-outage", [Run("db-locked", "mid-run", "sqlite", True), Run("db-readonly", "mid-run", "postgres", True)]),
    ("validation-oom", [Run("validation-oom", "validate", "sqlite", True),
                        Run("validation-oom", "validate", "postgres", True)]),
]
RUNS = [run for _, runs in GROUPS for run in runs]


# ------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def matrix_redis(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A redis-server of this module's own: its restarts and wipes disturb no other test."""
    import shutil

    if not shutil.which("redis-server"):
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("redis-server not found (required when CI=true)")
        pytest.skip("redis-server not found")
    server = RedisServer(tmp_path_factory.mktemp("matrix-redis"), free_port())
    server.start()
    yield server
    server.stop()


def _wipe_restart(server: RedisServer) -> None:
    """A Redis restart WITHOUT persistence: killed, its files gone, started empty."""
    server.stop(signal.SIGKILL)
    for path in server.base.iterdir():
        if path.name != server.log.name:
            if path.is_dir():
                import shutil

                shutil.rmtree(path)
            else:
                path.unlink()
    server.start()


@dataclasses.dataclass
class Case:
    """One run of a group: its run, service (settings, env, data dir), database URL, Redis db."""

    run: Run
    svc: Any
    url: str
    redis_db: int
    t_fault: float = 0.0
    sid: int = 0


@pytest.fixture
def cases(request: pytest.FixtureRequest, tmp_path: Path, matrix_redis: RedisServer, tiny_dataset: Path) -> Any:  # type: ignore[no-untyped-def]
    """The group's runs, each set up in ``tmp_path/<run id>`` (the fault markers live there too)."""
    from tests.worker.conftest import Service, make_settings

    if not matrix_redis.ping():
        matrix_redis.start()
    out: list[Case] = []
    for i, run in enumerate(request.param):
        tmp = tmp_path / run.id
        tmp.mkdir()
        url = _fresh(run.db, request, tmp, migrated=True)
        n = 2 + i
        matrix_redis.client(n).flushdb()
        settings, env = make_settings(tmp, url, matrix_redis.url(n), **COMMON, **(DEFAULTS if run.defaults else SHORT))
        svc = Service(settings, env, tmp)
        svc.benchmark_id = helpers.register_benchmark(settings, tiny_dataset)
        out.append(Case(run, svc, url, n))
    yield out
    from server import db

    db.dispose_engines()


# ------------------------------------------------------------------------------------ helpers
def _finished_at(settings: Any, sid: int) -> float | None:
    from server.models import Submission
    from server.db import session_scope

    with session_scope(settings) as s:
        sub = s.get(Submission, sid)
        stamp = sub.finished_at if sub.status in ("finished", "failed") else None
        return stamp.timestamp() if stamp else None


def _terminal(settings: Any, sid: int, timeout: float = 150) -> dict[str, Any]:
    return wait_for(lambda: (st := helpers.state(settings, sid))["status"] in ("finished", "failed", "cancelled") and st,
                    timeout, 0.25, f"submission {sid} to end")


def _open_attempts(settings: Any, sid: int) -> int:
    from server.db import session_scope
    from server.models import SceneAttempt

    with session_scope(settings) as s:
        return int(s.execute(select(func.coalesce(func.sum(SceneAttempt.unfinished), 0))
                             .where(SceneAttempt.submission_id == sid)).scalar_one())


def _hanging_pid(tmp: Path, name: str, timeout: float = 90) -> int:
    marker = tmp / f"{name}.hanging"
    wait_for(marker.exists, timeout, 0.05, f"fault {name} to fire")
    return int(wait_for(lambda: marker.read_text().strip(), 5, 0.05, "pid"))


def _record(run: Run, recovery_s: float, extra: dict[str, Any]) -> None:
    line = json.dumps({"run": run.id, "fault": run.fault, "point": run.point, "db": run.db,
                       "defaults": run.defaults, "recovery_s": round(recovery_s, 2), **extra})
    print(f"RECOVERY {line}")
    target = os.environ.get("SB_RECOVERY_LOG")
    if target:
        with open(target, "a", encoding="utf-8") as fh:
            fh.write(line + "\n")


def _check(run: Run, svc: Any, sid: int, reference: dict[str, Any], t_fault: float, *, death: bool,
           extra: dict[str, Any] | None = None) -> float:
    st = _terminal(svc.settings, sid)
    assert st["status"] == "finished", (run.id, st)
    assert_finished_like_reference(svc.settings, sid, reference)  # 0 lost, 0 double-counted, same AP
    attempts = _open_attempts(svc.settings, sid)
    assert attempts <= (1 if death else 0), f"{run.id}: {attempts} attempts left counted as crashes"
    done = _finished_at(svc.settings, sid)
    assert done is not None
    recovery = done - t_fault
    _record(run, recovery, {"crash_attempts": attempts, **(extra or {})})
    assert recovery > 0, f"{run.id}: finished before the fault: the fault hit nothing"
    assert recovery <= RECOVERY_BOUND_S, f"{run.id}: recovered in {recovery:.1f} s"
    return recovery


# ------------------------------------------------------------------------------------ the matrix
@pytest.mark.parametrize(
    "cases",
    [pytest.param(runs, id=name, marks=[pytest.mark.postgres] if any(r.db == "postgres" for r in runs) else [])
     for name, runs in GROUPS], indirect=True)
def test_fault_recovers(cases: list[Case], worker_factory, tiny_zip_of, reference_of, matrix_redis,  # type: ignore[no-untyped-def]
                        tiny_submission, tmp_path, request: pytest.FixtureRequest) -> None:
    reference = reference_of(SPLITS)
    archive = tiny_zip_of(SPLITS)
    kind = cases[0].run.fault
    if kind in ("child-kill", "main-kill", "host-kill"):
        _kill_runs(cases, worker_factory, archive, reference, matrix_redis)
    elif kind == "server-kill":
        (case,) = cases
        _server_kill_run(case.run, case.svc, worker_factory, reference_of(), tiny_submission, case.svc.tmp)
    elif kind in ("redis-restart", "redis-wipe"):
        _redis_runs(cases, worker_factory, archive, reference, matrix_redis)
    elif kind in ("db-locked", "db-readonly"):
        postgres = request.getfixturevalue("postgres_server") if any(c.run.db == "postgres" for c in cases) else None
        _db_runs(cases, worker_factory, archive, reference, postgres)
    elif kind == "validation-oom":
        _oom_runs(cases, worker_factory, archive, reference)
    else:  # pragma: no cover - a typo in GROUPS
        raise AssertionError(kind)


def _sweeping(case: Case, redis: RedisServer) -> None:
    """Wait for the sweeper's first pass (it marks the broker), so a later sweep reads the mark."""
    from worker.reaper import BROKER_MARKER_KEY

    wait_for(lambda: redis.client(case.redis_db).exists(BROKER_MARKER_KEY), 30, 0.1, "the sweeper's first pass")


def _start(case: Case, worker_factory, faults: str):  # type: ignore[no-untyped-def]
    env = {**case.svc.env, "SB_FAULTS": faults}
    return env, worker_factory(env, concurrency=1, beat=True, launcher=FAULT_WORKER)


def _kill_runs(cases: list[Case], worker_factory, archive: Path, reference: dict[str, Any],  # type: ignore[no-untyped-def]
               redis: RedisServer) -> None:
    """SIGKILL at a kill point: the scoring (pool) child, the worker's main process, or the whole
    worker (main + pool + beat, like a lost machine; a fresh worker is started right after, as a
    supervisor's restart policy does)."""
    hang = {"child-kill": 60, "main-kill": 20, "host-kill": 60}[cases[0].run.fault]  # an orphaned child may go on
    started = []
    for case in cases:
        env, worker = _start(case, worker_factory, f"hang:{case.run.point}:{hang}")
        started.append((case, env, worker))
    for case, _env, _worker in started:
        _sweeping(case, redis)
        case.sid = case.svc.submit(archive, splits=SPLITS)
    for case, env, worker in started:  # every fault first (they hang side by side) ...
        child = _hanging_pid(case.svc.tmp, f"hang-{case.run.point}")
        case.t_fault = time.time()
        if case.run.fault == "child-kill":
            assert child in worker.children()
            os.kill(child, signal.SIGKILL)
        elif case.run.fault == "main-kill":
            os.kill(worker.pid, signal.SIGKILL)
            worker.proc.wait(timeout=30)
        else:
            worker.kill()
    for case, env, _worker in started:  # ... then the restarts a supervisor would do
        if case.run.fault != "child-kill":
            worker_factory(env, concurrency=1, beat=True, launcher=FAULT_WORKER)
    try:
        for case in cases:
            _check(case.run, case.svc, case.sid, reference, case.t_fault, death=True)  # the killed attempt may stay (1)
    finally:  # a SIGKILLed main process leaves its embedded beat (a duplicate sweeper until now) behind
        for _case, _env, worker in started:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(worker.pid, signal.SIGKILL)
    for case in cases:
        if case.run.fault == "host-kill":
            reasons = [e[2] or "" for e in helpers.events(case.svc.settings, case.sid)]
            assert any(r.startswith("sweep: lease expired") for r in reasons), reasons  # not the reaper, not Redis


def _redis_runs(cases: list[Case], worker_factory, archive: Path, reference: dict[str, Any],  # type: ignore[no-untyped-def]
                redis: RedisServer) -> None:
    """Redis restarted while a scene is being scored and three wait in the queue: with its
    append-only file (messages kept) or wiped (every queued message lost)."""
    for case in cases:
        _start(case, worker_factory, "hang:score:4")
    for case in cases:
        _sweeping(case, redis)
        case.sid = case.svc.submit(archive, splits=SPLITS)
    for case in cases:
        _hanging_pid(case.svc.tmp, "hang-score")
    t_fault = time.time()
    if cases[0].run.fault == "redis-restart":
        redis.restart(down_seconds=1.0)
    else:
        _wipe_restart(redis)
    for case in cases:
        _check(case.run, case.svc, case.sid, reference, t_fault, death=False)
        if case.run.fault == "redis-wipe":
            reasons = [e[2] or "" for e in helpers.events(case.svc.settings, case.sid)]
            assert any(r.startswith("sweep: broker lost its queue") for r in reasons), reasons


def _sqlite_lock(url: str, seconds: float) -> subprocess.Popen[str]:
    """Another process takes an exclusive lock on the SQLite database and holds it ``seconds``."""
    path = url.removeprefix("sqlite:///")
    code = ("import sqlite3, sys, time\n"
            "c = sqlite3.connect(sys.argv[1], timeout=60, isolation_level=None)\n"
            "c.execute('BEGIN EXCLUSIVE'); print('locked', flush=True)\n"
            "time.sleep(float(sys.argv[2])); c.execute('COMMIT')\n")
    proc = subprocess.Popen([sys.executable, "-c", code, path, str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def _pg_read_only(server: PostgresServer, url: str, on: bool) -> None:
    """Every session of the database read-only (or back to normal): set, then drop the sessions
    (through the cluster fixture's own ``execute_autocommit``)."""
    from sqlalchemy.engine import make_url

    name = make_url(url).database
    setting = "SET default_transaction_read_only = on" if on else "RESET default_transaction_read_only"
    server.execute_autocommit(f'ALTER DATABASE "{name}" {setting}')
    server.execute_autocommit(f"SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = '{name}' "
                   "AND pid <> pg_backend_pid()")


def _db_runs(cases: list[Case], worker_factory, archive: Path, reference: dict[str, Any],  # type: ignore[no-untyped-def]
             postgres: PostgresServer | None) -> None:
    """The database locked (SQLite: another process holds an exclusive lock) or read-only
    (PostgreSQL: every session read-only, connections dropped) for 30 s mid-run. Writes wait and
    retry; lease renewals fail for a while; nothing counts as a crash."""
    for case in cases:
        _start(case, worker_factory, "hang:score:2")
    for case in cases:
        case.sid = case.svc.submit(archive, splits=SPLITS)
    for case in cases:
        _hanging_pid(case.svc.tmp, "hang-score")
    locks = []
    for case in cases:
        case.t_fault = time.time()
        if case.run.fault == "db-locked":
            locks.append(_sqlite_lock(case.url, DB_FAULT_S))
        else:
            assert postgres is not None
            _pg_read_only(postgres, case.url, True)
    time.sleep(DB_FAULT_S)
    for case in cases:
        if case.run.fault == "db-readonly":
            assert postgres is not None
            _pg_read_only(postgres, case.url, False)
    for proc in locks:
        proc.wait(timeout=60)
    for case in cases:
        recovery = _check(case.run, case.svc, case.sid, reference, case.t_fault, death=False)
        assert recovery >= DB_FAULT_S - 5  # it really waited for the database (no write got through)


def _oom_runs(cases: list[Case], worker_factory, archive: Path, reference: dict[str, Any]) -> None:  # type: ignore[no-untyped-def]
    """A validation that kills its process every time (OOM loop) ends ``failed`` with the reason
    after ``max_validation_crashes`` tries; the worker then evaluates a healthy submission."""
    import shutil

    workers = []
    for case in cases:
        poison = case.svc.tmp / "oom-archive.zip"
        shutil.copyfile(archive, poison)
        workers.append(_start(case, worker_factory, "crash:validate:oom")[1])
        case.t_fault = time.time()
        case.sid = case.svc.submit(poison, splits=SPLITS, method="oom")
    for case, worker in zip(cases, workers):
        svc = case.svc
        st = _terminal(svc.settings, case.sid)
        assert st["status"] == "failed", st
        limit = svc.settings.max_validation_crashes
        assert f"validation was interrupted {limit} times" in st["reason"], st
        assert len(list(svc.tmp.glob("crash-validate.*.crashed"))) == limit  # tried exactly `limit` times
        recovery = _finished_at(svc.settings, case.sid) - case.t_fault  # type: ignore[operator]
        _record(case.run, recovery, {"outcome": "failed after the limit"})
        assert recovery <= RECOVERY_BOUND_S
        assert worker.alive()
        assert "SubmissionFailed" in worker.log_text()  # Celery recorded the task as a failure
        good = svc.submit(archive, splits=SPLITS, method="healthy", user="bob")
        _terminal(svc.settings, good)
        assert_finished_like_reference(svc.settings, good, reference)
        assert _open_attempts(svc.settings, good) == 0


# ------------------------------------------------------------------------------------ server kill
def _start_server(env: dict[str, str], port: int, log: Path) -> subprocess.Popen[bytes]:
    out = open(log, "ab")  # owned by the child
    try:
        proc = subprocess.Popen([sys.executable, "-m", "suctionboard.cli", "serve", "--host", "127.0.0.1",
                                 "--port", str(port), "--no-upgrade"],
                                env=env, cwd=str(REPO_ROOT), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    finally:
        out.close()

    def up() -> bool:
        import httpx

        if proc.poll() is not None:
            raise AssertionError(f"server exited: {log.read_text()[-3000:]}")
        return httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=2).status_code == 200

    wait_for(up, 60, 0.2, "the server to answer")
    return proc


def _server_kill_run(run: Run, svc: Any, worker_factory, reference: dict[str, Any], dump: Path,  # type: ignore[no-untyped-def]
                     tmp: Path) -> None:
    """``suctionboard submit --wait`` while the server is SIGKILLed mid-upload and restarted: the
    client retries the upload and the polling; exactly one submission, one stored archive."""
    from suctionboard import client as sb_client
    from suctionboard.cli import main

    worker_factory(svc.env, concurrency=1, beat=True)
    token = helpers.api_token(svc.settings)
    port = free_port()
    server = _start_server(svc.env, port, tmp / "server-1.log")
    streaming = threading.Event()
    original_read = sb_client._ProgressFile.read
    tries: list[int] = []

    def slow_read(self, n: int = -1) -> bytes:  # type: ignore[no-untyped-def]
        if not tries or tries[-1] != id(self):
            tries.append(id(self))
        if len(tries) == 1:  # only the first try crawls (a window to kill the server in: 2.5 kB/s,
            streaming.set()  # so that even a 20 kB archive takes 8 s, and the server's write
            time.sleep(0.1)  # batches reach its disk after 0.5 s, server.uploads.WRITE_BATCH_DELAY)
            return original_read(self, 256)
        return original_read(self, n)

    out = io.StringIO()
    result: dict[str, Any] = {}

    def client() -> None:
        with contextlib.redirect_stdout(out):
            result["rc"] = main(["submit", "--server", f"http://127.0.0.1:{port}", "--token", token,
                                 "--benchmark", "tiny", "--camera", "realsense", "--dump", str(dump),
                                 "--method", "retrying client", "--wait", "--json", "--quiet",
                                 "--timeout", "150", "--retry-for", "60"])

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sb_client._ProgressFile, "read", slow_read)
        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        assert streaming.wait(60), "the upload never started"
        incoming = svc.settings.incoming_dir
        wait_for(lambda: any(p.stat().st_size > 0 for p in incoming.glob("*.part")), 30, 0.05,
                 "the server to be receiving the upload")  # mid-upload: bytes on the server's disk
        t_fault = time.time()
        os.killpg(server.pid, signal.SIGKILL)
        server.wait(timeout=30)
        assert helpers_submissions(svc.settings) == 0  # nothing half-registered
        time.sleep(1.0)
        server = _start_server(svc.env, port, tmp / "server-2.log")
        try:
            thread.join(180)
            assert not thread.is_alive(), "the client did not finish"
        finally:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait(timeout=30)
    assert result.get("rc") == 0, out.getvalue()
    assert len(tries) >= 2  # the upload was retried
    sub = json.loads(out.getvalue())
    assert helpers_submissions(svc.settings) == 1
    stored = [p for p in svc.settings.archives_dir.iterdir() if p.is_file()]
    assert len(stored) == 1, stored  # one archive, nothing half-written next to it
    # the killed server's temporary file stays in .incoming until a server start sweeps it (issue 12)
    parts = len(list(svc.settings.incoming_dir.glob("*.part")))
    _check(run, svc, int(sub["id"]), reference, t_fault, death=False, extra={"stale_part_files": parts})


def helpers_submissions(settings: Any) -> int:
    from server.db import session_scope
    from server.models import Submission

    with session_scope(settings) as s:
        return int(s.execute(select(func.count(Submission.id))).scalar_one())
