"""``suctionboard up``: the whole service on one machine with its embedded defaults.

1. generates the synthetic ``mini`` benchmark if it is missing (``<data-dir>/benchmarks/synth-mini``);
2. picks a broker: ``$SUCTIONBOARD_BROKER_URL`` / ``$REDIS_URL`` if set, else a ``redis-server`` from
   PATH started on a free loopback port, else Celery over kombu's SQLAlchemy transport on SQLite;
3. applies the migrations, creates the ``admin`` account and registers the benchmark (once);
4. starts the Celery worker process(es) and the HTTP server;
5. seeds the baseline entries (normal-std, random, oracle × each camera) through the public upload
   API the first time, and prints the URL and a fresh admin token.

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

BASELINES = {
    "normal-std": ("Normal-STD (baseline)", "The paper's heuristic: 1 − normalised std of depth normals on object pixels."),
    "random": ("Random (baseline)", "1024 random valid depth pixels with image normals and random scores."),
    "oracle": ("Ground-truth oracle (sanity bound)",
               "Not a method: visible ground-truth surface points scored with the evaluator itself."),
}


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


def _cli(*args: str, env: dict) -> str:
    out = subprocess.run([sys.executable, "-m", "suctionboard.cli", *args], env=env, check=True,
                         capture_output=True, text=True)
    return out.stdout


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


def seed_baselines(server: str, token: str, benchmark: str, data_root: Path, cameras: list[str],
                   out_dir: Path, workers: int = 1) -> list[int]:
    """Run the three baselines per camera (cached on disk) and upload each as a baseline entry."""
    import httpx

    from evaluator.baselines import run_baseline

    from .pack import pack_submission

    ids = []
    headers = {"Authorization": f"Bearer {token}"}
    for camera in cameras:
        for name, (method, description) in BASELINES.items():
            dump = out_dir / f"{name}-{camera}"
            marker = dump.with_name(dump.name + ".complete")
            if not marker.is_file():
                print(f"  computing baseline {name} / {camera} ...", flush=True)
                run_baseline(name, data=data_root, camera=camera, out=dump, workers=workers, progress=False)
                marker.write_text("ok\n")
            archive = out_dir / f"{name}-{camera}.zip"
            if not archive.is_file():
                pack_submission(dump, archive, camera=camera)
            with open(archive, "rb") as fh:
                r = httpx.post(f"{server}/api/v1/submissions", headers=headers, timeout=600,
                               data={"benchmark": benchmark, "camera": camera, "method_name": method,
                                     "description": description, "is_public": "true"},
                               files={"file": (archive.name, fh, "application/zip")})
            if r.status_code == 409:
                continue  # already submitted in an earlier run
            r.raise_for_status()
            sid = r.json()["id"]
            httpx.patch(f"{server}/api/v1/submissions/{sid}", headers=headers, json={"is_baseline": True},
                        timeout=60).raise_for_status()
            ids.append(sid)
            print(f"  uploaded {method} [{camera}] as submission {sid}", flush=True)
    return ids


def cmd_up(args: argparse.Namespace) -> int:
    data_dir = Path(args.data_dir).resolve()
    (data_dir / "logs").mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env["SUCTIONBOARD_DATA_DIR"] = str(data_dir)
    procs: list[subprocess.Popen] = []

    def stop(*_a) -> None:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()

    try:
        bench_root = Path(args.benchmark_root).resolve() if args.benchmark_root else data_dir / "benchmarks" / f"synth-{args.preset}"
        if not (bench_root / "benchmark.json").is_file():
            print(f"generating the synthetic '{args.preset}' benchmark in {bench_root} (first run only) ...", flush=True)
            from evaluator.synth import generate

            generate(bench_root, preset=args.preset, seed=args.seed, progress=True)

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

        _cli("db", "upgrade", env=env)
        from evaluator.dataset import load_manifest

        manifest = load_manifest(bench_root)
        name = args.benchmark or manifest.name
        try:
            _cli("admin", "create-user", "admin", "--admin", env=env)
        except subprocess.CalledProcessError:
            pass  # exists already
        token = _cli("admin", "token", "admin", env=env).strip().splitlines()[-1]
        try:
            _cli("admin", "add-benchmark", "--name", name, "--root", str(bench_root), env=env)
        except subprocess.CalledProcessError:
            pass  # registered already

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

        marker = data_dir / f".seeded-{name}"
        if not args.no_seed and not marker.is_file():
            print("seeding the baseline entries (first run only) ...", flush=True)
            seed_baselines(url, token, name, bench_root, list(manifest.cameras), data_dir / "baselines",
                           workers=args.concurrency)
            marker.write_text("ok\n")

        print("", flush=True)
        print(f"SuctionBoard is running at {url}/  (leaderboard: {url}/leaderboard/{name})", flush=True)
        print(f"API docs: {url}/docs    logs: {logs}", flush=True)
        print(f"admin token: {token}", flush=True)
        print("Press Ctrl-C to stop.", flush=True)
        while all(p.poll() is None for p in procs):
            time.sleep(1)
        print("a service process stopped; shutting down", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nstopping ...", flush=True)
        return 0
    finally:
        stop()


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
