"""The FastAPI application: ``create_app(settings)`` (API under /api/v1, docs at /docs, web pages;
security headers on every response: ``server.headers``)."""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from sqlalchemy.exc import OperationalError, TimeoutError as PoolTimeout
from sqlalchemy.orm import sessionmaker

from evaluator import __version__ as evaluator_version
from server.api import api_router
from server.api.deps import RateLimits
from server.db import get_engine
from server.headers import SecurityHeaders, swagger_page
from server.leaderboard import LeaderboardCache
from server.queue import make_enqueuer
from server.ratelimit import ServiceLimits, limiter_for
from server.settings import Settings, get_settings

log = logging.getLogger(__name__)


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
        parts.append(f"{loc or 'request'}: {err.get('msg', 'invalid')}")
    return "invalid request: " + "; ".join(parts)


def _include_web(app: FastAPI) -> None:
    """Mount the web pages (``web.routes``) when that module exists."""
    try:
        from web.routes import STATIC_DIR, router as web_router
    except ModuleNotFoundError as exc:
        if exc.name in ("web", "web.routes"):
            log.info("web pages not installed (web.routes missing); serving the API only")
            return
        raise
    from fastapi.staticfiles import StaticFiles

    app.mount("/static", StaticFiles(directory=str(STATIC_DIR)), name="static")
    app.include_router(web_router)


def create_app(settings: Settings | None = None, *, include_web: bool = True) -> FastAPI:
    """Build the app for ``settings`` (default: environment). The database must be migrated."""
    settings = settings or get_settings()
    app = FastAPI(
        title="SuctionBoard",
        version=evaluator_version,
        description="Evaluation server and leaderboards of the SuctionNet-1Billion suction benchmark.",
        docs_url=None,  # served below, with its own Content-Security-Policy
        redoc_url=None,  # ReDoc needs inline styles and web fonts from elsewhere: /docs is the one API page
        openapi_url="/openapi.json",
    )
    app.add_middleware(SecurityHeaders)

    @app.get("/docs", include_in_schema=False)
    async def _docs() -> HTMLResponse:
        return swagger_page(app.openapi_url or "/openapi.json", f"{app.title} - Swagger UI")

    app.state.settings = settings
    app.state.sessionmaker = sessionmaker(bind=get_engine(settings), expire_on_commit=False)
    app.state.enqueuer = make_enqueuer(settings)
    app.state.leaderboard_cache = LeaderboardCache(ttl_seconds=settings.leaderboard_cache_seconds, settings=settings)
    app.state.rate_limits = RateLimits(limiter_for(settings), ServiceLimits.from_settings(settings))
    settings.incoming_dir.mkdir(parents=True, exist_ok=True)

    @app.exception_handler(RequestValidationError)
    async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": _validation_message(exc), "errors": _jsonable(exc.errors())})

    @app.exception_handler(OperationalError)
    @app.exception_handler(PoolTimeout)
    async def _database_unavailable(_request: Request, exc: Exception) -> JSONResponse:
        # locked (busy timeout passed), read-only, or unreachable: the client may retry shortly
        log.warning("database unavailable: %s", str(exc).splitlines()[0][:200])
        return JSONResponse(status_code=503, headers={"Retry-After": str(settings.db_retry_after)},
                            content={"detail": "the database is busy or unavailable; retry shortly"})

    @app.exception_handler(Exception)
    async def _unexpected(_request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error", exc_info=exc)
        return JSONResponse(status_code=500, content={"detail": "internal server error"})

    app.include_router(api_router)
    if include_web:
        _include_web(app)
    return app


def _jsonable(errors: Any) -> Any:
    from fastapi.encoders import jsonable_encoder

    try:
        return jsonable_encoder(errors)
    except Exception:  # noqa: BLE001 -- any error while encoding the validation details: answer without them
        return None


def app_factory() -> FastAPI:
    """Zero-argument factory for ``uvicorn --factory server.main:app_factory``."""
    return create_app()
