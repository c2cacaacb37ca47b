"""``GET /api/v1/me``: who the token belongs to."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from server.api.deps import errors
from server.models import User
from server.schemas import UserOut
from server.security import require_user

router = APIRouter(tags=["users"])


@router.get("/me", response_model=UserOut, responses=errors(401))
def me(user: User = Depends(require_user)) -> UserOut:
    return UserOut(id=user.id, name=user.name, is_admin=user.is_admin)
