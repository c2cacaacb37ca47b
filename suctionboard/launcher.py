"""``suctionboard up``: the whole service on one machine with its embedded defaults.

1. picks a broker: ``$SUCTIONBOARD_BROKER_URL`` / ``$REDIS_URL`` if set, else a ``redis-server`` from
   PATH started on a free loopback port, else Celery over kombu's SQLAlchemy transport on SQLite;
2. applies the migrations and creates the ``admin`` account (once);
3. starts the Celery worker process(es) and the HTTP server, and prints the URL and a fresh admin
   token as soon as the server answers (seconds, on the first run too);
4. in a background process (:mod:`suctionboard.seeding`), generates the synthetic ``mini``
   benchmark if it is missing (``<data-dir>/benchmarks/synth-mini``), registers it, and seeds the
   baseline entries (normal-std, random, oracle × each camera) through the public upload API; every
   page shows its progress in a banner until the entries are evaluated.

Ctrl-C stops everything it started; a second run reuses the data.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

def free_port(preferred: int | None = None) -> int:
    """A free loopback TCP port: ``preferred`` if it is free, else any."""
    for port in ([preferred] if preferred else []) + [0]:
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise RuntimeError("no free port")


def _wait_http(url: str, timeout: float, procs: list[subprocess.Popen]) -> None:
    import httpx

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                raise RuntimeError(f"a service process exited early (code {p.returncode}): {p.args}")
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.3)
    raise RuntimeError(f"{url} did not answer within {timeout:.0f} s")


def _start_redis(data_dir: Path) -> tuple[subprocess.Popen, str]:
    port = free_port()
    rdir = data_dir / "redis"
    rdir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        ["redis-server", "--bind", "127.0.0.1", "--port", str(port), "--dir", str(rdir),
         "--appendonly", "yes", "--save", "", "--protected-mode", "yes"],
        stdout=open(data_dir / "logs" / "redis.log", "ab"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, f"redis://127.0.0.1:{port}/0"
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("redis-server did not start")


def cmd_up(args: argparse.Namespace) -> int:
    data_dir = Path(args.data_dir).resolve()
    (data_dir / "logs").mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["SUCTIONBOARD_DATA_DIR"] = str(data_dir)
    procs: list[subprocess.Popen] = []  # the service: any of these stopping stops everything
    helpers: list[subprocess.Popen] = []  # the background set-up: may end on its own

    def stop(*_a) -> None:
        for p in reversed(helpers + procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(helpers + procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()

    try:
        bench_root = Path(args.benchmark_root).resolve() if args.benchmark_root else data_dir / "benchmarks" / f"synth-{args.preset}"
        name = args.benchmark or _benchmark_name(bench_root, args.preset)

        broker = env.get("SUCTIONBOARD_BROKER_URL") or env.get("REDIS_URL")
        if not broker:
            if shutil.which("redis-server"):
                proc, broker = _start_redis(data_dir)
                procs.append(proc)
                print(f"broker: redis-server on {broker}", flush=True)
            else:
                broker = f"sqla+sqlite:///{(data_dir / 'broker.sqlite').as_posix()}"
                print(f"broker: no redis-server found; using kombu's SQLAlchemy transport ({broker})", flush=True)
        env["SUCTIONBOARD_BROKER_URL"] = broker

        token = _admin_token(env)
        port = free_port(args.port)
        logs = data_dir / "logs"
        procs.append(subprocess.Popen(
            # --beat: this one worker also runs the periodic sweep (expired leases, lost messages)
            [sys.executable, "-m", "suctionboard.cli", "worker", "--concurrency", str(args.concurrency), "--beat"],
            env=env, stdout=open(logs / "worker.log", "ab"), stderr=subprocess.STDOUT))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "suctionboard.cli", "serve", "--host", args.host, "--port", str(port)],
            env=env, stdout=open(logs / "server.log", "ab"), stderr=subprocess.STDOUT))
        url = f"http://{args.host}:{port}"
        _wait_http(f"{url}/api/v1/health", 60, procs)

        # the benchmark, its registration and the baseline entries: in the background, with the
        # progress on every page (server.setup_status); its output goes to the console and setup.log
        from suctionboard.seeding import write_first_stage

        write_first_stage(data_dir, bench_root, name)  # before the URL is printed: no "none" on the first page
        seed_env = dict(env, SUCTIONBOARD_SEED_TOKEN=token)
        cmd = [sys.executable, "-m", "suctionboard.seeding", "--data-dir", str(data_dir),
               "--benchmark-root", str(bench_root), "--benchmark", name, "--preset", args.preset,
               "--seed", str(args.seed), "--server", url, "--workers", str(args.concurrency)]
        if args.no_seed:
            cmd.append("--no-seed")
        helpers.append(subprocess.Popen(cmd, env=seed_env))

        print("", flush=True)
        print(f"SuctionBoard is running at {url}/  (leaderboard: {url}/leaderboard/{name})", flush=True)
        print(f"API docs: {url}/docs    logs: {logs}", flush=True)
        print(f"admin token: {token}", flush=True)
        if not (bench_root / "benchmark.json").is_file() or not (data_dir / f".seeded-{name}").is_file():
            print("preparing the demo in the background (first run only): the pages show its progress", flush=True)
        print("Press Ctrl-C to stop.", flush=True)
        while all(p.poll() is None for p in procs):
            time.sleep(1)
        print("a service process stopped; shutting down", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nstopping ...", flush=True)
        return 0
    except subprocess.CalledProcessError as exc:  # a set-up command failed: its own words, no traceback
        detail = (exc.stderr or exc.stdout or "").strip().splitlines()[-3:]
        print(f"error: {' '.join(map(str, exc.cmd[:4]))} ... failed (exit {exc.returncode})", file=sys.stderr)
        for line in detail:
            print(f"  {line}", file=sys.stderr)
        return 1
    except (RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        stop()


def _benchmark_name(bench_root: Path, preset: str) -> str:
    """The benchmark's name: its manifest's, or the one the synthetic preset will write."""
    if (bench_root / "benchmark.json").is_file():
        from evaluator.dataset import load_manifest

        return load_manifest(bench_root).name
    from evaluator.synth.presets import benchmark_name

    return benchmark_name(preset)


def _admin_token(env: dict) -> str:
    """``suctionboard admin bootstrap`` (:func:`server.bootstrap.bootstrap`: migrate, create the
    ``admin`` account once, mint a fresh token) in one child process; the token (its last line)."""
    out = subprocess.run([sys.executable, "-m", "suctionboard.cli", "admin", "bootstrap"], env=env, check=True,
                         capture_output=True, text=True)
    return out.stdout.strip().splitlines()[-1]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="run the whole service locally (benchmark, broker, worker, server, baselines)")
    p.add_argument("--data-dir", default=os.environ.get("SUCTIONBOARD_DATA_DIR", "./var"))
    p.add_argument("--preset", default="mini", choices=("tiny", "mini", "standard"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--benchmark-root", default=None, help="use this dataset instead of generating one")
    p.add_argument("--benchmark", default=None, help="benchmark name (default: the manifest's)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000, help="preferred port (a free one is used if taken)")
    p.add_argument("--concurrency", type=int, default=2, help="worker processes")
    p.add_argument("--no-seed", action="store_true", help="do not upload the baseline entries")
    p.set_defaults(func=cmd_up)
