"""THE start-up bootstrap: migrate the database, make sure the admin account exists (and mint it a
token), register a benchmark folder unless it already is. Idempotent: a second run changes nothing
but the token: the admin's start-up token (named :data:`STARTUP_TOKEN_NAME`) is REPLACED, the
previous one revoked, so restarts do not pile up live 365-day admin tokens. Every change is in the
audit log (actor ``cli``).

Used by ``suctionboard admin bootstrap`` (``server/cli.py``), which ``suctionboard up``
(``suctionboard/launcher.py``) runs before the services start, and by the demo set-up
(``suctionboard/seeding.py``) to register the generated benchmark. ``admin create-user`` and
``admin add-benchmark`` are the strict one-off forms (they refuse what already exists).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sqlalchemy.orm import Session

from server.models import DEFAULT_DETAIL_LEVEL, Benchmark, User
from server.settings import Settings

ADMIN_NAME = "admin"
#: the name of the admin token each start-up mints (and of the one it revokes)
STARTUP_TOKEN_NAME = "start-up"


@dataclass
class Bootstrapped:
    """What :func:`bootstrap` did: the admin's new token (None when not asked for), whether the
    admin account and the benchmark were created by this run, and the benchmark's name."""

    token: str | None
    admin_created: bool
    benchmark: str | None = None
    benchmark_created: bool = False


def ensure_user(session: Session, name: str, *, admin: bool) -> tuple[User, bool]:
    """The user ``name`` (case-insensitive), created if missing; ``(user, created)``."""
    from server.accounts import find_user

    user = find_user(session, name)
    if user is not None:
        return user, False
    user = User(name=name, is_admin=admin)
    session.add(user)
    session.flush()
    return user, True


def ensure_benchmark(session: Session, name: str, root: str | Path,
                     detail_level: str = DEFAULT_DETAIL_LEVEL) -> tuple[Benchmark, bool]:
    """Benchmark ``name``, registered from ``root`` if it is not yet; ``(benchmark, created)``.
    An existing one is left as it is (``admin add-benchmark --update`` refreshes it)."""
    from sqlalchemy import select

    from server.benchmarks import register_benchmark

    bench = session.scalar(select(Benchmark).where(Benchmark.name == name))
    if bench is not None:
        return bench, False
    return register_benchmark(session, name, root, detail_level), True


def bootstrap(settings: Settings, *, admin: str | None = ADMIN_NAME, token: bool = True,
              benchmark: str | None = None, root: str | Path | None = None,
              detail_level: str = DEFAULT_DETAIL_LEVEL, migrate: bool = True) -> Bootstrapped:
    """Migrate (unless ``migrate=False``), ensure the admin account ``admin`` (None: skip) with a new
    token when ``token``, and register ``benchmark`` from ``root`` unless it exists. One transaction
    after the migration; raises ``server.benchmarks.BenchmarkError`` for an unreadable dataset."""
    from server import audit, db
    from server.db import session_scope

    if benchmark is not None and root is None:
        raise ValueError("a benchmark to register needs its dataset root")
    if migrate:
        db.upgrade(settings.database_url)
    out = Bootstrapped(token=None, admin_created=False, benchmark=benchmark)
    with session_scope(settings) as s:
        if admin is not None:
            user, out.admin_created = ensure_user(s, admin, admin=True)
            if not user.is_admin:
                raise ValueError(f"user {admin!r} exists but is not an administrator")
            if out.admin_created:
                audit.record_cli(s, "user.create", f"user:{user.id}", name=user.name, admin=True)
            if token:
                out.token = replace_startup_token(s, user, settings)
        if benchmark is not None:
            bench, out.benchmark_created = ensure_benchmark(s, benchmark, root, detail_level)  # type: ignore[arg-type]
            if out.benchmark_created:
                audit.record_cli(s, "benchmark.register", f"benchmark:{bench.name}", root=bench.root,
                                 detail_level=bench.detail_level)
    return out


def replace_startup_token(session: Session, user: User, settings: Settings) -> str:
    """Revoke ``user``'s live start-up tokens and mint a new one (audited); returns its plaintext.
    (Tokens are stored hashed, so the previous one cannot be handed out again.)"""
    from sqlalchemy import select

    from server import audit
    from server.models import ApiToken
    from server.security import issue_token_row

    old = session.scalars(select(ApiToken).where(ApiToken.user_id == user.id, ApiToken.name == STARTUP_TOKEN_NAME,
                                                 ApiToken.revoked.is_(False))).all()
    for row in old:
        row.revoked = True
    row, token = issue_token_row(session, user, settings, STARTUP_TOKEN_NAME)
    audit.record_cli(session, "token.replace", f"user:{user.id}", name=user.name, token_name=STARTUP_TOKEN_NAME,
                     token_prefix=row.prefix, revoked=[r.prefix for r in old])
    return token
