"""Pydantic request/response schemas of the HTTP API (what ``/docs`` shows)."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

DetailLevel = Literal["none", "per_scene", "full"]
Status = Literal["uploaded", "validating", "queued", "running", "finished", "failed", "cancelled"]


def check_url(value: str | None) -> str | None:
    """Empty -> None; otherwise must be an http(s) URL of at most 500 characters."""
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    if len(value) > 500 or not (value.startswith("http://") or value.startswith("https://")) or " " in value:
        raise ValueError("must be an http:// or https:// URL of at most 500 characters")
    return value


def check_method_name(value: str) -> str:
    value = value.strip()
    if not value or len(value) > 200:
        raise ValueError("method_name must be 1-200 characters")
    return value


class ErrorOut(BaseModel):
    detail: Any = Field(description="human-readable message")


class HealthOut(BaseModel):
    status: str
    version: str
    protocol_id: str
    database: str


class UserOut(BaseModel):
    id: int
    name: str
    is_admin: bool


class BenchmarkOut(BaseModel):
    name: str
    protocol_id: str | None
    cameras: list[str]
    splits: dict[str, list[int]]
    scene_counts: dict[str, int]
    views_per_scene: int
    gt_sha256: str | None
    detail_level: DetailLevel
    created_at: dt.datetime


class ProgressOut(BaseModel):
    done: int
    total: int


class EventOut(BaseModel):
    run: int
    from_status: str | None
    to_status: str
    reason: str | None
    at: dt.datetime


class SplitResultOut(BaseModel):
    metrics: dict[str, float | None]
    ci: dict[str, list[float | None]] | None
    curve: list[list[float | None]] | None
    failures: dict[str, Any] | None
    n_scenes: int
    evaluator_version: str


class SceneResultOut(BaseModel):
    scene_id: int
    split: str
    metrics: dict[str, float | None]
    failures: dict[str, Any] | None


class ResultsOut(BaseModel):
    run: int
    splits: dict[str, SplitResultOut]
    scenes: list[SceneResultOut] | None = Field(None, description="only when the benchmark's detail level allows")


class SubmissionOut(BaseModel):
    id: int
    status: Status
    status_reason: str | None
    progress: ProgressOut
    benchmark: str
    camera: str
    splits: list[str]
    owner: str
    method_name: str
    description: str
    paper_url: str | None
    code_url: str | None
    is_public: bool
    is_baseline: bool
    hidden: bool
    sha256: str
    size_bytes: int
    run: int
    submitted_at: dt.datetime
    validating_at: dt.datetime | None
    queued_at: dt.datetime | None
    started_at: dt.datetime | None
    finished_at: dt.datetime | None
    updated_at: dt.datetime
    evaluator_version: str | None
    protocol_id: str | None
    gt_sha256: str | None
    reused_from: int | None
    events: list[EventOut]
    validation_report: dict[str, Any] | None = Field(None, description="owner and admins only")
    results: ResultsOut | None


class SubmissionBrief(BaseModel):
    id: int
    status: Status
    status_reason: str | None
    progress: ProgressOut
    benchmark: str
    camera: str
    owner: str
    method_name: str
    is_public: bool
    is_baseline: bool
    hidden: bool
    run: int
    submitted_at: dt.datetime
    finished_at: dt.datetime | None
    reused_from: int | None
    summary: dict[str, Any] | None = None  # latest run: {"overall": {metric: value}, "per_split": {...}}


class SubmissionList(BaseModel):
    items: list[SubmissionBrief]
    total: int
    limit: int
    offset: int


class SubmissionCreated(BaseModel):
    id: int
    status: Status
    reused_from: int | None
    message: str
    url: str


class SubmissionPatch(BaseModel):
    """Editable fields. ``is_baseline`` and ``hidden`` are admin-only."""

    model_config = ConfigDict(extra="forbid")

    method_name: str | None = None
    description: str | None = Field(None, max_length=10_000)
    paper_url: str | None = None
    code_url: str | None = None
    is_public: bool | None = None
    is_baseline: bool | None = None
    hidden: bool | None = None

    @field_validator("method_name")
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        return None if v is None else check_method_name(v)

    @field_validator("paper_url", "code_url")
    @classmethod
    def _url(cls, v: str | None) -> str | None:
        return check_url(v)


class RerunOut(BaseModel):
    benchmark: str
    count: int
    submission_ids: list[int]
