"""Leaderboard requests per second and latency with N uvicorn workers against stored submissions.

Fills a throw-away SQLite database with ``--submissions`` finished public submissions (spread over
``--methods`` methods, each with the four split results), starts ``suctionboard serve --workers 2``
and drives ``GET /api/v1/leaderboards/<b>`` with a light asyncio HTTP/1.1 keep-alive client
(``--connections`` connections, ``--seconds`` long, gzip accepted). Prints req/s, p50/p99 ms, RSS.

    python bench/leaderboard_load.py [--submissions 1000] [--methods 50] [--workers 2] [--csv]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from suctionboard.launcher import free_port  # noqa: E402 -- imported once the repository is on sys.path




def populate(data_dir: Path, n_subs: int, n_methods: int) -> dict[str, str]:
    import random

    from evaluator.protocol import METRIC_NAMES
    from server import db
    from server.db import session_scope
    from server.models import Benchmark, SplitResult, Submission, User, utcnow
    from server.settings import Settings

    settings = Settings(data_dir=data_dir, broker_url="memory://")
    db.upgrade(settings.database_url)
    rng = random.Random(0)
    splits = {"test_seen": list(range(100, 130)), "test_similar": list(range(130, 160)),
              "test_novel": list(range(160, 190))}
    with session_scope(settings) as s:
        users = [User(name=f"user{i}") for i in range(20)]
        s.add_all(users)
        bench = Benchmark(name="official", root=str(data_dir), manifest={"protocol": "suctionnet-v1"},
                          cameras=["realsense", "kinect"], splits=splits, views_per_scene=256)
        s.add(bench)
        s.flush()
        now = utcnow()
        for i in range(n_subs):
            m = i % n_methods
            sub = Submission(owner_id=users[m % len(users)].id, benchmark_id=bench.id, camera="realsense",
                             splits=list(splits), method_name=f"Method {m}", sha256=f"{i:064x}", size_bytes=1,
                             status="finished", submitted_at=now, finished_at=now, evaluator_version="0.1.0",
                             is_baseline=m < 3, paper_url=f"https://example.org/{m}", progress_total=90,
                             progress_done=90)
            s.add(sub)
            s.flush()
            for sp in ("all", *splits):
                metrics = {k: rng.uniform(5, 60) for k in METRIC_NAMES}
                s.add(SplitResult(submission_id=sub.id, run=1, split=sp, evaluator_version="0.1.0", metrics=metrics,
                                  ci={k: [v - 1.0, v + 1.0] for k, v in metrics.items()}, n_scenes=30))
    return {**os.environ, "SUCTIONBOARD_DATA_DIR": str(data_dir), "SUCTIONBOARD_BROKER_URL": "memory://",
            "PYTHONPATH": str(REPO)}


async def _client(host: str, port: int, path: str, deadline: float, lat: list[float], errors: list[str]) -> None:
    reader, writer = await asyncio.open_connection(host, port)
    req = (f"GET {path} HTTP/1.1\r\nHost: {host}\r\nAccept-Encoding: gzip\r\nConnection: keep-alive\r\n\r\n").encode()
    try:
        while time.perf_counter() < deadline:
            t0 = time.perf_counter()
            writer.write(req)
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line[:15].lower() == b"content-length:":
                    length = int(line[15:])
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                errors.append(head.split(b"\r\n", 1)[0].decode())
            lat.append(time.perf_counter() - t0)
    finally:
        writer.close()


async def drive(port: int, path: str, seconds: float, connections: int) -> tuple[list[float], list[str], float]:
    lat: list[float] = []
    errors: list[str] = []
    start = time.perf_counter()
    await asyncio.gather(*(_client("127.0.0.1", port, path, start + seconds, lat, errors) for _ in range(connections)))
    return lat, errors, time.perf_counter() - start


def children_rss_mib(pid: int) -> float:
    total = 0.0
    out = subprocess.run(["ps", "-o", "rss=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    for tok in out.split():
        total += int(tok) / 1024
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                total += int(line.split()[1]) / 1024
    return total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--submissions", type=int, default=1000)
    ap.add_argument("--methods", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--connections", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--csv", action="store_true", help="request format=csv")
    args = ap.parse_args()
    import httpx

    with tempfile.TemporaryDirectory(prefix="sb-board-bench-") as tmp:
        t0 = time.perf_counter()
        env = populate(Path(tmp) / "var", args.submissions, args.methods)
        print(f"stored {args.submissions} finished submissions ({args.methods} methods) in {time.perf_counter() - t0:.1f} s")
        port = free_port()
        proc = subprocess.Popen([sys.executable, "-m", "suctionboard.cli", "serve", "--port", str(port),
                                 "--workers", str(args.workers), "--no-upgrade"],
                                env=env, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            path = "/api/v1/leaderboards/official?camera=realsense" + ("&format=csv" if args.csv else "")
            base = f"http://127.0.0.1:{port}"
            for _ in range(300):
                try:
                    r = httpx.get(base + path, timeout=2)
                    if r.status_code == 200:
                        break
                except httpx.HTTPError:
                    time.sleep(0.1)
            rows = len(r.json()["rows"]) if not args.csv else r.text.count("\n") - 1
            size = len(r.content)
            gz = len(httpx.get(base + path, headers={"Accept-Encoding": "gzip"}).headers.get("content-length", "0"))
            asyncio.run(drive(port, path, 1.0, args.connections))  # warm-up (both workers fill their caches)
            lat, errors, elapsed = asyncio.run(drive(port, path, args.seconds, args.connections))
            lat.sort()
            n = len(lat)
            p = lambda q: lat[min(n - 1, int(q * n))] * 1000  # noqa: E731 -- a named one-line key/helper reads better than a def here
            print(f"leaderboard: {rows} rows, {size / 1024:.0f} KiB body (gzip served){' csv' if args.csv else ''}")
            print(f"{args.workers} uvicorn workers, {args.connections} keep-alive connections, {elapsed:.1f} s: "
                  f"{n / elapsed:.0f} req/s, p50 {p(0.50):.1f} ms, p99 {p(0.99):.1f} ms, max {lat[-1] * 1000:.1f} ms, "
                  f"errors {len(errors)}")
            print(f"server RSS (master + workers): {children_rss_mib(proc.pid):.0f} MiB")
            del gz
            return 0 if not errors else 1
        finally:
            proc.terminate()
            proc.wait(timeout=20)


if __name__ == "__main__":
    sys.exit(main())
