"""``GET /api/v1/leaderboards/{benchmark}`` (JSON or CSV, cached, ETag, gzip).

The hot path is a dictionary lookup: while a cached body is younger than
``settings.leaderboard_cache_seconds`` it is served without touching the database; after that
the board's cheap change stamp is checked (in a thread) and the body rebuilt only if it changed.
Changes made through this API (PATCH, cancel, rerun, uploads, pins) clear the cache immediately.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from server.api.deps import benchmark_or_404, errors
from server.leaderboard import SORT_FIELDS, LeaderboardCache, Rendered
from server.leaderboard import Query as BoardQuery
from server.models import RESULT_SPLITS, User
from server.security import optional_user

router = APIRouter(tags=["leaderboards"])


def _render_from_db(request: Request, benchmark: str, camera: str | None, split: str, sort: str, order: str,
                    format: str) -> Rendered:
    cache: LeaderboardCache = request.app.state.leaderboard_cache
    session = request.app.state.sessionmaker()
    try:
        bench = benchmark_or_404(session, benchmark)
        camera = camera or bench.cameras[0]
        if camera not in bench.cameras:
            raise HTTPException(422, detail=f"camera {camera!r} is not one of {', '.join(bench.cameras)}")
        return cache.get(session, bench, BoardQuery(bench.name, camera, split, sort, order, format))
    finally:
        session.close()


@router.get(
    "/leaderboards/{benchmark}", responses={**errors(401, 404, 422), 200: {
        "content": {"application/json": {}, "text/csv": {}},
        "description": "rows: rank, submission_id, method_name, owner, paper_url, code_url, is_baseline, pinned, "
                       "submitted_at, evaluator_version, splits{split: {metric: {value, ci}}}"}},
)
async def leaderboard(
    request: Request,
    benchmark: str,
    camera: str | None = Query(None, description="default: the benchmark's first camera"),
    split: str = Query("all", description="split the sort column refers to: all | test_seen | test_similar | test_novel "
                       "(never changes which submission a row shows)"),
    sort: str = Query("AP", description="AP, AP_0.8, AP_0.4, AP_top1, ... or submitted_at, method_name"),
    order: Literal["asc", "desc"] = "desc",
    format: Literal["json", "csv"] = "json",
    _user: User | None = Depends(optional_user),  # no token: anonymous, no query; a bad token: 401 as elsewhere
) -> Response:
    """One row per method: the submission its owner pinned, else its best AP on ``all`` (earlier one on a tie).

    ``sort`` on ``split`` only orders the rows; equal values share a rank (1, 2, 2, 4) and rows
    without a value come last with the last rank."""
    if split not in RESULT_SPLITS:
        raise HTTPException(422, detail=f"split must be one of {', '.join(RESULT_SPLITS)}")
    if sort not in SORT_FIELDS:
        raise HTTPException(422, detail=f"sort must be one of {', '.join(SORT_FIELDS)}")
    cache: LeaderboardCache = request.app.state.leaderboard_cache
    rendered = cache.fresh(BoardQuery(benchmark, camera or "", split, sort, order, format))
    if rendered is None:
        rendered = await run_in_threadpool(_render_from_db, request, benchmark, camera, split, sort, order, format)
        if not camera:  # remember the default-camera spelling too
            cache.alias(BoardQuery(benchmark, "", split, sort, order, format), rendered)
    headers = {"ETag": rendered.etag, "Cache-Control": "public, max-age=0, must-revalidate", "Vary": "Accept-Encoding"}
    if request.headers.get("if-none-match") == rendered.etag:
        return Response(status_code=304, headers=headers)
    if format == "csv":
        headers["Content-Disposition"] = f'inline; filename="{benchmark}-{camera or "default"}-leaderboard.csv"'
    if rendered.gzip_body is not None and "gzip" in request.headers.get("accept-encoding", ""):
        headers["Content-Encoding"] = "gzip"
        return Response(content=rendered.gzip_body, media_type=rendered.media_type, headers=headers)
    return Response(content=rendered.body, media_type=rendered.media_type, headers=headers)
