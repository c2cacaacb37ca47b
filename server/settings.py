"""Server settings: ONE pydantic-settings class, env prefix ``SUCTIONBOARD_`` and ``.env``.

Paths derive from ``data_dir`` unless given explicitly: the database defaults to
``sqlite:///<data_dir>/suctionboard.db`` and archives to ``<data_dir>/archives``.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from evaluator.protocol import MAX_ARCHIVE_MEMBERS

GIB = 1024**3


class Settings(BaseSettings):
    """Every server / worker knob. Sizes in bytes, durations in seconds."""

    model_config = SettingsConfigDict(env_prefix="SUCTIONBOARD_", env_file=".env", extra="ignore")

    data_dir: Path = Path("./var")
    database_url: str = ""  # "" -> sqlite file under data_dir
    broker_url: str = "redis://127.0.0.1:6379/0"  # also kombu "sqla+sqlite:///..." URLs
    result_backend: str | None = None
    storage_dir: Path | None = None  # None -> <data_dir>/archives

    # upload / archive limits
    max_upload_bytes: int = Field(2 * GIB, gt=0)
    max_archive_members: int = Field(MAX_ARCHIVE_MEMBERS, gt=0)  # the server's and the worker's listing
    max_uncompressed_bytes: int = Field(8 * GIB, gt=0)
    max_compression_ratio: float = Field(200.0, gt=0)
    max_rows_per_view: int = Field(4096, gt=0)

    # fairness
    quota_per_day: int = Field(10, ge=0)  # per user per benchmark per UTC day; failed ones don't count
    max_in_flight: int = Field(3, ge=0)  # per user: uploaded/validating/queued/running

    # evaluation
    bootstrap_samples: int = Field(1000, ge=0)
    # the validator writes the rows it passed to a per-run view store under storage_dir/.views
    # that the scorer reads instead of the archive (disk: at most the archive's size, per live run)
    view_store_enabled: bool = True
    task_soft_time_limit: int = Field(600, gt=0)
    task_time_limit: int = Field(900, gt=0)
    # Redis re-delivery of unacknowledged tasks; None -> task_time_limit + 60 s
    broker_visibility_timeout: int | None = Field(None, gt=0)
    stuck_after_seconds: int = Field(1800, gt=0)
    # a scene whose scoring killed the worker this many times fails its submission (poison task)
    max_scene_crashes: int = Field(3, ge=1)
    # the same for validation (a submission whose validation keeps getting OOM-killed fails)
    max_validation_crashes: int = Field(3, ge=1)
    # the periodic sweep (expired leases, broker data loss, the stuck-submission reaper), seconds
    reaper_interval: int = Field(10, gt=0)
    # every running attempt (validation, scene, aggregation) holds a lease renewed every
    # lease_renew_seconds; the sweep re-queues attempts whose lease ran out (worker gone).
    # Detection after a worker death <= lease_seconds + reaper_interval (25 s by default).
    lease_seconds: float = Field(15.0, gt=0)
    lease_renew_seconds: float = Field(5.0, gt=0)
    # transient database errors (locked, read-only, restarting) are retried in place with
    # backoff for up to this long before the task itself is retried
    db_retry_seconds: float = Field(60.0, ge=0)
    # task-level retries of transient errors: backoff 1 s doubling up to this cap, this many times
    transient_retry_max_backoff: float = Field(30.0, gt=0)
    transient_max_retries: int = Field(40, ge=0)

    # accounts
    token_expiry_days: int = Field(365, gt=0)
    signup_enabled: bool = True  # the web / API sign-up form
    signup_requires_approval: bool = True  # new accounts wait for an admin (False: active at once)
    password_min_length: int = Field(10, ge=8, le=128)
    # argon2id cost: OWASP's minimum profile (19 MiB, 2 passes, 1 lane). Every hash runs in one
    # pool per process (server/passwords.py): password_hash_concurrency threads, at most
    # password_hash_queue more waiting, beyond that 503 + Retry-After; a flood of log-ins costs the
    # server at most concurrency x memory (38 MiB by default), given back after each hash
    password_hash_time_cost: int = Field(2, ge=1)  # argon2id passes
    password_hash_memory_kib: int = Field(19456, ge=8)  # argon2id memory per hash (19 MiB)
    password_hash_parallelism: int = Field(1, ge=1)  # argon2id lanes
    password_hash_concurrency: int = Field(2, ge=1)  # hashes computed at once per server process
    password_hash_queue: int = Field(32, ge=0)  # hashes waiting for the pool (no memory); more -> 503
    password_hash_retry_after: int = Field(2, ge=1)  # s, Retry-After of that 503
    password_hash_nice: int = Field(10, ge=0, le=19)  # CPU niceness of the hashing threads (Linux)
    session_lifetime_seconds: int = Field(7 * 24 * 3600, gt=0)  # absolute lifetime of a login
    cookie_secure: bool = False  # always set the Secure flag on cookies (it is set anyway on https requests)
    # reverse proxies whose X-Forwarded-For / X-Forwarded-Proto are believed: comma-separated
    # addresses or CIDR networks ("10.0.0.2,172.16.0.0/12"); "" (default) believes nobody, so the
    # per-address limits count the connection's peer. Used by `suctionboard serve` (uvicorn's
    # proxy_headers + forwarded_allow_ips); the app reads addresses via server.security.client_address
    trusted_proxies: str = ""
    # rate limits (server/ratelimit.py). "memory://": per server process (with --workers N each
    # counts on its own); "redis://host:port/db": shared by all workers
    rate_limit_storage_url: str = "memory://"
    rate_limit_max_keys: int = Field(50_000, ge=100)  # windows the memory storage holds at most
    # attempts per rate_limit_window_seconds; over the limit -> 429 with Retry-After
    rate_limit_window_seconds: int = Field(300, gt=0)
    login_attempts_per_account: int = Field(5, ge=1)  # failed logins per account name per client address
    # failed logins per account name from all addresses that never logged into it (a known
    # address keeps its own budget, so guessers cannot lock the owner out)
    login_attempts_per_account_total: int = Field(50, ge=1)
    login_known_address_days: int = Field(30, ge=1)  # an address that logged in stays known this long
    login_attempts_per_ip: int = Field(20, ge=1)  # every login attempt per client address
    signup_attempts_per_ip: int = Field(5, ge=1)  # every sign-up attempt per client address
    password_changes_per_account: int = Field(5, ge=1)  # every POST /auth/password per account
    token_creations_per_user: int = Field(20, ge=1)  # POST /me/tokens per user
    pin_changes_per_user: int = Field(30, ge=1)  # pin / unpin calls per user
    revoked_token_retention_days: int = Field(30, ge=0)  # revoked tokens are deleted after this

    # hostile input (README "Limits and abuse")
    db_busy_timeout: float = Field(5.0, gt=0)  # s a request waits for a locked database before 503 + Retry-After
    db_retry_after: int = Field(5, ge=1)  # s, Retry-After of a 503 for a locked / read-only database
    http_header_timeout: float = Field(10.0, gt=0)  # s from connect to the end of the request headers
    http_keep_alive_timeout: int = Field(5, ge=1)  # s an idle keep-alive connection stays open
    http_limit_concurrency: int = Field(256, ge=1)  # connections + tasks; beyond it new requests get 503
    upload_idle_timeout: float = Field(30.0, gt=0)  # s without a byte of the request body -> 408, closed
    upload_max_seconds: float = Field(3600.0, gt=0)  # s for a whole upload body -> 408, closed
    upload_min_rate: int = Field(16 * 1024, ge=0)  # bytes/s averaged, checked after upload_rate_grace
    upload_rate_grace: float = Field(30.0, ge=0)  # s before the minimum upload rate applies
    view3d_anonymous_per_minute: int = Field(30, ge=1)  # 3-D view requests per client address (anonymous)
    view3d_user_per_minute: int = Field(120, ge=1)  # 3-D view requests per signed-in user

    # the hidden test set (docs/HIDDEN.md): what a submission's feedback may reveal of hidden scenes
    hidden_metric_decimals: int = Field(3, ge=0, le=12)  # public metrics of hidden scenes, rounded (3: 0.1 AP points)
    hidden_ci_decimals: int = Field(2, ge=0, le=12)  # public bootstrap intervals, rounded (2: 1 AP point)
    ci_min_scenes: int = Field(10, ge=1)  # below this many scenes in a split its public interval is withheld
    # a submission to a benchmark with hidden scenes is refused (failed) when fewer than this
    # fraction of its expected views have any row: one probe row among empty views is an oracle
    min_nonempty_view_fraction: float = Field(0.5, ge=0, le=1)
    # failed submissions count in the daily quota (probing budget) like finished ones
    quota_counts_failed: bool = True
    # the Ladder (Blum & Hardt 2015) of benchmarks that switch it on: a method's shown score moves
    # only when a new one beats its best shown score by more than this margin (rounded to its precision)
    ladder_margin: float = Field(0.01, gt=0, le=1)
    # the private part of a benchmark that switches it on: this fraction of each test split's scenes
    private_fraction: float = Field(0.5, gt=0, lt=1)

    # leaderboard cache
    leaderboard_cache_seconds: float = Field(1.0, ge=0)  # max staleness for worker-written results

    @field_validator("trusted_proxies")
    @classmethod
    def _check_proxies(cls, value: str) -> str:
        import ipaddress

        items = [v.strip() for v in value.split(",") if v.strip()]
        for item in items:
            if item == "*":
                raise ValueError("trusted_proxies: '*' would believe forwarded addresses from anyone; list the proxies")
            try:
                ipaddress.ip_network(item, strict=False)
            except ValueError:
                raise ValueError(f"trusted_proxies: {item!r} is not an IP address or CIDR network") from None
        return ",".join(items)

    @model_validator(mode="after")
    def _derive_paths(self) -> Settings:
        if not self.database_url:
            self.database_url = f"sqlite:///{(Path(self.data_dir) / 'suctionboard.db').as_posix()}"
        if self.storage_dir is None:
            self.storage_dir = Path(self.data_dir) / "archives"
        if self.lease_renew_seconds >= self.lease_seconds:
            raise ValueError("lease_renew_seconds must be shorter than lease_seconds")
        return self

    @property
    def archives_dir(self) -> Path:
        """Directory holding stored submission archives (``storage_dir``)."""
        assert self.storage_dir is not None
        return Path(self.storage_dir)

    @property
    def incoming_dir(self) -> Path:
        """Temporary upload files live here (same filesystem as ``storage_dir`` for atomic rename)."""
        return self.archives_dir / ".incoming"


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """Process-wide settings from the environment (cached; ``get_settings.cache_clear()`` to reload)."""
    return Settings()
