"""``GET /api/v1/health``."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from sqlalchemy import text
from sqlalchemy.orm import Session

from evaluator import __version__ as evaluator_version
from evaluator.protocol import PROTOCOL_ID
from server.schemas import HealthOut
from server.security import get_session

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthOut)
def health(session: Session = Depends(get_session)) -> HealthOut:
    """Liveness plus a database round trip."""
    try:
        session.execute(text("SELECT 1"))
        database = "ok"
    except Exception as exc:  # noqa: BLE001 - reported, not raised
        database = f"error: {type(exc).__name__}"
    return HealthOut(status="ok", version=evaluator_version, protocol_id=PROTOCOL_ID, database=database)
