"""Server subcommands of ``suctionboard``: ``db upgrade``, ``admin ...``, ``serve``.

Settings come from the environment (``SUCTIONBOARD_*``) / ``.env``.
"""

from __future__ import annotations

import argparse
import sys

from server.models import DEFAULT_DETAIL_LEVEL, DETAIL_LEVELS


def register(subparsers: argparse._SubParsersAction) -> None:
    db = subparsers.add_parser("db", help="database migrations")
    db_sub = db.add_subparsers(dest="db_command", metavar="ACTION")
    db_sub.required = True
    up = db_sub.add_parser("upgrade", help="apply the Alembic migrations (default: to head)")
    up.add_argument("--revision", default="head")
    up.set_defaults(func=_db_upgrade)

    admin = subparsers.add_parser("admin", help="accounts and benchmarks")
    a_sub = admin.add_subparsers(dest="admin_command", metavar="ACTION")
    a_sub.required = True
    cu = a_sub.add_parser("create-user", help="create a user; prints its API token alone on the last line")
    cu.add_argument("name")
    cu.add_argument("--admin", action="store_true", help="grant administrator rights")
    cu.set_defaults(func=_create_user)
    tk = a_sub.add_parser("token", help="issue a new API token for an existing user (last line)")
    tk.add_argument("name")
    tk.set_defaults(func=_token)
    sp = a_sub.add_parser("set-password", help="set a user's web password (read from stdin; ends its sessions)")
    sp.add_argument("name")
    sp.set_defaults(func=_set_password)
    ab = a_sub.add_parser("add-benchmark", help="register a dataset folder as a benchmark")
    ab.add_argument("--name", required=True)
    ab.add_argument("--root", required=True, help="dataset folder with benchmark.json (on this server)")
    ab.add_argument("--detail-level", default=DEFAULT_DETAIL_LEVEL, choices=DETAIL_LEVELS)
    ab.add_argument("--update", action="store_true", help="refresh an existing benchmark")
    ab.add_argument("--allow-hidden-overlap", action="store_true",
                    help="register even if its scenes overlap another benchmark's hidden scenes over the same data "
                         "(prints a warning per overlap; the other benchmark's hidden scenes lose protection)")
    ab.add_argument("--build-index", action="store_true",
                    help="also build the scorer's on-disk index cache now (else the first scoring builds it)")
    ab.set_defaults(func=_add_benchmark)
    bo = a_sub.add_parser("benchmark-options", help="show or set a benchmark's hidden-set options (docs/HIDDEN.md)")
    bo.add_argument("name")
    bo.add_argument("--ladder", choices=("on", "off"), help="the Ladder: a method's shown score moves only by more "
                                                           "than the margin (SUCTIONBOARD_LADDER_MARGIN)")
    bo.add_argument("--private-split", choices=("on", "off"),
                    help="public feedback on the public part only; the final ranking on the secret private part")
    bo.add_argument("--reveal-private", action="store_true", help="make the private ranking public (cannot be undone)")
    bo.set_defaults(func=_benchmark_options)
    bs = a_sub.add_parser("bootstrap", help="migrate, ensure the admin account (its start-up token replaced: the "
                                            "new one on the last line), register a benchmark unless it is; safe to repeat")
    bs.add_argument("--admin", default="admin", metavar="NAME", help="the administrator account (default: admin)")
    bs.add_argument("--no-token", action="store_true", help="do not mint a token")
    bs.add_argument("--benchmark", default=None, metavar="NAME", help="register this benchmark (with --root)")
    bs.add_argument("--root", default=None, help="the benchmark's dataset folder (with benchmark.json)")
    bs.add_argument("--detail-level", default=DEFAULT_DETAIL_LEVEL, choices=DETAIL_LEVELS)
    bs.set_defaults(func=_bootstrap)

    serve = subparsers.add_parser("serve", help="run the HTTP server (uvicorn)")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=1)
    serve.add_argument("--no-upgrade", action="store_true", help="do not apply migrations at start")
    serve.set_defaults(func=_serve)


def _err(msg: str) -> int:
    print(f"error: {msg}", file=sys.stderr)
    return 1


def _db_upgrade(args: argparse.Namespace) -> int:
    from server import db
    from server.settings import get_settings

    url = get_settings().database_url
    db.upgrade(url, args.revision)
    print(f"database at revision {args.revision}: {_safe_url(url)}")
    return 0


def _safe_url(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def _create_user(args: argparse.Namespace) -> int:
    from server import audit
    from server.bootstrap import ensure_user
    from server.db import session_scope
    from server.security import issue_token_row
    from server.settings import get_settings

    settings = get_settings()
    with session_scope(settings) as s:
        user, created = ensure_user(s, args.name, admin=bool(args.admin))
        if not created:
            return _err(f"user {args.name!r} already exists (use 'admin token {args.name}' for a new token)")
        row, token = issue_token_row(s, user, settings)
        audit.record_cli(s, "user.create", f"user:{user.id}", name=user.name, admin=bool(args.admin))
        audit.record_cli(s, "token.create", f"user:{user.id}", name=user.name, token_prefix=row.prefix)
    print(f"created {'admin' if args.admin else 'user'} {args.name!r}; API token (shown once):")
    print(token)
    return 0


def _token(args: argparse.Namespace) -> int:
    from sqlalchemy import select

    from server import audit
    from server.db import session_scope
    from server.models import User
    from server.security import issue_token_row
    from server.settings import get_settings

    settings = get_settings()
    with session_scope(settings) as s:
        user = s.scalar(select(User).where(User.name == args.name))
        if user is None:
            return _err(f"no user {args.name!r}")
        row, token = issue_token_row(s, user, settings)
        audit.record_cli(s, "token.create", f"user:{user.id}", name=user.name, token_prefix=row.prefix)
    print(f"new API token for {args.name!r} (shown once):")
    print(token)
    return 0


def _set_password(args: argparse.Namespace) -> int:
    """So the first admin (created here, token-only) can log in to the web console."""
    import getpass

    from server import accounts, audit
    from server.db import session_scope
    from server.settings import get_settings

    password = getpass.getpass("new password: ") if sys.stdin.isatty() else sys.stdin.readline().rstrip("\n")
    settings = get_settings()
    try:
        with session_scope(settings) as s:
            user = accounts.find_user(s, args.name)
            if user is None:
                return _err(f"no user {args.name!r}")
            ended = accounts.set_password(s, user, password, settings)
            audit.record_cli(s, "user.set_password", f"user:{user.id}", name=user.name, sessions_ended=ended)
    except accounts.AccountError as exc:
        return _err(str(exc))
    print(f"password of {args.name!r} set")
    return 0


def _add_benchmark(args: argparse.Namespace) -> int:
    from server import audit
    from server.benchmarks import BenchmarkError, register_benchmark
    from server.db import session_scope
    from server.settings import get_settings

    warnings: list[str] = []
    try:
        with session_scope(get_settings()) as s:
            bench = register_benchmark(s, args.name, args.root, args.detail_level, update=args.update,
                                       allow_overlap=args.allow_hidden_overlap, warnings=warnings)
            audit.record_cli(s, "benchmark.update" if args.update else "benchmark.register", f"benchmark:{bench.name}",
                             root=bench.root, detail_level=bench.detail_level,
                             **({"hidden_overlaps": warnings} if warnings else {}))
            summary = (f"benchmark {bench.name!r}: cameras {', '.join(bench.cameras)}; "
                       + ", ".join(f"{k} {len(v)} scenes" for k, v in bench.splits.items())
                       + f"; {bench.views_per_scene} views/scene; gt {bench.gt_sha256}")
    except BenchmarkError as exc:
        return _err(str(exc))
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    print(summary)
    if args.build_index:
        from evaluator.index_cache import prebuild

        built = prebuild(args.root)
        print(f"index cache {built['dir']}: {built['objects']} objects, {built['scenes']} scene/camera pose sets "
              f"in {built['seconds']} s" + (f"; {built['unreadable']} scene(s) unreadable" if built["unreadable"] else ""))
    return 0


def _benchmark_options(args: argparse.Namespace) -> int:
    """Set / show the options as the admin API does (same checks; audited with the actor 'cli')."""
    from sqlalchemy import select

    from server import audit, holdout
    from server.db import session_scope
    from server.models import FULL_DETAIL, Benchmark, utcnow
    from server.settings import get_settings

    settings = get_settings()
    with session_scope(settings) as s:
        bench = s.scalar(select(Benchmark).where(Benchmark.name == args.name))
        if bench is None:
            return _err(f"no benchmark {args.name!r}")
        if args.private_split == "on" and bench.detail_level == FULL_DETAIL:
            return _err(f"benchmark {bench.name!r} is at detail level 'full': a private part needs a lower level")
        _, changed = holdout.set_options(
            s, bench, ladder=None if args.ladder is None else args.ladder == "on",
            private_split=None if args.private_split is None else args.private_split == "on")
        if changed:
            audit.record_cli(s, "benchmark.options", f"benchmark:{bench.name}", changes=changed)
        row = holdout.options_of(s, bench)
        if args.reveal_private:
            if row is None or not row.private_split:
                return _err(f"benchmark {bench.name!r} has no private part")
            if row.private_revealed_at is None:
                row.private_revealed_at = utcnow()
                audit.record_cli(s, "benchmark.reveal_private", f"benchmark:{bench.name}")
        private = holdout.private_scenes(bench, row, settings.private_fraction)
        print(f"benchmark {bench.name!r}: ladder {'on' if row and row.ladder else 'off'} "
              f"(margin {settings.ladder_margin:g}); private part {'on' if row and row.private_split else 'off'} "
              f"({len(private)} of {len(bench.scene_ids())} test scenes"
              + (f", revealed {row.private_revealed_at:%Y-%m-%dT%H:%M:%SZ})" if row and row.private_revealed_at else ")"))
    return 0


def _bootstrap(args: argparse.Namespace) -> int:
    from server.benchmarks import BenchmarkError
    from server.bootstrap import bootstrap
    from server.settings import get_settings

    if (args.benchmark is None) != (args.root is None):
        return _err("--benchmark and --root go together")
    try:
        done = bootstrap(get_settings(), admin=args.admin, token=not args.no_token, benchmark=args.benchmark,
                         root=args.root, detail_level=args.detail_level)
    except (BenchmarkError, ValueError, OSError) as exc:
        return _err(str(exc))
    print(f"admin {args.admin!r}: {'created' if done.admin_created else 'exists'}")
    if done.benchmark is not None:
        print(f"benchmark {done.benchmark!r}: {'registered' if done.benchmark_created else 'registered already'}")
    if done.token is not None:
        print(f"new API token for {args.admin!r} (shown once):")
        print(done.token)
    return 0


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from server import db
    from server.serving import sweep_incoming, uvicorn_options
    from server.settings import get_settings

    settings = get_settings()
    if not args.no_upgrade:
        db.upgrade(settings.database_url)
    swept = sweep_incoming(settings.incoming_dir)  # before any worker serves: no upload is in flight
    if swept:
        print(f"removed {swept} stale partial upload(s) from {settings.incoming_dir}", file=sys.stderr)
    if args.workers > 1 and settings.rate_limit_storage_url.startswith("memory://"):
        print(f"warning: rate limits are kept per worker process (up to {args.workers}x each limit); set "
              "SUCTIONBOARD_RATE_LIMIT_STORAGE_URL=redis://... to share them", file=sys.stderr)
    uvicorn.run("server.main:app_factory", factory=True, host=args.host, port=args.port, workers=args.workers,
                log_level="info", **uvicorn_options(settings))
    return 0
