"""The 3-D view's outcomes task: ``suctionboard.view_outcomes(key)`` scores ONE view of a finished
submission (or the Normal-STD baseline's suctions) and caches the result under
``<data_dir>/view3d`` for the web endpoint, which never scores inside a request.

The rows are read through the evaluator's header check (``open_submission(..., max_rows=...)``)
and the validator's content checks; anything refused is cached as a note, so a bad view is
computed once, not on every request.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from server.settings import Settings, get_settings
from worker.app import app

log = logging.getLogger(__name__)

VIEW_TASK = "suctionboard.view_outcomes"


def view_cache_dir(settings: Settings) -> Path:
    """``<data_dir>/view3d`` (the web endpoint reads the same folder)."""
    return Path(settings.data_dir) / "view3d"


def compute_view_outcomes(settings: Settings, key: dict[str, Any]) -> Path | None:
    """Compute and cache one view's outcomes; None when the submission is not (or no longer) finished."""
    from evaluator.submission import SubmissionError, open_submission, view_member
    from evaluator.validate import check_rows
    from sqlalchemy import select

    from server.db import session_scope
    from server.models import Benchmark, Submission
    from web.scene_view import OutcomeKey, compute_outcomes, write_cached

    k = OutcomeKey(str(key["benchmark"]), int(key["scene_id"]), str(key["camera"]), int(key["view"]),
                   None if key.get("submission_id") is None else int(key["submission_id"]), int(key.get("run") or 0))
    with session_scope(settings) as s:
        bench = s.scalar(select(Benchmark).where(Benchmark.name == k.benchmark))
        if bench is None or k.camera not in (bench.cameras or []):
            return None
        root = Path(bench.root)
        split = next((name for name, ids in dict(bench.splits or {}).items() if k.scene_id in ids), "train")
        archive = None
        if k.submission_id is not None:
            sub = s.get(Submission, k.submission_id)
            if (sub is None or sub.status != "finished" or sub.run != k.run or sub.benchmark_id != bench.id
                    or sub.camera != k.camera or not sub.archive_path):
                return None
            archive = sub.archive_path
    rows = None
    if archive is not None:
        member = view_member(k.scene_id, k.camera, k.view, split)
        try:
            with open_submission(archive, max_rows=settings.max_rows_per_view) as reader:
                rows = reader.load(member)
        except SubmissionError as exc:
            return write_cached(view_cache_dir(settings), k, _note(f"rows refused: {exc}"))
        problems = check_rows(rows, member, settings.max_rows_per_view)
        if problems:
            return write_cached(view_cache_dir(settings), k, _note("rows refused: " + "; ".join(f.message for f in problems)))
    try:
        entry = compute_outcomes(root, k.scene_id, k.camera, k.view, rows)
    except (OSError, LookupError, RuntimeError, ValueError) as exc:
        entry = _note(f"outcomes unavailable: {type(exc).__name__}: {exc}")
    return write_cached(view_cache_dir(settings), k, entry)


def _note(text: str) -> dict[str, Any]:
    from web.scene_view import CACHE_VERSION

    return {"version": CACHE_VERSION, "n_rows": 0, "rows": [], "scored": None, "note": text[:500]}


@app.task(name=VIEW_TASK, ignore_result=True, soft_time_limit=120, time_limit=180)
def view_outcomes(key: dict[str, Any]) -> None:
    """Celery entry point (the web endpoint sends it by name with ``kwargs={"key": ...}``)."""
    try:
        compute_view_outcomes(get_settings(), key)
    except Exception:  # noqa: BLE001 - a view is a convenience; log, the pending marker expires
        log.exception("3-D view outcomes for %s failed", key)
