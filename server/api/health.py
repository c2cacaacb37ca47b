"""``GET /api/v1/health`` and ``GET /api/v1/setup`` (the demo's background set-up progress)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from sqlalchemy import text
from sqlalchemy.orm import Session

from evaluator import __version__ as evaluator_version
from evaluator.protocol import PROTOCOL_ID
from server.api.deps import get_app_settings
from server.schemas import HealthOut
from server.security import get_session
from server.settings import Settings
from server.setup_status import read_status

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthOut)
def health(session: Session = Depends(get_session)) -> HealthOut:
    """Liveness plus a database round trip."""
    try:
        session.execute(text("SELECT 1"))
        database = "ok"
    except Exception as exc:  # noqa: BLE001 -- reported, not raised
        database = f"error: {type(exc).__name__}"
    return HealthOut(status="ok", version=evaluator_version, protocol_id=PROTOCOL_ID, database=database)


@router.get("/setup")
def setup_progress(settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """Progress of ``suctionboard up``'s background set-up (benchmark generation, baseline
    seeding): ``{stage, message, done, total, benchmark, updated_at}``; stage ``"none"`` when this
    deployment was not started by ``suctionboard up``. Public, and carries no paths."""
    return read_status(settings.data_dir)
