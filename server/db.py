"""Database engine, sessions and migrations.

SQLite files are opened with WAL journaling and a busy timeout so the server and worker
processes can share one file. The schema is created ONLY by the Alembic migrations in
``server/migrations`` (``upgrade(url)``), never by ``create_all``.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from server.settings import Settings, get_settings

PACKAGE_DIR = Path(__file__).resolve().parent
MIGRATIONS_DIR = PACKAGE_DIR / "migrations"
ALEMBIC_INI = PACKAGE_DIR / "alembic.ini"
SQLITE_BUSY_TIMEOUT_MS = 30_000  # default of make_engine; the server uses settings.db_busy_timeout

_engines: dict[str, Engine] = {}
_lock = threading.Lock()


def _is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def _sqlite_pragmas(busy_timeout_ms: int):
    def on_connect(dbapi_conn, _record) -> None:
        cur = dbapi_conn.cursor()
        try:
            cur.execute("PRAGMA journal_mode=WAL")
        except Exception:  # noqa: BLE001 -- a read-only file keeps its journal mode; requests then get 503
            pass
        cur.execute(f"PRAGMA busy_timeout={busy_timeout_ms}")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()
    return on_connect


def make_engine(url: str, busy_timeout_ms: int = SQLITE_BUSY_TIMEOUT_MS) -> Engine:
    """A new engine for ``url`` (SQLite: WAL, busy timeout, foreign keys; parent dir created).

    ``busy_timeout_ms`` bounds how long a statement waits for a lock (SQLite busy timeout,
    PostgreSQL ``lock_timeout``) before it fails with ``OperationalError`` (the API's 503).
    """
    if _is_sqlite(url):
        db = make_url(url).database
        if db and db != ":memory:":
            Path(db).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000})
        event.listen(engine, "connect", _sqlite_pragmas(busy_timeout_ms))
        return engine
    connect_args = {"options": f"-c lock_timeout={int(busy_timeout_ms)}"} if make_url(url).get_backend_name() == "postgresql" else {}
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20, connect_args=connect_args)


def get_engine(settings: Settings | None = None) -> Engine:
    """Process-wide cached engine for the settings' ``database_url``."""
    settings = settings or get_settings()
    url = settings.database_url
    with _lock:
        engine = _engines.get(url)
        if engine is None:
            engine = _engines[url] = make_engine(url, int(settings.db_busy_timeout * 1000))
        return engine


def dispose_engines(close: bool = True) -> None:
    """Drop every cached engine (tests, process fork). After a fork pass ``close=False``: the
    child must not close connections that still belong to the parent."""
    with _lock:
        for engine in _engines.values():
            engine.dispose(close=close)
        _engines.clear()


def session_factory(settings: Settings | None = None) -> sessionmaker[Session]:
    """A ``sessionmaker`` bound to the cached engine (``expire_on_commit=False``)."""
    return sessionmaker(bind=get_engine(settings), expire_on_commit=False)


@contextmanager
def session_scope(settings: Settings | None = None) -> Iterator[Session]:
    """``with session_scope() as s:`` commits on success, rolls back on error, always closes."""
    session = session_factory(settings)()
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()


def alembic_config(url: str):
    """Alembic ``Config`` pointing at the packaged migrations and ``url``."""
    from alembic.config import Config

    cfg = Config(str(ALEMBIC_INI)) if ALEMBIC_INI.is_file() else Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str | None = None, revision: str = "head") -> None:
    """Run the Alembic migrations up to ``revision`` on ``url`` (default: settings' database)."""
    from alembic import command

    url = url or get_settings().database_url
    if _is_sqlite(url):
        db = make_url(url).database
        if db and db != ":memory:":
            Path(db).parent.mkdir(parents=True, exist_ok=True)
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    """Run the migrations down to ``revision``."""
    from alembic import command

    command.downgrade(alembic_config(url), revision)
