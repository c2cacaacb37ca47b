"""Helpers for account tests: an app with users in every role and a cookie-keeping "browser".

Roles: ``admin`` (admin, password), ``alice`` / ``bob`` (users, password), ``dave`` (disabled, with a
token and a password), plus the benchmark ``tiny`` from ``tests.server.helpers.seed``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from server.db import session_scope
from server.main import create_app
from server.models import User
from server.passwords import hash_password
from server.security import issue_token
from server.settings import Settings
from tests.server.helpers import make_settings, seed

PASSWORD = "correct horse battery"
#: cheap argon2id parameters for tests (the defaults cost ~0.5 s per hash on a busy 2-core CI box)
FAST_HASHING = {"password_hash_time_cost": 1, "password_hash_memory_kib": 1024, "password_hash_parallelism": 1,
                # every TestClient request comes from one address: the rate-limit tests set their own
                "login_attempts_per_ip": 10_000}
API = "/api/v1"


class Browser:
    """A TestClient with its own cookie jar that logs in like the web pages (CSRF header included)."""

    def __init__(self, app: Any, base_url: str = "http://testserver") -> None:
        self.client = TestClient(app, base_url=base_url)
        self.csrf: str | None = None

    def presession(self) -> str:
        return self.client.get(f"{API}/auth/csrf").json()["csrf_token"]

    def signup(self, name: str, email: str = "x@example.org", password: str = PASSWORD) -> httpx.Response:
        return self.client.post(f"{API}/auth/signup", json={"name": name, "email": email, "password": password},
                                headers={"X-CSRF-Token": self.presession()})

    def login(self, name: str, password: str = PASSWORD) -> httpx.Response:
        r = self.client.post(f"{API}/auth/login", json={"name": name, "password": password},
                             headers={"X-CSRF-Token": self.presession()})
        if r.status_code == 200:
            self.csrf = r.json()["csrf_token"]
        return r

    def request(self, method: str, path: str, csrf: bool = True, **kw: Any) -> httpx.Response:
        headers = dict(kw.pop("headers", {}) or {})
        if csrf and self.csrf:
            headers.setdefault("X-CSRF-Token", self.csrf)
        return self.client.request(method, path, headers=headers, **kw)

    @property
    def session_cookie(self) -> str | None:
        values = [c.value for c in self.client.cookies.jar if c.name == "sb_session"]
        assert len(values) <= 1, values
        return values[0] if values else None

    def plant_session_cookie(self, value: str) -> None:
        """Set ``sb_session`` as the server would (same domain and path), e.g. a forged or stale one."""
        domain = next((c.domain for c in self.client.cookies.jar), None)
        if domain is None:
            self.presession()
            domain = next(c.domain for c in self.client.cookies.jar)
        self.client.cookies.set("sb_session", value, domain=domain, path="/")


@dataclass
class AccountsEnv:
    settings: Settings
    app: Any
    tokens: dict[str, str]
    enqueued: list[tuple[int, int]] = field(default_factory=list)

    def browser(self, login_as: str | None = None) -> Browser:
        b = Browser(self.app)
        if login_as is not None:
            r = b.login(login_as)
            assert r.status_code == 200, r.text
        return b

    def bearer(self, who: str) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    def session(self):  # type: ignore[no-untyped-def]
        return session_scope(self.settings)

    def user_id(self, name: str) -> int:
        with self.session() as s:
            return s.query(User).filter_by(name=name).one().id


def build(database_url: str, tmp_path: Path, **overrides: Any) -> AccountsEnv:
    for key, value in FAST_HASHING.items():
        overrides.setdefault(key, value)
    settings = make_settings(database_url, tmp_path, **overrides)
    tokens = seed(settings)
    hashed = hash_password(PASSWORD, settings)
    with session_scope(settings) as s:
        for u in s.query(User).all():
            u.password_hash = hashed
        dave = User(name="dave", is_disabled=True, password_hash=hashed)
        s.add(dave)
        s.flush()
        tokens["dave"] = issue_token(s, dave, settings)
    app = create_app(settings, include_web=True)
    env = AccountsEnv(settings, app, tokens)
    app.state.enqueuer = lambda sid, run: env.enqueued.append((sid, run))
    return env


@pytest.fixture
def accounts_env(database_url: str, tmp_path: Path) -> Iterator[AccountsEnv]:
    yield build(database_url, tmp_path)


@pytest.fixture
def sqlite_accounts_env(tmp_path: Path) -> Iterator[AccountsEnv]:
    from server import db

    url = f"sqlite:///{tmp_path / 'acct.db'}"
    db.upgrade(url)
    yield build(url, tmp_path)
