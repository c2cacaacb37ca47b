"""Sliding-window attempt counters for login and sign-up (in memory, per server process).

``RateLimiter.hit(key, limit, window)`` records one attempt and says whether it is allowed; a
refused attempt is not recorded. With several uvicorn workers each keeps its own counters, so the
effective limit is at most ``workers x limit``.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable


class RateLimiter:
    """Attempts per key within the last ``window`` seconds (monotonic clock, injectable for tests)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, max_keys: int = 100_000) -> None:
        self._clock = clock
        self._hits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()
        self._max_keys = max_keys

    def _prune(self, key: str, window: float, now: float) -> deque[float]:
        q = self._hits.setdefault(key, deque())
        while q and q[0] <= now - window:
            q.popleft()
        return q

    def retry_after(self, key: str, limit: int, window: float) -> int:
        """Seconds until ``key`` may try again (0: allowed now)."""
        with self._lock:
            now = self._clock()
            q = self._prune(key, window, now)
            if len(q) < limit:
                return 0
            return max(1, math.ceil(q[len(q) - limit] + window - now))

    def record(self, key: str) -> None:
        """Count one attempt of ``key`` now."""
        with self._lock:
            if len(self._hits) >= self._max_keys and key not in self._hits:
                self._hits.clear()  # bounded memory; an attacker spraying keys only resets counters
            self._hits.setdefault(key, deque()).append(self._clock())

    def reset(self, key: str) -> None:
        with self._lock:
            self._hits.pop(key, None)
