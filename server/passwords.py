"""Password hashing with argon2id (``argon2-cffi``'s ``PasswordHasher``).

Cost parameters come from ``Settings.password_hash_*`` (defaults: argon2-cffi's own, RFC 9106's
low-memory profile: 3 passes over 64 MiB, 4 lanes). Hashes record their parameters, so changing
the settings re-hashes each password at its owner's next login.
"""

from __future__ import annotations

from functools import lru_cache

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from server.settings import Settings


@lru_cache(maxsize=8)
def _hasher(time_cost: int, memory_kib: int, parallelism: int) -> PasswordHasher:
    return PasswordHasher(time_cost=time_cost, memory_cost=memory_kib, parallelism=parallelism)


def hasher(settings: Settings) -> PasswordHasher:
    return _hasher(settings.password_hash_time_cost, settings.password_hash_memory_kib, settings.password_hash_parallelism)


def hash_password(password: str, settings: Settings) -> str:
    """The argon2id PHC string of ``password`` (salted; what ``users.password_hash`` stores)."""
    return hasher(settings).hash(password)


def verify_password(stored_hash: str | None, password: str, settings: Settings) -> bool:
    """True when ``password`` matches ``stored_hash``. Without a hash (token-only accounts, unknown
    names) a dummy hash is verified instead, so those answers take as long as a wrong password."""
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
