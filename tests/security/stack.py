"""A real stack for the hostile-input suite: ``suctionboard serve`` and ``suctionboard worker``
PROCESSES over a real redis-server and a SQLite or PostgreSQL database, plus per-case memory meters.

Memory: before a case the peak-RSS counters of the server and of every worker process are reset
(``/proc/<pid>/clear_refs`` ← ``5``) and VmRSS is read; after it, growth = VmHWM − that VmRSS
(a pool child that replaced another is measured against its predecessor's baseline). Sizes in MiB.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import select

from tests.fixtures.services import REPO_ROOT, WorkerProcess, free_port, service_env, wait_for

MIB = 1024 * 1024
SERVER_BOUND_MIB = 64
WORKER_BOUND_MIB = 256
FIGURES = REPO_ROOT / "test-output" / "security-figures.json"


def proc_kib(pid: int, field_name: str) -> int:
    """``VmRSS`` / ``VmHWM`` of ``pid`` in KiB (0 when the process is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    except OSError:
        return 0
    return 0


def reset_peak(pid: int) -> None:
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        pass


class Meter:
    """Peak RSS growth (MiB) of two process groups over one case."""

    def __init__(self, groups: dict[str, Any]) -> None:
        self.groups = groups  # name -> callable returning the group's pids now
        self.base: dict[str, dict[int, int]] = {}

    def start(self) -> None:
        self.base = {}
        for name, pids in self.groups.items():
            self.base[name] = {}
            for pid in pids():
                reset_peak(pid)
                self.base[name][pid] = proc_kib(pid, "VmRSS")

    def stop(self) -> dict[str, float]:
        out = {}
        for name, pids in self.groups.items():
            base = self.base.get(name, {})
            fallback = max(base.values(), default=0)
            growth = 0
            for pid in pids():
                growth = max(growth, proc_kib(pid, "VmHWM") - base.get(pid, fallback))
            out[name] = round(max(growth, 0) / 1024, 1)
        return out


@dataclass
class Figures:
    cases: list[dict[str, Any]] = field(default_factory=list)

    def add(self, name: str, growth: dict[str, float], statuses: list[int], expected_5xx: list[int] | None = None) -> None:
        unexpected = list(statuses)
        for code in expected_5xx or []:
            if code in unexpected:
                unexpected.remove(code)
        self.cases.append({"case": name, **growth, "statuses": statuses,
                           "unexpected_5xx": [c for c in unexpected if c >= 500]})

    def summary(self) -> dict[str, Any]:
        return {
            "cases": len(self.cases),
            "max_server_growth_mib": max((c.get("server", 0) for c in self.cases), default=0),
            "max_worker_growth_mib": max((c.get("worker", 0) for c in self.cases), default=0),
            "responses_5xx": sum(len(c.get("unexpected_5xx", [])) for c in self.cases),
            "requested_503": sum(1 for c in self.cases for s in c["statuses"] if s >= 500) - sum(
                len(c.get("unexpected_5xx", [])) for c in self.cases),
        }

    def write(self) -> None:
        """Merge these cases into ``FIGURES`` (the processes of a parallel run each write theirs)."""
        from tests.fixtures.datasets import cache_lock

        with cache_lock(FIGURES):
            self._write_locked()

    def _write_locked(self) -> None:
        previous: list[dict[str, Any]] = []
        if FIGURES.is_file():
            try:
                previous = json.loads(FIGURES.read_text()).get("per_case", [])
            except ValueError:
                previous = []
        names = {c["case"] for c in self.cases}
        merged = [c for c in previous if c["case"] not in names] + self.cases
        everything = Figures(merged)
        FIGURES.write_text(json.dumps({**everything.summary(), "per_case": merged}, indent=1))


class ServerProcess:
    """``python -m suctionboard.cli serve`` in its own process group."""

    def __init__(self, env: dict[str, str], log: Path, port: int | None = None, workers: int = 1) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = log
        out = open(log, "ab")  # owned by the child
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "suctionboard.cli", "serve", "--host", "127.0.0.1", "--port", str(self.port),
                 "--workers", str(workers)],
                env=env, cwd=str(REPO_ROOT), stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        finally:
            out.close()
        try:
            wait_for(self._healthy, 60, 0.1, f"the server on port {self.port}")
        except BaseException:
            self.stop()
            raise

    def _healthy(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"server exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}")
        try:
            return httpx.get(self.url + "/api/v1/health", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def pids(self) -> list[int]:
        """The serving process (and its uvicorn worker processes, if any)."""
        kids = Path(f"/proc/{self.proc.pid}/task/{self.proc.pid}/children")
        try:
            children = [int(p) for p in kids.read_text().split()]
        except OSError:
            children = []
        return [self.proc.pid, *children]

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(timeout=15)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                self.proc.wait(timeout=15)


@dataclass
class Stack:
    """The running stack of one test module; ``statuses`` collects every HTTP status seen in a case."""

    settings: Any
    env: dict[str, str]
    server: ServerProcess
    worker: WorkerProcess | None
    tokens: dict[str, str]
    tmp: Path
    statuses: list[int] = field(default_factory=list)
    expected_5xx: list[int] = field(default_factory=list)  # a case that asks for a 503 (locked database) says so

    @property
    def url(self) -> str:
        return self.server.url

    def auth(self, who: str | None) -> dict[str, str]:
        return {} if who is None else {"Authorization": f"Bearer {self.tokens[who]}"}

    def request(self, method: str, path: str, who: str | None = None, **kwargs: Any) -> httpx.Response:
        headers = {**self.auth(who), **kwargs.pop("headers", {})}
        r = httpx.request(method, self.url + path, headers=headers, timeout=kwargs.pop("timeout", 60), **kwargs)
        self.statuses.append(r.status_code)
        return r

    def upload(self, data: bytes, who: str = "alice", filename: str = "sub.zip", **fields: Any) -> httpx.Response:
        form = {"benchmark": "tiny", "camera": "realsense", "method_name": "hostile", "splits": "test_seen",
                "is_public": "true", **fields}
        form = {k: str(v) for k, v in form.items() if v is not None}
        return self.request("POST", "/api/v1/submissions", who, data=form,
                            files={"file": (filename, data, "application/octet-stream")})

    def session(self):  # type: ignore[no-untyped-def]
        from server.db import session_scope

        return session_scope(self.settings)

    def submission_count(self) -> int:
        from server.models import Submission

        with self.session() as s:
            return len(s.scalars(select(Submission.id)).all())

    def wait_status(self, sid: int, statuses: set[str], timeout: float = 120) -> tuple[str, str | None]:
        from server.models import Submission

        def done() -> tuple[str, str | None] | None:
            with self.session() as s:
                sub = s.get(Submission, sid)
                return (sub.status, sub.status_reason) if sub is not None and sub.status in statuses else None

        return wait_for(done, timeout, 0.2, f"submission {sid} to reach {sorted(statuses)}")

    def leftovers(self) -> list[str]:
        """Files that no submission row accounts for: anything in ``.incoming``, stored archives
        without a row (the 3-D view cache is not storage)."""
        from server.models import Submission

        problems = [f"incoming: {p.name}" for p in self.settings.incoming_dir.glob("*")]
        with self.session() as s:
            owned = {str(Path(p).resolve()) for p in s.scalars(select(Submission.archive_path)).all() if p}
        for p in self.settings.archives_dir.glob("*"):
            if p.is_file() and str(p.resolve()) not in owned:
                problems.append(f"storage: {p.name}")
        return problems


def start_stack(tmp: Path, database_url: str, broker_url: str, tiny_dataset: Path, *, with_worker: bool,
                worker_factory: Any = None, workers: int = 1, **overrides: Any) -> Stack:
    """Migrate, register the tiny benchmark and users admin/alice/bob/carol, start the processes."""
    from server import db
    from server.benchmarks import register_benchmark
    from server.models import User
    from server.security import issue_token
    from server.settings import Settings

    values: dict[str, Any] = {
        "data_dir": tmp / "var", "database_url": database_url, "broker_url": broker_url,
        "bootstrap_samples": 20, "leaderboard_cache_seconds": 0,
        # short timeouts so slow-client cases take seconds (the memory limits stay at their defaults)
        "http_header_timeout": 2, "upload_idle_timeout": 2, "upload_rate_grace": 2, "http_keep_alive_timeout": 2,
        # the suite's many refused (failed) uploads of one user are not probes: keep them out of the quota
        "quota_counts_failed": False,
        **overrides,
    }
    (tmp / "var").mkdir(parents=True, exist_ok=True)
    settings = Settings(**values)
    db.upgrade(settings.database_url)
    tokens: dict[str, str] = {}
    with db.session_scope(settings) as s:
        from server.models import Benchmark

        if s.scalar(select(Benchmark).where(Benchmark.name == "tiny")) is None:
            register_benchmark(s, "tiny", tiny_dataset, detail_level="per_scene")
        for name in ("admin", "alice", "bob", "carol", "dave"):
            user = s.scalar(select(User).where(User.name == name))
            if user is None:
                user = User(name=name, is_admin=name == "admin")
                s.add(user)
                s.flush()
            tokens[name] = issue_token(s, user, settings)
    env = service_env(values)
    worker = worker_factory(env, concurrency=1) if with_worker else None
    server = ServerProcess(env, tmp / f"server-{free_port()}.log", workers=workers)
    return Stack(settings, env, server, worker, tokens, tmp)
