"""Shared FastAPI dependencies: settings, session, enqueuer, error-response docs."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.models import Benchmark
from server.queue import Enqueuer
from server.schemas import ErrorOut
from server.security import get_session  # noqa: F401  (re-export)
from server.settings import Settings


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_enqueuer(request: Request) -> Enqueuer:
    """The function that hands a submission run to the worker (tests override it)."""
    return request.app.state.enqueuer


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
