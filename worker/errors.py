"""How the worker classifies failures: transient (retry), permanent (fail the submission), stop.

:func:`is_transient` decides by what the error IS, not only by its class: SQLite raises
``OperationalError`` both for "database is locked" (transient) and "no such table" (a schema
that does not match: permanent), and PostgreSQL's read-only transaction (SQLSTATE 25006) comes
as ``InternalError``. A transient error is retried and never counts as a crash attempt; a
permanent one fails the submission at once with its reason.
"""

from __future__ import annotations

from kombu.exceptions import OperationalError as KombuOperationalError
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError
from sqlalchemy.exc import DBAPIError, DisconnectionError, InterfaceError
from sqlalchemy.exc import OperationalError as DBOperationalError

#: error classes that MAY be transient (database locked/restarting, broker restarting, network);
#: :func:`is_transient` narrows the database ones down
TRANSIENT_ERRORS: tuple[type[BaseException], ...] = (
    DBOperationalError, InterfaceError, DisconnectionError,
    KombuOperationalError, RedisConnectionError, RedisTimeoutError, ConnectionError, TimeoutError,
)

#: SQLite messages of a database that will be back: locked, busy, read-only for a moment, I/O
SQLITE_TRANSIENT = ("database is locked", "database table is locked", "busy", "readonly database",
                    "read-only database", "disk i/o error", "unable to open database file", "database or disk is full")
#: SQLite messages of a schema that does not match the code (never fixed by waiting)
SQLITE_PERMANENT = ("no such table", "no such column", "has no column named", "malformed", "not a database")
#: PostgreSQL SQLSTATE classes/codes that go away by themselves
PG_TRANSIENT_CLASSES = ("08", "53", "57")  # connection, insufficient resources, operator intervention
PG_TRANSIENT_CODES = ("25006", "40001", "40P01", "55P03", "55006")  # read-only, serialization, deadlock, lock


def _pgcode(exc: BaseException) -> str | None:
    orig = getattr(exc, "orig", None)
    code = getattr(orig, "pgcode", None) or getattr(orig, "sqlstate", None)
    return str(code) if code else None


def is_transient(exc: BaseException) -> bool:
    """True for errors worth retrying (the same work will succeed later), False otherwise."""
    if isinstance(exc, TransientStepError):
        return True
    if isinstance(exc, DBAPIError):
        code = _pgcode(exc)
        if code is not None:
            return code[:2] in PG_TRANSIENT_CLASSES or code in PG_TRANSIENT_CODES
        text = str(getattr(exc, "orig", exc)).lower()
        if any(m in text for m in SQLITE_PERMANENT):
            return False
        if any(m in text for m in SQLITE_TRANSIENT):
            return True
        return bool(exc.connection_invalidated) or isinstance(exc, (DBOperationalError, InterfaceError))
    return isinstance(exc, TRANSIENT_ERRORS)


def is_permanent_db_error(exc: BaseException) -> bool:
    """A database error that waiting will not fix (missing table or column, schema mismatch)."""
    return isinstance(exc, DBAPIError) and not is_transient(exc)


class PermanentFailure(Exception):
    """The submission cannot be evaluated (bad archive, missing dataset file, ...): fail it with this reason."""


class Stop(Exception):
    """The submission was cancelled or superseded while a step was running: drop the work."""


class TransientStepError(Exception):
    """A transient error hit a step after its attempt was counted and before its end could be
    recorded; ``step`` (scene id, or ``VALIDATION_STEP`` / ``AGGREGATION_STEP``) is taken back
    by the retry, so a database hiccup never counts as a crash."""

    def __init__(self, step: int, cause: BaseException) -> None:
        super().__init__(f"step {step}: {type(cause).__name__}: {cause}")
        self.step, self.cause = step, cause


class SubmissionFailed(Exception):
    """Raised by a task that has just failed its submission, so Celery records the task as FAILED
    (monitoring sees it). It is never retried; a duplicate message later finds the submission
    terminal and returns quietly."""
