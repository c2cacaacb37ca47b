"""Account floods against a real server: failed log-ins from several loopback source addresses
(127.0.0.x: the client socket is bound to each, so the server sees distinct peers), password
changes from one token, and a leaderboard probe that times GETs while a flood runs.

Shared by ``tests/security/test_auth_flood.py`` and ``bench/auth_flood.py``. Every loop is bounded
in count and time and talks to loopback only.
"""

from __future__ import annotations

import asyncio
import statistics
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from tests.security.stack import proc_kib

CSRF = "/api/v1/auth/csrf"
LOGIN = "/api/v1/auth/login"
PASSWORD = "/api/v1/auth/password"
BOARD = "/api/v1/leaderboards/tiny"


def loopback(n: int, first: int = 2) -> list[str]:
    """``n`` loopback source addresses 127.0.0.<first>.. (all route to the server on 127.0.0.1)."""
    return [f"127.0.0.{first + i}" for i in range(n)]


def _client(base_url: str, source: str | None, timeout: float = 60.0) -> httpx.AsyncClient:
    transport = httpx.AsyncHTTPTransport(local_address=source) if source else httpx.AsyncHTTPTransport()
    return httpx.AsyncClient(base_url=base_url, transport=transport, timeout=timeout)


async def _logins_from(base_url: str, source: str | None, names: list[str], password: str,
                       concurrency: int) -> list[int]:
    async with _client(base_url, source) as client:
        token = (await client.get(CSRF)).json()["csrf_token"]
        gate = asyncio.Semaphore(concurrency)

        async def one(name: str) -> int:
            async with gate:
                r = await client.post(LOGIN, json={"name": name, "password": password},
                                      headers={"X-CSRF-Token": token})
                return r.status_code

        return list(await asyncio.gather(*(one(n) for n in names)))


def failed_logins(base_url: str, sources: list[str | None], per_source: int, *, name: str | None = None,
                  password: str = "wrong-password-1", concurrency: int = 10, tag: str = "x") -> Counter[int]:
    """``per_source`` wrong-password log-ins from each source address (all at once, ``concurrency``
    in flight per address); distinct unknown names unless ``name`` is given. Status counts."""
    async def run() -> list[list[int]]:
        jobs = []
        for i, src in enumerate(sources):
            names = [name or f"nobody-{tag}-{i}-{k}" for k in range(per_source)]
            jobs.append(_logins_from(base_url, src, names, password, concurrency))
        return list(await asyncio.gather(*jobs))

    return Counter(code for codes in asyncio.run(run()) for code in codes)


def login(base_url: str, name: str, password: str, source: str | None = None) -> httpx.Response:
    """One log-in from ``source`` (CSRF cookie first), synchronously."""
    async def run() -> httpx.Response:
        async with _client(base_url, source) as client:
            token = (await client.get(CSRF)).json()["csrf_token"]
            return await client.post(LOGIN, json={"name": name, "password": password},
                                     headers={"X-CSRF-Token": token})

    return asyncio.run(run())


def password_changes(base_url: str, token: str, n: int, current: str, new: str | None = None,
                     concurrency: int = 10) -> Counter[int]:
    """``n`` ``POST /auth/password`` with one Bearer token (``new`` defaults to ``current``: the
    cheapest flood, two hashes each on a server that accepts it). Status counts."""
    async def run() -> list[int]:
        async with _client(base_url, None) as client:
            gate = asyncio.Semaphore(concurrency)

            async def one(_: int) -> int:
                async with gate:
                    r = await client.post(PASSWORD, json={"current_password": current, "new_password": new or current},
                                          headers={"Authorization": f"Bearer {token}"})
                    return r.status_code

            return list(await asyncio.gather(*(one(i) for i in range(n))))

    return Counter(asyncio.run(run()))


def authenticated_gets(base_url: str, token: str, n: int, concurrency: int = 10, path: str = "/api/v1/me") -> Counter[int]:
    """``n`` cheap authenticated GETs shaped like :func:`password_changes` (the same token and
    concurrency): what any burst of requests costs the leaderboard, hashing or not."""
    async def run() -> list[int]:
        async with _client(base_url, None) as client:
            gate = asyncio.Semaphore(concurrency)

            async def one(_: int) -> int:
                async with gate:
                    return (await client.get(path, headers={"Authorization": f"Bearer {token}"})).status_code

            return list(await asyncio.gather(*(one(i) for i in range(n))))

    return Counter(asyncio.run(run()))


@dataclass
class Probe:
    """Leaderboard GETs every ``interval`` s in a thread until stopped; latencies in ms."""

    base_url: str
    interval: float = 0.02
    max_seconds: float = 120.0
    latencies: list[float] = field(default_factory=list)
    errors: Counter[int] = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        deadline = time.monotonic() + self.max_seconds
        with httpx.Client(base_url=self.base_url, timeout=30) as client:
            while not self._stop.is_set() and time.monotonic() < deadline:
                t0 = time.perf_counter()
                r = client.get(BOARD)
                self.latencies.append((time.perf_counter() - t0) * 1000)
                if r.status_code != 200:
                    self.errors[r.status_code] += 1
                self._stop.wait(self.interval)

    def __enter__(self) -> Probe:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=60)

    def merge(self, other: Probe) -> None:
        """Pool another (finished) probe's figures into this one."""
        self.latencies += other.latencies
        self.errors += other.errors

    def summary(self) -> dict[str, float]:
        lat = self.latencies or [0.0]
        return {"requests": len(self.latencies), "p50_ms": round(statistics.median(lat), 1),
                "max_ms": round(max(lat), 1)}


def rss_mib(pids: list[int]) -> dict[int, float]:
    return {pid: proc_kib(pid, "VmRSS") / 1024 for pid in pids}


def settled_rss_growth(pids: list[int], base: dict[int, float], seconds: float = 3.0) -> float:
    """The largest VmRSS − baseline (MiB) over ``pids`` once memory has had ``seconds`` to be given
    back (the smallest reading in that time, so a passing allocation does not count)."""
    best = {pid: float("inf") for pid in pids}
    deadline = time.monotonic() + seconds
    while True:
        for pid, mib in rss_mib(pids).items():
            best[pid] = min(best[pid], mib)
        if time.monotonic() >= deadline:
            break
        time.sleep(0.25)
    fallback = max(base.values(), default=0.0)
    return round(max(best[p] - base.get(p, fallback) for p in pids), 1)


def server_log_tail(log: Path, n: int = 3000) -> str:
    try:
        return log.read_text()[-n:]
    except OSError:
        return ""


def raw_posts(host: str, port: int, path: str, bodies: list[bytes], headers: dict[str, str],
              connections: int = 4, depth: int = 32, timeout: float = 300.0) -> Counter[int]:
    """POST each of ``bodies`` (JSON) over ``connections`` keep-alive HTTP/1.1 connections, ``depth``
    requests pipelined at a time, with a minimal client (httpx is too slow for tens of thousands of
    tiny requests). Status counts."""
    extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())

    def request(body: bytes) -> bytes:
        return (f"POST {path} HTTP/1.1\r\nHost: {host}\r\nContent-Type: application/json\r\n"
                f"{extra}Content-Length: {len(body)}\r\n\r\n").encode() + body

    async def worker(chunk: list[bytes]) -> list[int]:
        reader, writer = await asyncio.open_connection(host, port)
        codes: list[int] = []
        try:
            for start in range(0, len(chunk), depth):
                batch = chunk[start:start + depth]
                writer.write(b"".join(request(b) for b in batch))
                await writer.drain()
                for _ in batch:
                    head = await reader.readuntil(b"\r\n\r\n")
                    lines = head.decode("latin-1").split("\r\n")
                    codes.append(int(lines[0].split()[1]))
                    length = next((int(v.split(":", 1)[1]) for v in lines if v.lower().startswith("content-length:")), 0)
                    await reader.readexactly(length)
        finally:
            writer.close()
        return codes

    async def run() -> list[list[int]]:
        chunks = [bodies[i::connections] for i in range(connections)]
        return list(await asyncio.wait_for(asyncio.gather(*(worker(c) for c in chunks)), timeout))

    return Counter(code for codes in asyncio.run(run()) for code in codes)
