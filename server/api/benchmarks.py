"""``GET /benchmarks``, ``GET /benchmarks/{name}``, admin ``POST /benchmarks/{name}/rerun``."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from server import audit
from server.api.deps import benchmark_or_404, boards_changed, errors, get_app_settings, get_enqueuer
from server.models import Benchmark, Submission, User
from server.queue import Enqueuer, enqueue_or_fail, unavailable_detail
from server.schemas import BenchmarkOut, RerunOut
from server.security import get_session, require_admin
from server.settings import Settings
from server.states import start_rerun

router = APIRouter(tags=["benchmarks"])


def benchmark_out(b: Benchmark, settings: Settings) -> BenchmarkOut:
    """The public description of ``b``; ``max_rows`` is the server's row limit per view
    (``settings.max_rows_per_view``), which clients validate and pack against."""
    return BenchmarkOut(
        name=b.name, protocol_id=(b.manifest or {}).get("protocol"), cameras=list(b.cameras),
        splits={k: list(v) for k, v in b.splits.items()}, scene_counts={k: len(v) for k, v in b.splits.items()},
        views_per_scene=b.views_per_scene, gt_sha256=b.gt_sha256, detail_level=b.detail_level,
        created_at=b.created_at, max_rows=settings.max_rows_per_view,
    )


@router.get("/benchmarks", response_model=list[BenchmarkOut])
def list_benchmarks(session: Session = Depends(get_session),
                    settings: Settings = Depends(get_app_settings)) -> list[BenchmarkOut]:
    """Every registered benchmark (public)."""
    return [benchmark_out(b, settings) for b in session.scalars(select(Benchmark).order_by(Benchmark.name))]


@router.get("/benchmarks/{name}", response_model=BenchmarkOut, responses=errors(404))
def get_benchmark(name: str, session: Session = Depends(get_session),
                  settings: Settings = Depends(get_app_settings)) -> BenchmarkOut:
    """Cameras, test splits, scene counts, views per scene, the ground-truth hash and the row limit per view."""
    return benchmark_out(benchmark_or_404(session, name), settings)


@router.post("/benchmarks/{name}/rerun", response_model=RerunOut, responses=errors(401, 403, 404, 503))
def rerun_benchmark(
    request: Request,
    name: str,
    include_failed: bool = Query(False, description="also re-evaluate failed submissions"),
    admin: User = Depends(require_admin),
    session: Session = Depends(get_session),
    enqueue: Enqueuer = Depends(get_enqueuer),
) -> RerunOut:
    """Admin: re-evaluate every finished (optionally failed) submission, e.g. after an evaluator upgrade.

    Reused evaluations are rerun too (each gets its own new run). In-flight ones are left alone.
    """
    bench = benchmark_or_404(session, name)
    statuses = ["finished", "failed"] if include_failed else ["finished"]
    subs = session.scalars(select(Submission).where(
        Submission.benchmark_id == bench.id, Submission.status.in_(statuses)).order_by(Submission.id)).all()
    for sub in subs:
        start_rerun(session, sub, f"bulk re-evaluation of {bench.name} by {admin.name}")
    audit.record(session, admin, "benchmark.rerun", f"benchmark:{bench.name}", count=len(subs),
                 include_failed=include_failed)
    session.commit()
    boards_changed(request)
    ids = [sub.id for sub in subs]
    refused = enqueue_or_fail(session, list(subs), enqueue)
    if refused is not None:
        return JSONResponse(status_code=503, content={"detail": unavailable_detail(ids, refused)})  # type: ignore[return-value]
    return RerunOut(benchmark=bench.name, count=len(ids), submission_ids=ids)
