"""Pydantic request/response schemas of the HTTP API (what ``/docs`` shows)."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from evaluator.results import Results
from server.models import DEFAULT_DETAIL_LEVEL, DetailLevel, Status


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


class AccountOut(UserOut):
    """An account as its owner and admins see it."""

    email: str | None = None
    is_approved: bool = True
    is_disabled: bool = False
    has_password: bool = False
    created_at: dt.datetime | None = None


# ----------------------------------------------------------------------------- accounts
class SignupIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(max_length=64, description="public username (3-64 of letters, digits, . _ -)")
    email: str = Field(max_length=254, description="contact address (not verified, never shown publicly)")
    password: str = Field(max_length=1024)


class SignupOut(BaseModel):
    user: AccountOut
    active: bool = Field(description="false: the account waits for an administrator's approval")
    message: str


class LoginIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(max_length=254)
    password: str = Field(max_length=1024)


class SessionOut(BaseModel):
    user: AccountOut | None
    via: Literal["session", "token"] | None = None
    csrf_token: str | None = Field(None, description="send as X-CSRF-Token on state-changing cookie requests")


class CsrfOut(BaseModel):
    csrf_token: str


class PasswordChangeIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    current_password: str = Field(max_length=1024)
    new_password: str = Field(max_length=1024)
    revoke_tokens: bool = Field(False, description="also revoke every API token of mine (e.g. after a leak)")


class PasswordChangeOut(SessionOut):
    tokens_revoked: int = Field(0, description="API tokens revoked by this change (``revoke_tokens``)")


class TokenCreateIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=100, description="a label, e.g. the machine using it")


class TokenOut(BaseModel):
    id: int
    name: str
    prefix: str
    created_at: dt.datetime
    expires_at: dt.datetime | None
    last_used_at: dt.datetime | None
    revoked: bool


class TokenCreated(TokenOut):
    token: str = Field(description="the secret, shown this once")


class AdminUserPatch(BaseModel):
    """Admin changes of an account; each changed field is one audit entry."""

    model_config = ConfigDict(extra="forbid")

    is_approved: bool | None = None
    is_disabled: bool | None = None
    is_admin: bool | None = None


class PasswordResetIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    password: str | None = Field(None, max_length=1024, description="omit to have a random one generated")


class PasswordResetOut(BaseModel):
    user: AccountOut
    password: str | None = Field(None, description="the generated password (only when none was given)")
    sessions_ended: int
    tokens_revoked: int = Field(0, description="the user's API tokens revoked by the reset (all of them)")


class UserList(BaseModel):
    items: list[AccountOut]
    total: int


class AuditOut(BaseModel):
    id: int
    at: dt.datetime
    actor: str
    action: str
    target: str
    details: dict[str, Any] | None


class AuditList(BaseModel):
    items: list[AuditOut]
    total: int
    limit: int
    offset: int


class BenchmarkRegisterIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9._-]+$")
    root: str = Field(min_length=1, max_length=4096, description="dataset folder on the server")
    detail_level: DetailLevel = DEFAULT_DETAIL_LEVEL
    update: bool = False


class BenchmarkPatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    detail_level: DetailLevel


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
    max_rows: int = Field(description="most suction rows accepted per view file (the server's limit; clients "
                                      "validate and pack against it)")


class ProgressOut(BaseModel):
    done: int
    total: int


class EventOut(BaseModel):
    run: int
    from_status: str | None
    to_status: str
    reason: str | None
    at: dt.datetime


#: the API's ``results`` (and the list view's ``summary``): the one results model of the evaluator
ResultsOut = Results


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
    summary: ResultsOut | None = Field(None, description="latest finished run, without per-scene rows and curves")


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
