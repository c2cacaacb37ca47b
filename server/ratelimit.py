"""The service's one request limiter (log-in, sign-up, password changes, tokens, pins, the 3-D view),
built on the ``limits`` library's moving-window strategy.

Storage (``Settings.rate_limit_storage_url``): ``memory://`` keeps the windows in this process
(each uvicorn worker counts on its own, so with ``--workers N`` a limit allows up to N times its
amount); a ``redis://`` URL keeps them in Redis, shared by every worker process and expired by
Redis itself.

The in-memory storage is :class:`BoundedMemoryStorage`: ``limits``' ``MemoryStorage`` trims
expired hits but keeps every key it ever saw (an empty list per key), so a stream of distinct
names grew it forever. This one drops empty windows at least every ``SWEEP_SECONDS`` and holds at
most ``max_keys`` windows: at the cap a request needing a NEW window is refused (429) rather than
allowed or allowed to evict anyone's counters, so spraying keys can neither grow memory nor reset
a guesser's count.

Callers check the cheapest, broadest key first (per address) and stop at the first refusal, so a
request already over its address's limit creates no per-name window at all.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from limits import RateLimitItem, RateLimitItemPerSecond
from limits.storage import MemoryStorage, Storage, storage_from_string
from limits.strategies import MovingWindowRateLimiter

if TYPE_CHECKING:
    from server.settings import Settings

#: at least this often (seconds, on a hit) the memory storage drops windows whose hits all expired
SWEEP_SECONDS = 10.0


class BoundedMemoryStorage(MemoryStorage):
    """``limits``' memory storage with empty windows dropped and at most ``max_keys`` windows."""

    STORAGE_SCHEME = ["bounded-memory"]

    def __init__(self, uri: str | None = None, max_keys: int = 50_000, **options: str) -> None:
        super().__init__(uri, **options)
        self.max_keys = int(max_keys)
        self.full = 0  # refusals because the cap was reached (for tests and logs)
        self._sweep_lock = threading.Lock()
        self._last_sweep = time.monotonic()

    def drop_empty(self) -> int:
        """Remove windows without a live hit; how many were removed."""
        now = time.time()
        dropped = 0
        for key in list(self.events):
            with self.locks[key]:
                events = self.events.get(key)
                if not events or events[0].expiry <= now:  # newest first: all expired
                    self.events.pop(key, None)
                    self.locks.pop(key, None)
                    dropped += 1
        return dropped

    def _sweep(self, force: bool = False) -> None:
        if not force and time.monotonic() - self._last_sweep < SWEEP_SECONDS:
            return
        if self._sweep_lock.acquire(blocking=False):
            try:
                self._last_sweep = time.monotonic()
                self._MemoryStorage__expire_events()  # type: ignore[attr-defined]  # counters and hits
                self.drop_empty()
            finally:
                self._sweep_lock.release()

    def _MemoryStorage__schedule_expiry(self) -> None:
        """Replaces the parent's: it started a timer thread 10 ms after every hit that scanned every
        key under the GIL (with tens of thousands of keys, most of the server's time); here the
        scan runs inline at most every ``SWEEP_SECONDS``. Windows stay exact without it: the
        moving window and the counters compare their own timestamps."""
        self._sweep()

    def acquire_entry(self, key: str, limit: int, expiry: int, amount: int = 1) -> bool:
        self._sweep()
        if key not in self.events and len(self.events) >= self.max_keys:
            self._sweep(force=True)
            if len(self.events) >= self.max_keys:
                self.full += 1
                return False
        return super().acquire_entry(key, limit, expiry, amount)

    def keys(self) -> int:
        """Windows held now."""
        return len(self.events)


@dataclass(frozen=True)
class Limit:
    """At most ``amount`` hits per ``seconds`` for each key of ``scope`` (e.g. ``"login-ip"``)."""

    scope: str
    amount: int
    seconds: int

    def item(self) -> RateLimitItem:
        return RateLimitItemPerSecond(self.amount, self.seconds, namespace=self.scope)


class Limiter:
    """Moving-window limits over one storage (see the module docstring)."""

    def __init__(self, storage_url: str = "memory://", max_keys: int = 50_000) -> None:
        if storage_url.startswith("memory://"):
            self.storage: Storage = BoundedMemoryStorage(max_keys=max_keys)
        else:
            self.storage = storage_from_string(storage_url)
        self._strategy = MovingWindowRateLimiter(self.storage)

    def hit(self, limit: Limit, *ids: str) -> int:
        """Count one hit if allowed: 0, else the seconds until one would be (nothing counted)."""
        item = limit.item()
        if self._strategy.hit(item, *ids):
            return 0
        return self._wait(limit, item, *ids)

    def check(self, limit: Limit, *ids: str) -> int:
        """0 when a hit would be allowed now, else the seconds to wait (nothing counted)."""
        item = limit.item()
        if self._strategy.test(item, *ids):
            return 0
        return self._wait(limit, item, *ids)

    def count(self, limit: Limit, *ids: str) -> int:
        """Hits of ``ids`` in the current window."""
        return limit.amount - self._strategy.get_window_stats(limit.item(), *ids).remaining

    def clear(self, limit: Limit, *ids: str) -> None:
        self._strategy.clear(limit.item(), *ids)

    def _wait(self, limit: Limit, item: RateLimitItem, *ids: str) -> int:
        stats = self._strategy.get_window_stats(item, *ids)
        if stats.remaining > 0:  # refused with room left: the memory storage is at its key cap
            return limit.seconds
        return max(1, math.ceil(stats.reset_time - time.time()))

    def keys(self) -> int | None:
        """Windows held in this process (None for a shared storage)."""
        return self.storage.keys() if isinstance(self.storage, BoundedMemoryStorage) else None


@dataclass(frozen=True)
class ServiceLimits:
    """Every limit of the service, from ``Settings`` (the one place their numbers are read)."""

    login_ip: Limit
    login_pair: Limit  # failed log-ins per (account name, address)
    login_account: Limit  # failed log-ins per account name from unknown addresses
    known_address: Limit  # one hit = this address logged into this account (kept for days)
    signup_ip: Limit
    signup_name: Limit
    password_change: Limit
    token_create: Limit
    pin_change: Limit
    view3d_anonymous: Limit
    view3d_user: Limit

    @classmethod
    def from_settings(cls, s: Settings) -> ServiceLimits:
        w = s.rate_limit_window_seconds
        return cls(
            login_ip=Limit("login-ip", s.login_attempts_per_ip, w),
            login_pair=Limit("login-name-ip", s.login_attempts_per_account, w),
            login_account=Limit("login-name", s.login_attempts_per_account_total, w),
            known_address=Limit("login-known", 1, s.login_known_address_days * 86400),
            signup_ip=Limit("signup-ip", s.signup_attempts_per_ip, w),
            signup_name=Limit("signup-name", s.signup_attempts_per_ip, w),
            password_change=Limit("password-change", s.password_changes_per_account, w),
            token_create=Limit("token-create", s.token_creations_per_user, w),
            pin_change=Limit("pin-change", s.pin_changes_per_user, w),
            view3d_anonymous=Limit("view3d-ip", s.view3d_anonymous_per_minute, 60),
            view3d_user=Limit("view3d-user", s.view3d_user_per_minute, 60),
        )


def limiter_for(settings: Settings) -> Limiter:
    """A limiter on ``settings.rate_limit_storage_url`` (one per app, made in ``create_app``)."""
    return Limiter(settings.rate_limit_storage_url, settings.rate_limit_max_keys)
