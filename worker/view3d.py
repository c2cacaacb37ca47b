"""The 3-D view's outcomes task: ``suctionboard.view_outcomes(key)`` scores ONE view of a finished
submission (or the Normal-STD baseline's suctions) with the scoring core and caches the result
(:mod:`server.view_cache`, ``<data_dir>/view3d``) for the web endpoint, which never scores inside
a request and imports none of this.

The rows are read through the evaluator's header check (``open_submission(..., max_rows=...)``)
and the validator's content checks; anything refused is cached as a note, so a bad view is
computed once, not on every request. Frames and units: the view's camera frame, metres.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.jsonsafe import json_safe
from server.queue import VIEW_TASK
from server.settings import Settings, get_settings
from server.view_cache import (
    CACHE_VERSION,
    OutcomeKey,
    note_entry,
    view_cache_dir,
    write_cached,
)
from worker.app import app

log = logging.getLogger(__name__)

DATASET_CACHE_BYTES = 512 << 20
__all__ = ["VIEW_TASK", "baseline_rows", "compute_outcomes", "compute_view_outcomes", "score_rows", "view_outcomes"]


def baseline_rows(root: Path, scene_id: int, camera: str, view: int) -> np.ndarray:
    """Normal-STD baseline suctions (N, 7) of one view (camera frame, metres)."""
    from evaluator.baselines.normal_std import normal_std_view
    from evaluator.baselines.views import load_view_images

    return np.asarray(normal_std_view(load_view_images(root, scene_id, camera, view)), dtype=np.float64)


@functools.lru_cache(maxsize=4)
def _dataset(root: str):
    from evaluator.dataset import Dataset

    return Dataset(root, cache_bytes=DATASET_CACHE_BYTES)


def score_rows(root: Path, scene_id: int, camera: str, view: int, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Scored (kept) suctions of one view via the evaluator: rows (K,7), seal, wrench, collision (K,).

    Raises ``FileNotFoundError``/``evaluator.dataset.DatasetError`` when the ground truth is absent.
    """
    from evaluator.scene import score_view

    gt = _dataset(str(root)).load_scene(scene_id, camera, views=view + 1)
    detail = score_view(rows, gt, view)
    return {
        "rows": np.asarray(detail.rows, dtype=np.float64),
        "seal": np.asarray(detail.seal, dtype=np.float64),
        "wrench": np.asarray(detail.wrench, dtype=np.float64),
        "collision": np.asarray(detail.collision, dtype=bool),
    }


Scorer = Callable[[Path, int, str, int, np.ndarray], dict[str, np.ndarray]]


def compute_outcomes(root: Path, scene_id: int, camera: str, view: int, rows: np.ndarray | None,
                     scorer: Scorer = score_rows) -> dict[str, Any]:
    """The cache entry of a view (:mod:`server.view_cache`): the kept suctions with seal, wrench,
    collision and outcome (``evaluator.scene.classify_outcomes``, the rule ``SceneResult.failures``
    counts with), or the reason outcomes are unavailable. ``rows`` None: the Normal-STD baseline's."""
    from evaluator.scene import classify_outcomes

    if rows is None:
        rows = baseline_rows(root, scene_id, camera, view)
    rows = np.asarray(rows, dtype=np.float64)
    out: dict[str, Any] = {"version": CACHE_VERSION, "n_rows": int(len(rows)), "scored": None, "note": None}
    if len(rows) == 0:
        out["rows"] = []
        return out
    out["rows"] = json_safe(rows[:, :7].tolist())
    try:
        scored = scorer(root, scene_id, camera, view, rows)
    except (OSError, LookupError, RuntimeError, ValueError) as exc:
        out["note"] = f"outcomes unavailable: {exc}"[:500]
        return out
    outcome = classify_outcomes(scored["seal"], scored["wrench"], scored["collision"])
    out["scored"] = {"rows": json_safe(scored["rows"][:, :7].tolist()), "seal": json_safe(scored["seal"].tolist()),
                     "wrench": json_safe(scored["wrench"].tolist()),
                     "collision": [bool(x) for x in scored["collision"]],
                     "outcome": [str(x) for x in outcome]}
    return out


def compute_view_outcomes(settings: Settings, key: dict[str, Any]) -> Path | None:
    """Compute and cache one view's outcomes; None when the submission is not (or no longer) finished."""
    from sqlalchemy import select

    from evaluator.submission import SubmissionError, open_submission, view_member
    from evaluator.validate import check_rows
    from server.access import may_score_hidden, scene_split, train_scenes_of
    from server.db import session_scope
    from server.models import Benchmark, Submission, User

    k = OutcomeKey.from_dict(key)
    with session_scope(settings) as s:
        bench = s.scalar(select(Benchmark).where(Benchmark.name == k.benchmark))
        if bench is None or k.camera not in (bench.cameras or []):
            return None
        root = Path(bench.root)
        split = scene_split(dict(bench.splits or {}), train_scenes_of(bench.manifest), k.scene_id)
        # the worker decides itself, from the database, whether this scene may be scored for the
        # requester: a task on the queue is no proof that the web layer checked anything
        requester = s.get(User, k.requester) if k.requester is not None else None
        is_admin = requester is not None and bool(requester.is_admin) and requester.is_active
        if not may_score_hidden(bench.detail_level, split, is_admin):
            log.warning("3-D view outcomes refused: scene %s of benchmark %s is hidden (split %s, detail level %s, "
                        "requester %s is no admin)", k.scene_id, k.benchmark, split, bench.detail_level, k.requester)
            return None
        archive = None
        if k.submission_id is not None:
            sub = s.get(Submission, k.submission_id)
            if (sub is None or sub.status != "finished" or sub.run != k.run or sub.benchmark_id != bench.id
                    or sub.camera != k.camera or not sub.archive_path):
                return None
            archive = sub.archive_path
    cache = view_cache_dir(settings)
    rows = None
    if archive is not None:
        member = view_member(k.scene_id, k.camera, k.view, split)
        try:
            with open_submission(archive, max_rows=settings.max_rows_per_view, max_members=settings.max_archive_members) as reader:
                rows = reader.load(member)
        except SubmissionError as exc:
            return write_cached(cache, k, note_entry(f"rows refused: {exc}"))
        problems = check_rows(rows, member, settings.max_rows_per_view)
        if problems:
            return write_cached(cache, k, note_entry("rows refused: " + "; ".join(f.message for f in problems)))
    try:
        entry = compute_outcomes(root, k.scene_id, k.camera, k.view, rows)
    except (OSError, LookupError, RuntimeError, ValueError) as exc:
        entry = note_entry(f"outcomes unavailable: {type(exc).__name__}: {exc}")
    return write_cached(cache, k, entry)


@app.task(name=VIEW_TASK, ignore_result=True, soft_time_limit=120, time_limit=180)
def view_outcomes(key: dict[str, Any]) -> None:
    """Celery entry point (the web endpoint sends it by name with ``kwargs={"key": ...}``)."""
    try:
        compute_view_outcomes(get_settings(), key)
    except Exception:  # a view is a convenience; log, the pending marker expires
        log.exception("3-D view outcomes for %s failed", key)
