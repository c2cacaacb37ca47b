"""How the worker classifies failures: transient (retry), permanent (fail the submission), stop."""

from __future__ import annotations

from kombu.exceptions import OperationalError as KombuOperationalError
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError
from sqlalchemy.exc import DisconnectionError, InterfaceError
from sqlalchemy.exc import OperationalError as DBOperationalError

#: errors that go away by themselves (database locked/restarting, broker restarting, network):
#: the task is retried with exponential backoff
TRANSIENT_ERRORS: tuple[type[BaseException], ...] = (
    DBOperationalError, InterfaceError, DisconnectionError,
    KombuOperationalError, RedisConnectionError, RedisTimeoutError, ConnectionError, TimeoutError,
)


class PermanentFailure(Exception):
    """The submission cannot be evaluated (bad archive, missing dataset file, ...): fail it with this reason."""


class Stop(Exception):
    """The submission was cancelled or superseded while a step was running: drop the work."""
