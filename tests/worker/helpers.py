"""Database set-up and inspection shared by the worker tests (benchmarks, submissions, archives)."""

from __future__ import annotations

import hashlib
import zipfile
from pathlib import Path
from typing import Any

from sqlalchemy import func, select

from server.db import session_scope
from server.models import Benchmark, SceneResult, SplitResult, Submission, SubmissionEvent, User
from server.settings import Settings
from server.states import record_created


def zip_dir(src: Path, dest: Path, splits: list[str] | None = None) -> Path:
    """Zip the regular files under ``src`` (posix member names relative to ``src``, hidden files
    skipped; only the top-level split folders in ``splits`` if given)."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_STORED) as zf:
        for path in sorted(src.rglob("*")):
            rel = path.relative_to(src)
            if splits is not None and rel.parts[0] not in splits:
                continue
            if path.is_file() and not any(part.startswith(".") for part in rel.parts):
                zf.write(path, rel.as_posix())
    return dest


def register_benchmark(settings: Settings, root: Path, name: str = "tiny", allow_overlap: bool = False) -> int:
    """Register the dataset at ``root`` as a benchmark, as ``suctionboard admin add-benchmark`` does."""
    from server.benchmarks import register_benchmark as register

    with session_scope(settings) as s:
        return int(register(s, name, root, allow_overlap=allow_overlap).id)


def _get_or_create_user(s, name: str) -> User:  # type: ignore[no-untyped-def]
    owner = s.execute(select(User).where(User.name == name)).scalar_one_or_none()
    if owner is None:
        owner = User(name=name)
        s.add(owner)
        s.flush()
    return owner


def api_token(settings: Settings, user: str = "alice") -> str:
    """A fresh API token of ``user`` (created if needed)."""
    from server.security import issue_token

    with session_scope(settings) as s:
        owner = _get_or_create_user(s, user)
        return issue_token(s, owner, settings)


def create_submission(settings: Settings, benchmark_id: int, archive: Path, *, camera: str = "realsense",
                      method: str = "normal-std", splits: list[str] | None = None, user: str = "alice") -> int:
    """Insert an ``uploaded`` submission pointing at ``archive`` (as the upload endpoint does)."""
    data = archive.read_bytes() if archive.is_file() else b""
    with session_scope(settings) as s:
        owner = _get_or_create_user(s, user)
        bench = s.get(Benchmark, benchmark_id)
        sub = Submission(
            owner_id=owner.id, benchmark_id=benchmark_id, camera=camera,
            splits=splits or sorted(bench.splits), method_name=method, status="uploaded",
            archive_path=str(archive), sha256=hashlib.sha256(data).hexdigest(), size_bytes=len(data),
        )
        s.add(sub)
        s.flush()
        record_created(s, sub)
        return int(sub.id)


def state(settings: Settings, submission_id: int) -> dict[str, Any]:
    """Status, reason, progress, run and row counts of a submission."""
    with session_scope(settings) as s:
        sub = s.get(Submission, submission_id)
        n_rows = s.execute(select(func.count(SceneResult.id)).where(
            SceneResult.submission_id == submission_id, SceneResult.run == sub.run)).scalar_one()
        return {"status": sub.status, "reason": sub.status_reason, "run": sub.run,
                "done": sub.progress_done, "total": sub.progress_total, "scene_rows": int(n_rows),
                "summary": sub.summary, "validation_report": sub.validation_report}


def scene_rows(settings: Settings, submission_id: int) -> list[tuple[int, int]]:
    """(run, scene_id) of every SceneResult row of the submission (duplicates would show twice)."""
    with session_scope(settings) as s:
        return [tuple(r) for r in s.execute(
            select(SceneResult.run, SceneResult.scene_id).where(SceneResult.submission_id == submission_id)
            .order_by(SceneResult.run, SceneResult.scene_id)).all()]


def split_results(settings: Settings, submission_id: int, run: int | None = None) -> dict[str, dict[str, Any]]:
    with session_scope(settings) as s:
        sub = s.get(Submission, submission_id)
        rows = s.execute(select(SplitResult).where(
            SplitResult.submission_id == submission_id, SplitResult.run == (run or sub.run))).scalars().all()
        return {r.split: {"metrics": r.metrics, "ci": r.ci, "curve": r.curve, "failures": r.failures,
                          "n_scenes": r.n_scenes} for r in rows}


def events(settings: Settings, submission_id: int) -> list[tuple[str | None, str, str | None]]:
    with session_scope(settings) as s:
        return [(e.from_status, e.to_status, e.reason) for e in s.execute(
            select(SubmissionEvent).where(SubmissionEvent.submission_id == submission_id)
            .order_by(SubmissionEvent.id)).scalars()]
