"""Password hashing with argon2id (``argon2-cffi``'s ``PasswordHasher``) in ONE bounded pool per process.

Cost parameters come from ``Settings.password_hash_*`` (defaults: OWASP's minimum argon2id
profile, 2 passes over 19 MiB, 1 lane). Hashes record their parameters, so changing the settings
re-hashes each password at its owner's next login.

Every hash runs in the process's hashing pool: ``password_hash_concurrency`` long-lived threads
(lowered CPU priority, so a flood of log-ins leaves the cores to the rest of the site) and at most
``password_hash_queue`` more hashes waiting. Requests await the pool (``HashSlot``) instead of
holding a request thread; a request that finds the pool full gets :class:`HashingBusy` (503 +
Retry-After), it never queues without bound.

Memory: argon2 allocates its 19 MiB buffer with ``malloc``. glibc serves such a block from the
calling thread's arena and, after the first free, raises its mmap threshold above 19 MiB, so every
thread that ever hashed kept a 19 MiB arena (issue 24: +270 MiB after 20 log-ins). The pool sets
a fixed mmap threshold (``mallopt(M_MMAP_THRESHOLD)``) when it starts, so each buffer is mapped
for the hash and unmapped after it: a flood costs at most concurrency x memory, and gives it back.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import logging
import os
import platform
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from functools import lru_cache
from typing import Any, TypeVar

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from server.settings import Settings

log = logging.getLogger(__name__)
T = TypeVar("T")

#: glibc's mallopt parameter number of M_MMAP_THRESHOLD (malloc.h)
_M_MMAP_THRESHOLD = -3
#: blocks of at least this size are mmapped (and returned to the system when freed)
MMAP_THRESHOLD_BYTES = 1024 * 1024


class HashingBusy(RuntimeError):
    """The hashing pool and its queue are full: answer 503 with ``Retry-After: retry_after``."""

    def __init__(self, retry_after: int) -> None:
        super().__init__("the server is busy checking passwords; try again shortly")
        self.retry_after = retry_after


@lru_cache(maxsize=8)
def _hasher(time_cost: int, memory_kib: int, parallelism: int) -> PasswordHasher:
    return PasswordHasher(time_cost=time_cost, memory_cost=memory_kib, parallelism=parallelism)


def hasher(settings: Settings) -> PasswordHasher:
    return _hasher(settings.password_hash_time_cost, settings.password_hash_memory_kib, settings.password_hash_parallelism)


def return_large_blocks_to_the_system(threshold: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold at ``threshold`` bytes (no-op elsewhere); True when set."""
    if not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold)))
    except (OSError, AttributeError):
        return False


def _lower_priority(nice: int) -> None:
    """Pool thread initializer: Linux niceness is per thread, so only the hashing threads yield."""
    if nice and sys.platform.startswith("linux"):
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
        except OSError:
            pass


class HashPool:
    """``workers`` hashing threads; at most ``workers + queue`` hashes admitted at once."""

    def __init__(self, workers: int, queue: int, retry_after: int, nice: int) -> None:
        return_large_blocks_to_the_system()
        self._executor = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="argon2",
                                            initializer=_lower_priority, initargs=(nice,))
        self._admitted = threading.BoundedSemaphore(workers + queue)
        self.retry_after = retry_after

    def admit(self, wait: bool = False) -> None:
        """Take one admission (``wait``: block for it, else raise :class:`HashingBusy`)."""
        if not self._admitted.acquire(blocking=wait):
            raise HashingBusy(self.retry_after)

    def release(self) -> None:
        self._admitted.release()

    def submit(self, fn: Callable[..., T], *args: Any) -> Future[T]:
        return self._executor.submit(fn, *args)


_POOLS: dict[tuple[int, int, int, int], HashPool] = {}
_POOLS_LOCK = threading.Lock()


def pool(settings: Settings) -> HashPool:
    """This process's hashing pool for ``settings`` (created on first use)."""
    key = (settings.password_hash_concurrency, settings.password_hash_queue, settings.password_hash_retry_after,
           settings.password_hash_nice)
    with _POOLS_LOCK:
        found = _POOLS.get(key)
        if found is None:
            found = _POOLS[key] = HashPool(*key)
        return found


def _hash(password: str, settings: Settings) -> str:
    return hasher(settings).hash(password)


def _verify(stored_hash: str | None, password: str, settings: Settings) -> bool:
    target = stored_hash or _dummy_hash(settings.password_hash_time_cost, settings.password_hash_memory_kib,
                                        settings.password_hash_parallelism)
    try:
        ok = hasher(settings).verify(target, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False
    return bool(ok) and stored_hash is not None


class HashSlot:
    """One admission to the hashing pool, for the hashes of one request (``async with``).

    Entering raises :class:`HashingBusy` when the pool is full; the hashes themselves run in the
    pool's threads and are awaited, so the event loop and the request threads stay free."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self._pool = pool(settings)

    async def __aenter__(self) -> HashSlot:
        self._pool.admit()
        return self

    async def __aexit__(self, *_: object) -> None:
        self._pool.release()

    async def hash(self, password: str) -> str:
        return await asyncio.wrap_future(self._pool.submit(_hash, password, self.settings))

    async def verify(self, stored_hash: str | None, password: str) -> bool:
        return await asyncio.wrap_future(self._pool.submit(_verify, stored_hash, password, self.settings))


def _blocking(settings: Settings, fn: Callable[..., T], *args: Any) -> T:
    p = pool(settings)
    p.admit(wait=True)
    try:
        return p.submit(fn, *args).result()
    finally:
        p.release()


def hash_password(password: str, settings: Settings) -> str:
    """The argon2id PHC string of ``password`` (salted; what ``users.password_hash`` stores).
    Blocking form for the CLI and admin calls: waits for a place in the pool."""
    return _blocking(settings, _hash, password, settings)


def verify_password(stored_hash: str | None, password: str, settings: Settings) -> bool:
    """True when ``password`` matches ``stored_hash``. Without a hash (token-only accounts, unknown
    names) a dummy hash is verified instead, so those answers take as long as a wrong password."""
    return _blocking(settings, _verify, stored_hash, password, settings)


def needs_rehash(stored_hash: str, settings: Settings) -> bool:
    """True when the hash was made with other parameters than the current settings'."""
    return hasher(settings).check_needs_rehash(stored_hash)


@lru_cache(maxsize=8)
def _dummy_hash(time_cost: int, memory_kib: int, parallelism: int) -> str:
    return _hasher(time_cost, memory_kib, parallelism).hash("suctionboard-dummy-password")
