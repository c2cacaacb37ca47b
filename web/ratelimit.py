"""A per-client sliding-window request limiter for the anonymous-facing heavy endpoints (3-D view).

In-process and per server process (each uvicorn worker counts on its own): enough to stop one
client from monopolising the CPU; keys are ``"ip:<address>"`` for anonymous requests and
``"user:<id>"`` for signed-in ones. Times in seconds.
"""

from __future__ import annotations

import threading
import time
from collections import deque

MAX_KEYS = 10_000  # beyond this many tracked clients the oldest windows are dropped


class RateLimiter:
    """``allow(key, limit)`` -> (allowed, retry_after_seconds) for at most ``limit`` calls per ``window`` s."""

    def __init__(self, window: float = 60.0) -> None:
        self.window = window
        self._hits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def allow(self, key: str, limit: int, now: float | None = None) -> tuple[bool, int]:
        now = time.monotonic() if now is None else now
        with self._lock:
            hits = self._hits.get(key)
            if hits is None:
                if len(self._hits) >= MAX_KEYS:
                    self._prune(now)
                hits = self._hits[key] = deque()
            while hits and now - hits[0] >= self.window:
                hits.popleft()
            if len(hits) >= limit:
                return False, max(1, int(self.window - (now - hits[0])) + 1)
            hits.append(now)
            return True, 0

    def _prune(self, now: float) -> None:
        for key in [k for k, h in self._hits.items() if not h or now - h[-1] >= self.window]:
            del self._hits[key]
        while len(self._hits) >= MAX_KEYS:
            self._hits.pop(next(iter(self._hits)))
