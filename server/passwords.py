"""Password hashing with argon2id (``argon2-cffi``'s ``PasswordHasher``).

Cost parameters come from ``Settings.password_hash_*`` (defaults: OWASP's minimum argon2id
profile, 2 passes over 19 MiB, 1 lane). Hashes record their parameters, so changing the settings
re-hashes each password at its owner's next login. At most ``password_hash_concurrency`` hashes
are computed at once in a process (the others wait), so the memory that log-in and sign-up
requests can make the server allocate is bounded whatever their number.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from functools import lru_cache

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from server.settings import Settings


@lru_cache(maxsize=8)
def _hasher(time_cost: int, memory_kib: int, parallelism: int) -> PasswordHasher:
    return PasswordHasher(time_cost=time_cost, memory_cost=memory_kib, parallelism=parallelism)


_SLOTS: dict[int, threading.BoundedSemaphore] = {}
_SLOTS_LOCK = threading.Lock()


@contextmanager
def _slot(settings: Settings):
    """Hold one of the ``password_hash_concurrency`` hashing slots of this process."""
    with _SLOTS_LOCK:
        sem = _SLOTS.setdefault(settings.password_hash_concurrency,
                                threading.BoundedSemaphore(settings.password_hash_concurrency))
    with sem:
        yield


def hasher(settings: Settings) -> PasswordHasher:
    return _hasher(settings.password_hash_time_cost, settings.password_hash_memory_kib, settings.password_hash_parallelism)


def hash_password(password: str, settings: Settings) -> str:
    """The argon2id PHC string of ``password`` (salted; what ``users.password_hash`` stores)."""
    with _slot(settings):
        return hasher(settings).hash(password)


def verify_password(stored_hash: str | None, password: str, settings: Settings) -> bool:
    """True when ``password`` matches ``stored_hash``. Without a hash (token-only accounts, unknown
    names) a dummy hash is verified instead, so those answers take as long as a wrong password."""
    with _slot(settings):
        target = stored_hash or _dummy_hash(settings.password_hash_time_cost, settings.password_hash_memory_kib,
                                            settings.password_hash_parallelism)
        try:
            ok = hasher(settings).verify(target, password)
        except (VerifyMismatchError, VerificationError, InvalidHashError):
            return False
    return bool(ok) and stored_hash is not None


def needs_rehash(stored_hash: str, settings: Settings) -> bool:
    """True when the hash was made with other parameters than the current settings'."""
    return hasher(settings).check_needs_rehash(stored_hash)


@lru_cache(maxsize=8)
def _dummy_hash(time_cost: int, memory_kib: int, parallelism: int) -> str:
    return _hasher(time_cost, memory_kib, parallelism).hash("suctionboard-dummy-password")
