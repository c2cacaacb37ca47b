"""The hidden-set options of a benchmark (``server/holdout.py``): admins set the Ladder and the
private part (``/admin/benchmarks/{name}/options``), see the private ranking, and reveal it
(audited); the private ranking is public (``/leaderboards/{benchmark}/private``) once revealed.
The partition's secret and the private scene ids never leave these admin answers' server side:
the admin answer gives the private scenes' count per split, never the secret."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from pydantic import BaseModel, ConfigDict
from sqlalchemy.orm import Session

from server import audit, holdout
from server.api.deps import benchmark_or_404, boards_changed, errors, get_app_settings
from server.disclosure import EVERYTHING, Policy
from server.leaderboard import COLUMNS, RULE, SORT_FIELDS, holdout_rows
from server.models import FULL_DETAIL, RESULT_SPLITS, Benchmark, User, utcnow
from server.security import get_session, optional_user, require_admin
from server.settings import Settings

router = APIRouter(tags=["hidden set"])


class OptionsPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    ladder: bool | None = None
    private_split: bool | None = None


def options_out(session: Session, bench: Benchmark, settings: Settings) -> dict[str, Any]:
    """The options of ``bench`` as admins see them (the private scenes counted, never listed)."""
    row = holdout.options_of(session, bench)
    private = holdout.private_scenes(bench, row, settings.private_fraction)
    return {
        "benchmark": bench.name, "ladder": bool(row and row.ladder), "private_split": bool(row and row.private_split),
        "private_revealed_at": row.private_revealed_at if row is not None else None,
        "private_scene_counts": {k: sum(1 for s in v if int(s) in private) for k, v in bench.splits.items()},
        "ladder_margin": settings.ladder_margin, "private_fraction": settings.private_fraction,
    }


@router.get("/admin/benchmarks/{name}/options", responses=errors(401, 403, 404))
def get_options(name: str, admin: User = Depends(require_admin), session: Session = Depends(get_session),
                settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """Admin: the benchmark's hidden-set options."""
    return options_out(session, benchmark_or_404(session, name), settings)


@router.patch("/admin/benchmarks/{name}/options", responses=errors(401, 403, 404, 422))
def patch_options(request: Request, name: str, body: OptionsPatch, admin: User = Depends(require_admin),
                  session: Session = Depends(get_session), settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """Admin: switch the Ladder and the private part on or off (audited)."""
    bench = benchmark_or_404(session, name)
    if body.private_split and bench.detail_level == FULL_DETAIL:
        raise HTTPException(422, detail=f"benchmark {bench.name!r} is at detail level 'full' (per-suction outcomes of "
                                        "every test scene are public): a private part needs a lower level")
    _, changed = holdout.set_options(session, bench, ladder=body.ladder, private_split=body.private_split)
    if changed:
        audit.record(session, admin, "benchmark.options", f"benchmark:{bench.name}", changes=changed)
    session.commit()
    boards_changed(request)
    return options_out(session, bench, settings)


@router.post("/admin/benchmarks/{name}/reveal-private", responses=errors(401, 403, 404, 409))
def reveal_private(request: Request, name: str, admin: User = Depends(require_admin),
                   session: Session = Depends(get_session), settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """Admin: make the private ranking public (audited; it cannot be taken back)."""
    bench = benchmark_or_404(session, name)
    row = holdout.options_of(session, bench)
    if row is None or not row.private_split:
        raise HTTPException(409, detail=f"benchmark {bench.name!r} has no private part")
    if row.private_revealed_at is None:
        row.private_revealed_at = utcnow()
        audit.record(session, admin, "benchmark.reveal_private", f"benchmark:{bench.name}")
    session.commit()
    boards_changed(request)
    return options_out(session, bench, settings)


def _private_board(session: Session, bench: Benchmark, settings: Settings, camera: str | None, split: str, sort: str,
                   order: str) -> dict[str, Any]:
    row = holdout.options_of(session, bench)
    if row is None or not row.private_split:
        raise HTTPException(404, detail=f"benchmark {bench.name!r} has no private part")
    camera = camera or bench.cameras[0]
    if camera not in bench.cameras:
        raise HTTPException(422, detail=f"camera {camera!r} is not one of {', '.join(bench.cameras)}")
    if split not in RESULT_SPLITS or sort not in SORT_FIELDS:
        raise HTTPException(422, detail=f"split must be one of {', '.join(RESULT_SPLITS)}, sort one of "
                                        f"{', '.join(SORT_FIELDS)}")
    policy = Policy(EVERYTHING, admin=True, private_fraction=settings.private_fraction,
                    ladder_margin=settings.ladder_margin)
    rows = holdout_rows(session, bench, camera, split, sort, order, policy, row, part="private")
    return {"benchmark": bench.name, "camera": camera, "split": split, "sort": sort, "order": order, "part": "private",
            "revealed": row.private_revealed_at is not None, "rule": RULE + " Values on the private scenes only.",
            "splits": list(RESULT_SPLITS), "columns": list(COLUMNS), "rows": rows}


@router.get("/admin/benchmarks/{name}/private-leaderboard", responses=errors(401, 403, 404, 422))
def admin_private_board(name: str, camera: str | None = None, split: str = "all", sort: str = "AP",
                        order: Literal["asc", "desc"] = "desc", admin: User = Depends(require_admin),
                        session: Session = Depends(get_session),
                        settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """Admin: the ranking on the private part (the same rows as the public board, chosen on the public part)."""
    return _private_board(session, benchmark_or_404(session, name), settings, camera, split, sort, order)


@router.get("/leaderboards/{benchmark}/private", responses=errors(401, 403, 404, 422))
def private_board(benchmark: str, camera: str | None = Query(None), split: str = "all", sort: str = "AP",
                  order: Literal["asc", "desc"] = "desc", user: User | None = Depends(optional_user),
                  session: Session = Depends(get_session),
                  settings: Settings = Depends(get_app_settings)) -> dict[str, Any]:
    """The final ranking on the private part: public once an admin revealed it (403 before, admins excepted)."""
    bench = benchmark_or_404(session, benchmark)
    row = holdout.options_of(session, bench)
    if row is not None and row.private_split and row.private_revealed_at is None and not (user and user.is_admin):
        raise HTTPException(403, detail=f"the private ranking of {bench.name!r} is not revealed yet")
    return _private_board(session, bench, settings, camera, split, sort, order)
