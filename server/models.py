"""SQL models (SQLAlchemy 2, typed). The schema itself is created by ``server/migrations``.

Timestamps are timezone-aware UTC (``UTCDateTime`` normalises SQLite's naive values).
``SceneResult.res`` holds ``np.save`` bytes of a float64 (V, 50, 4) array (views x top-k x
quality thresholds 0.2, 0.4, 0.6, 0.8), exactly the evaluator's per-scene result.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal, get_args

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    event,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    false,
    true,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator

from evaluator.protocol import TEST_SPLITS
from evaluator.results import ALL_SPLIT

#: submission states, in lifecycle order (the API schemas use ``Status``)
Status = Literal["uploaded", "validating", "queued", "running", "finished", "failed", "cancelled"]
STATUSES: tuple[str, ...] = get_args(Status)
TERMINAL_STATUSES: frozenset[str] = frozenset({"finished", "failed", "cancelled"})
ACTIVE_STATUSES: frozenset[str] = frozenset({"uploaded", "validating", "queued", "running"})
#: how much of a benchmark's per-scene results is public (the one definition: the API schemas,
#: the admin CLI, registration and the access rules use these names)
DetailLevel = Literal["none", "per_scene", "full"]
DETAIL_LEVELS: tuple[str, ...] = get_args(DetailLevel)
#: the least level that shows per-scene metrics, and the one that also shows per-suction outcomes
PER_SCENE_DETAIL: DetailLevel = "per_scene"
FULL_DETAIL: DetailLevel = "full"
DEFAULT_DETAIL_LEVEL: DetailLevel = PER_SCENE_DETAIL
#: per-split result rows: "all" (the overall test AP) plus each test split
RESULT_SPLITS: tuple[str, ...] = (ALL_SPLIT, *TEST_SPLITS)


def detail_at_least(level: str, least: DetailLevel) -> bool:
    """Does detail level ``level`` show at least what ``least`` shows (:data:`DETAIL_LEVELS` is
    ordered none < per_scene < full)? An unknown level shows nothing."""
    return level in DETAIL_LEVELS and DETAIL_LEVELS.index(level) >= DETAIL_LEVELS.index(least)


def utcnow() -> dt.datetime:
    """Current time, timezone-aware UTC."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """``DateTime(timezone=True)`` that always returns aware UTC datetimes (also on SQLite)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        value = value.astimezone(dt.UTC)
        return value.replace(tzinfo=None) if dialect.name == "sqlite" else value

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value.astimezone(dt.UTC)


class Base(DeclarativeBase):
    pass


class User(Base):
    __tablename__ = "users"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    is_admin: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    email: Mapped[str | None] = mapped_column(String(254), nullable=True)  # contact only, never verified
    password_hash: Mapped[str | None] = mapped_column(String(255), nullable=True)  # argon2id; None: token-only
    is_approved: Mapped[bool] = mapped_column(Boolean, default=True, server_default=true(), nullable=False)
    is_disabled: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false(), nullable=False)
    password_changed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)

    tokens: Mapped[list[ApiToken]] = relationship(back_populates="user", cascade="all, delete-orphan")

    @property
    def is_active(self) -> bool:
        """May sign in and use tokens: approved and not disabled."""
        return bool(self.is_approved) and not self.is_disabled


class ApiToken(Base):
    __tablename__ = "api_tokens"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), nullable=False, index=True)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)  # sha256 hex
    prefix: Mapped[str] = mapped_column(String(16), nullable=False)  # first characters, for display
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    expires_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    last_used_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    revoked: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    # set whenever ``revoked`` becomes true (``_date_revocation``); revoked rows are deleted
    # ``revoked_token_retention_days`` after it (``server.security.purge_revoked_tokens``)
    revoked_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    name: Mapped[str] = mapped_column(String(100), default="", server_default="", nullable=False)  # owner's label

    user: Mapped[User] = relationship(back_populates="tokens")


@event.listens_for(ApiToken.revoked, "set")
def _date_revocation(token: ApiToken, value: bool, old: object, _initiator: object) -> None:
    """Every revocation through the ORM is dated, wherever it happens."""
    if value and old is not True and token.revoked_at is None:
        token.revoked_at = utcnow()


class WebSession(Base):
    """A browser login: the cookie holds a random secret, the table its SHA-256 (``id``)."""

    __tablename__ = "web_sessions"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)  # sha256 hex of the cookie value
    user_id: Mapped[int] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"), nullable=False, index=True)
    csrf_token: Mapped[str] = mapped_column(String(64), nullable=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    expires_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, nullable=False)
    last_seen_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)


class AuditEntry(Base):
    """One admin action (append-only: ``server.audit`` refuses updates and deletes of these rows)."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False, index=True)
    actor_id: Mapped[int | None] = mapped_column(Integer, nullable=True)  # no FK: survives user removal
    actor_name: Mapped[str] = mapped_column(String(64), nullable=False)
    action: Mapped[str] = mapped_column(String(64), nullable=False)
    target: Mapped[str] = mapped_column(String(200), nullable=False)  # e.g. "user:3", "submission:12"
    details: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)


class Benchmark(Base):
    __tablename__ = "benchmarks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True, nullable=False)
    root: Mapped[str] = mapped_column(Text, nullable=False)  # dataset directory on the server
    manifest: Mapped[dict[str, Any]] = mapped_column(JSON, nullable=False)
    gt_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    cameras: Mapped[list[str]] = mapped_column(JSON, nullable=False)
    splits: Mapped[dict[str, list[int]]] = mapped_column(JSON, nullable=False)  # test splits only
    views_per_scene: Mapped[int] = mapped_column(Integer, nullable=False)
    detail_level: Mapped[str] = mapped_column(String(16), default=DEFAULT_DETAIL_LEVEL, nullable=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)

    def scene_ids(self) -> list[int]:
        """All test scene ids, sorted."""
        return sorted({int(s) for ids in self.splits.values() for s in ids})

    def split_of(self, scene_id: int) -> str:
        """Test split name of a scene id (``KeyError`` if not a test scene)."""
        for name, ids in self.splits.items():
            if scene_id in ids:
                return name
        raise KeyError(scene_id)


class BenchmarkOptions(Base):
    """An organiser's hidden-set options of one benchmark (``server/holdout.py``); no row: all off.

    ``split_secret`` decides the secret public/private partition of the test scenes; it is made
    once, when the private part is first switched on, and never leaves the server."""

    __tablename__ = "benchmark_options"

    benchmark_id: Mapped[int] = mapped_column(ForeignKey("benchmarks.id", ondelete="CASCADE"), primary_key=True)
    ladder: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false(), nullable=False)
    private_split: Mapped[bool] = mapped_column(Boolean, default=False, server_default=false(), nullable=False)
    split_secret: Mapped[str | None] = mapped_column(String(64), nullable=True)
    private_revealed_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)


class Submission(Base):
    __tablename__ = "submissions"
    __table_args__ = (
        Index("ix_submissions_board", "benchmark_id", "camera", "status"),
        Index("ix_submissions_owner_status", "owner_id", "status"),
        Index("ix_submissions_sha256", "sha256"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    owner_id: Mapped[int] = mapped_column(ForeignKey("users.id"), nullable=False)
    benchmark_id: Mapped[int] = mapped_column(ForeignKey("benchmarks.id"), nullable=False)
    camera: Mapped[str] = mapped_column(String(32), nullable=False)
    splits: Mapped[list[str]] = mapped_column(JSON, nullable=False)
    method_name: Mapped[str] = mapped_column(String(200), nullable=False)
    description: Mapped[str] = mapped_column(Text, default="", nullable=False)
    paper_url: Mapped[str | None] = mapped_column(String(500), nullable=True)
    code_url: Mapped[str | None] = mapped_column(String(500), nullable=True)
    status: Mapped[str] = mapped_column(String(16), default="uploaded", nullable=False)
    status_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    progress_done: Mapped[int] = mapped_column(Integer, default=0, nullable=False)
    progress_total: Mapped[int] = mapped_column(Integer, default=0, nullable=False)
    archive_path: Mapped[str | None] = mapped_column(Text, nullable=True)
    sha256: Mapped[str] = mapped_column(String(64), nullable=False)
    size_bytes: Mapped[int] = mapped_column(BigInteger, nullable=False)
    submitted_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)
    validating_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    queued_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    started_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)
    evaluator_version: Mapped[str | None] = mapped_column(String(32), nullable=True)
    protocol_id: Mapped[str | None] = mapped_column(String(32), nullable=True)
    gt_sha256: Mapped[str | None] = mapped_column(String(64), nullable=True)
    is_public: Mapped[bool] = mapped_column(Boolean, default=True, nullable=False)
    is_baseline: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    hidden: Mapped[bool] = mapped_column(Boolean, default=False, nullable=False)
    validation_report: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    reused_from_id: Mapped[int | None] = mapped_column(ForeignKey("submissions.id"), nullable=True)
    run: Mapped[int] = mapped_column(Integer, default=1, nullable=False)
    heartbeat_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    summary: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    #: when its owner pinned it as its method's leaderboard row (``server/pins.py``); None: not pinned
    pinned_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)

    owner: Mapped[User] = relationship(foreign_keys=[owner_id])
    benchmark: Mapped[Benchmark] = relationship()
    reused_from: Mapped[Submission | None] = relationship(remote_side=[id], foreign_keys=[reused_from_id])
    events: Mapped[list[SubmissionEvent]] = relationship(
        back_populates="submission", order_by="SubmissionEvent.id", cascade="all, delete-orphan"
    )


class SubmissionEvent(Base):
    __tablename__ = "submission_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(
        ForeignKey("submissions.id", ondelete="CASCADE"), nullable=False, index=True
    )
    run: Mapped[int] = mapped_column(Integer, nullable=False)
    from_status: Mapped[str | None] = mapped_column(String(16), nullable=True)
    to_status: Mapped[str] = mapped_column(String(16), nullable=False)
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)

    submission: Mapped[Submission] = relationship(back_populates="events")


class SceneResult(Base):
    __tablename__ = "scene_results"
    __table_args__ = (UniqueConstraint("submission_id", "run", "scene_id", name="uq_scene_results_sub_run_scene"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id", ondelete="CASCADE"), nullable=False)
    run: Mapped[int] = mapped_column(Integer, nullable=False)
    scene_id: Mapped[int] = mapped_column(Integer, nullable=False)
    split: Mapped[str] = mapped_column(String(32), nullable=False)
    evaluator_version: Mapped[str] = mapped_column(String(32), nullable=False)
    res: Mapped[bytes] = mapped_column(LargeBinary, nullable=False)  # np.save bytes, float64 (V,50,4)
    metrics: Mapped[dict[str, float]] = mapped_column(JSON, nullable=False)
    breakdown: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)


class SplitResult(Base):
    __tablename__ = "split_results"
    __table_args__ = (UniqueConstraint("submission_id", "run", "split", name="uq_split_results_sub_run_split"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id", ondelete="CASCADE"), nullable=False)
    run: Mapped[int] = mapped_column(Integer, nullable=False)
    split: Mapped[str] = mapped_column(String(32), nullable=False)  # RESULT_SPLITS
    evaluator_version: Mapped[str] = mapped_column(String(32), nullable=False)
    metrics: Mapped[dict[str, float]] = mapped_column(JSON, nullable=False)
    ci: Mapped[dict[str, list[float]] | None] = mapped_column(JSON, nullable=True)
    curve: Mapped[list[list[float]] | None] = mapped_column(JSON, nullable=True)  # 50x4 mean P@k
    failures: Mapped[dict[str, int] | None] = mapped_column(JSON, nullable=True)
    n_scenes: Mapped[int] = mapped_column(Integer, nullable=False)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, nullable=False)


#: ``SceneAttempt.scene_id`` of the validation step and of the aggregation step of a run
VALIDATION_STEP = -1
AGGREGATION_STEP = -2


class SceneAttempt(Base):
    """Attempts at one step of a run that started and never ended: a worker process that dies
    while working (SIGKILL, out of memory, a crash) leaves its attempt here. Every ending the
    worker sees (success, failure, cancellation, retry) takes it back, so a scene that kills its
    worker every time is caught after ``Settings.max_scene_crashes`` re-deliveries.

    ``scene_id`` is a scene, or :data:`VALIDATION_STEP` / :data:`AGGREGATION_STEP`. While an
    attempt runs, ``lease_until`` (UTC) is pushed forward every ``Settings.lease_renew_seconds``;
    the periodic sweep re-queues a step whose lease ran out (its worker is gone) and clears it."""

    __tablename__ = "scene_attempts"

    submission_id: Mapped[int] = mapped_column(ForeignKey("submissions.id", ondelete="CASCADE"), primary_key=True)
    run: Mapped[int] = mapped_column(Integer, primary_key=True)
    scene_id: Mapped[int] = mapped_column(Integer, primary_key=True)
    unfinished: Mapped[int] = mapped_column(Integer, nullable=False, default=0)
    updated_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow, onupdate=utcnow, nullable=False)
    lease_until: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    holder: Mapped[str | None] = mapped_column(String(200), nullable=True)  # host:pid of the last attempt


__all__ = [
    "ACTIVE_STATUSES",
    "AGGREGATION_STEP",
    "DEFAULT_DETAIL_LEVEL",
    "DETAIL_LEVELS",
    "FULL_DETAIL",
    "PER_SCENE_DETAIL",
    "RESULT_SPLITS",
    "STATUSES",
    "TERMINAL_STATUSES",
    "VALIDATION_STEP",
    "ApiToken",
    "AuditEntry",
    "Base",
    "Benchmark",
    "BenchmarkOptions",
    "DetailLevel",
    "SceneAttempt",
    "SceneResult",
    "SplitResult",
    "Status",
    "Submission",
    "SubmissionEvent",
    "UTCDateTime",
    "User",
    "WebSession",
    "detail_at_least",
    "utcnow",
]
