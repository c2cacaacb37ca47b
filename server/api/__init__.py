"""HTTP API under ``/api/v1``: one router per resource, assembled in ``api_router``."""

from fastapi import APIRouter

from server.api import admin, auth, benchmarks, health, leaderboards, submissions, users
from server.api import holdout, pins

api_router = APIRouter(prefix="/api/v1")
api_router.include_router(health.router)
api_router.include_router(auth.router)
api_router.include_router(users.router)
api_router.include_router(benchmarks.router)
api_router.include_router(submissions.router)
api_router.include_router(leaderboards.router)
api_router.include_router(pins.router)
api_router.include_router(admin.router)
api_router.include_router(holdout.router)
