"""Shared FastAPI dependencies: settings, session, enqueuer, error-response docs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fastapi import HTTPException, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Benchmark
from server.queue import Enqueuer
from server.ratelimit import Limit, Limiter, ServiceLimits, limiter_for
from server.schemas import ErrorOut
from server.security import get_session  # noqa: F401 -- re-export
from server.settings import Settings, get_settings


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_enqueuer(request: Request) -> Enqueuer:
    """The function that hands a submission run to the worker (tests override it)."""
    return request.app.state.enqueuer


@dataclass
class RateLimits:
    """The app's limiter and the service's limits (``app.state.rate_limits``)."""

    limiter: Limiter
    limits: ServiceLimits

    def require(self, limit: Limit, *ids: str, what: str = "attempts") -> None:
        """Count one hit of ``ids`` on ``limit``, or 429 + Retry-After when it is used up."""
        wait = self.limiter.hit(limit, *ids)
        if wait:
            raise too_many(wait, what)


def too_many(wait: int, what: str = "attempts") -> HTTPException:
    return HTTPException(429, headers={"Retry-After": str(wait)}, detail=f"too many {what}; try again in {wait} s")


def get_rate_limits(request: Request) -> RateLimits:
    """One limiter per app (made on first use from the app's settings)."""
    found = getattr(request.app.state, "rate_limits", None)
    if found is None:
        settings: Settings = getattr(request.app.state, "settings", None) or get_settings()
        found = request.app.state.rate_limits = RateLimits(limiter_for(settings), ServiceLimits.from_settings(settings))
    return found


async def app_settings(request: Request) -> Settings:
    """``get_app_settings`` as an async dependency: resolved on the event loop, no thread hop
    (for the endpoints that must stay cheap when refused, log-in and friends)."""
    return request.app.state.settings


async def rate_limits(request: Request) -> RateLimits:
    """``get_rate_limits`` as an async dependency (no thread hop)."""
    return get_rate_limits(request)


def boards_changed(request: Request) -> None:
    """Drop cached leaderboards after a change made through the API."""
    request.app.state.leaderboard_cache.clear()


def benchmark_or_404(session: Session, name: str) -> Benchmark:
    bench = session.scalar(select(Benchmark).where(Benchmark.name == name))
    if bench is None:
        raise HTTPException(404, detail=f"benchmark {name!r} not found")
    return bench


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses=`` entry documenting JSON ``{"detail": ...}`` errors."""
    return {code: {"model": ErrorOut} for code in codes}
