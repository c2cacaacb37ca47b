"""``suctionboard worker``: start a Celery worker (optionally with the embedded reaper beat)."""

from __future__ import annotations

import argparse
import os
import socket


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "worker", help="run an evaluation worker (Celery) against the configured broker and database",
        description="Run a Celery worker that validates and scores submissions. Broker, database and "
                    "limits come from the SUCTIONBOARD_* settings (see server/settings.py). Start one "
                    "per machine; exactly one of them (or a separate process) should run --beat.",
    )
    p.add_argument("--concurrency", "-c", type=int, default=None,
                   help="worker processes (default: number of CPU cores)")
    p.add_argument("--beat", action="store_true",
                   help="also run beat and the periodic sweep (expired leases, lost messages, the reaper) "
                        "in this worker; exactly ONE per deployment")
    p.add_argument("--loglevel", "-l", default="INFO", help="log level (default INFO)")
    p.add_argument("--hostname", "-n", default=None, help="node name (default worker-<pid>@<host>)")
    p.add_argument("--pool", default="prefork", choices=("prefork", "solo", "threads"),
                   help="execution pool (default prefork)")
    p.set_defaults(func=_run)


def build_argv(args: argparse.Namespace) -> list[str]:
    """The ``celery worker`` argument vector for the parsed options."""
    hostname = args.hostname or f"worker-{os.getpid()}@{socket.gethostname()}"
    argv = ["worker", f"--loglevel={args.loglevel}", f"--hostname={hostname}", f"--pool={args.pool}",
            "--without-gossip", "--without-mingle"]
    if args.concurrency:
        argv.append(f"--concurrency={args.concurrency}")
    if args.beat:
        argv.append("--beat")
    return argv


def _run(args: argparse.Namespace) -> int:
    from worker.app import app

    app.loader.import_default_modules()
    import worker.tasks  # noqa: F401 -- registers the tasks

    app.worker_main(build_argv(args))
    return 0
