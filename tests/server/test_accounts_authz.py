"""Authorisation matrix of every account / admin endpoint and page added for browser accounts:
anonymous, user, other user, disabled user, admin — with API tokens and with browser sessions."""

from __future__ import annotations

import datetime as dt
import json
import secrets
from collections.abc import Callable
from typing import Any

import pytest

from server.models import User, WebSession
from server.security import hash_token
from tests.server.accounts_helpers import API, PASSWORD, AccountsEnv, Browser, accounts_env, sqlite_accounts_env  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)

WHO = ("anonymous", "user", "other", "disabled", "admin")
NAMES = {"user": "alice", "other": "bob", "disabled": "dave", "admin": "admin"}


def _admin_only(ok: int) -> dict[str, int]:
    return {"anonymous": 401, "user": 403, "other": 403, "disabled": 401, "admin": ok}


def _signed_in(ok: int) -> dict[str, int]:
    return {"anonymous": 401, "user": ok, "other": ok, "disabled": 401, "admin": ok}


def _alice_token(env: AccountsEnv) -> int:
    """A fresh token of alice (the "user"); returns its id."""
    from server.security import issue_token_row

    with env.session() as s:
        row, _ = issue_token_row(s, s.query(User).filter_by(name="alice").one(), env.settings, "matrix")
        return row.id


def _dataset(env: AccountsEnv) -> str:
    root = env.settings.data_dir / f"ds-{secrets.token_hex(4)}"
    root.mkdir(parents=True)
    (root / "benchmark.json").write_text(json.dumps({
        "name": "m", "version": "1", "cameras": ["realsense"], "views_per_scene": 1, "gt_sha256": "ef" * 32,
        "splits": {"test_seen": [100]}}))
    return str(root)


# name -> (method, path(env), body(env), expected status per role)
Endpoint = tuple[str, Callable[[AccountsEnv], str], Callable[[AccountsEnv], Any], dict[str, int]]
ENDPOINTS: dict[str, Endpoint] = {
    "csrf": ("GET", lambda e: "/auth/csrf", lambda e: None,
             {"anonymous": 200, "user": 200, "other": 200, "disabled": 200, "admin": 200}),
    "session": ("GET", lambda e: "/auth/session", lambda e: None,
                {"anonymous": 200, "user": 200, "other": 200, "disabled": 401, "admin": 200}),
    "password": ("POST", lambda e: "/auth/password",
                 lambda e: {"current_password": "not the password", "new_password": "a new long password"},
                 {"anonymous": 401, "user": 403, "other": 403, "disabled": 401, "admin": 403}),
    "me": ("GET", lambda e: "/me", lambda e: None, _signed_in(200)),
    "tokens-list": ("GET", lambda e: "/me/tokens", lambda e: None, _signed_in(200)),
    "tokens-create": ("POST", lambda e: "/me/tokens", lambda e: {"name": "t"}, _signed_in(201)),
    "tokens-revoke": ("DELETE", lambda e: f"/me/tokens/{_alice_token(e)}", lambda e: None,
                      {"anonymous": 401, "user": 204, "other": 404, "disabled": 401, "admin": 404}),
    "admin-users": ("GET", lambda e: "/admin/users", lambda e: None, _admin_only(200)),
    "admin-user-patch": ("PATCH", lambda e: f"/admin/users/{e.user_id('bob')}", lambda e: {"is_approved": True},
                         _admin_only(200)),
    # dave's: a reset revokes the user's tokens, and bob's are needed for the rows after this one
    "admin-user-password": ("POST", lambda e: f"/admin/users/{e.user_id('dave')}/password", lambda e: {"password": PASSWORD},
                            _admin_only(200)),
    "admin-benchmark-add": ("POST", lambda e: "/admin/benchmarks",
                            lambda e: {"name": f"b{secrets.token_hex(3)}", "root": _dataset(e)}, _admin_only(201)),
    "admin-benchmark-patch": ("PATCH", lambda e: "/admin/benchmarks/tiny", lambda e: {"detail_level": "full"},
                              _admin_only(200)),
    "admin-audit": ("GET", lambda e: "/admin/audit", lambda e: None, _admin_only(200)),
    "benchmark-rerun": ("POST", lambda e: "/benchmarks/tiny/rerun", lambda e: None, _admin_only(200)),
    "logout": ("POST", lambda e: "/auth/logout", lambda e: None,
               {"anonymous": 204, "user": 204, "other": 204, "disabled": 401, "admin": 204}),
}
#: where a token gets another answer than a session: only a browser session mints tokens
VIA_TOKEN = {"tokens-create": {"user": 403, "other": 403, "admin": 403}}


def _disabled_session(env: AccountsEnv, b: Browser) -> None:
    """dave (disabled) still holding a session cookie from before (e.g. a copied cookie)."""
    secret = secrets.token_urlsafe(32)
    with env.session() as s:
        dave = s.query(User).filter_by(name="dave").one()
        s.add(WebSession(id=hash_token(secret), user_id=dave.id, csrf_token="c" * 43,
                         expires_at=dt.datetime.now(dt.UTC) + dt.timedelta(hours=1)))
    b.plant_session_cookie(secret)
    b.csrf = "c" * 43


def _client_for(env: AccountsEnv, who: str, via: str) -> tuple[Browser, dict[str, str]]:
    b = Browser(env.app)
    if who == "anonymous":
        return b, {}
    if via == "token":
        return b, env.bearer(NAMES[who])
    if who == "disabled":
        _disabled_session(env, b)
    else:
        assert b.login(NAMES[who]).status_code == 200
    return b, {}


@pytest.mark.parametrize("via", ["token", "session"])
def test_account_endpoint_matrix(accounts_env: AccountsEnv, via: str) -> None:
    env = accounts_env
    mismatches = []
    for name, (method, path, body, expected) in ENDPOINTS.items():
        for who in WHO:
            b, headers = _client_for(env, who, via)
            # a disabled user's session is dead: the request is anonymous (a bad token is a 401)
            want = expected["anonymous" if (via, who) == ("session", "disabled") else who]
            if via == "token":
                want = VIA_TOKEN.get(name, {}).get(who, want)
            r = b.request(method, API + path(env), headers=headers, json=body(env))
            if r.status_code != want:
                mismatches.append(f"{name} as {who} via {via}: {r.status_code} != {want} ({r.text[:100]})")
            if name == "session" and r.status_code == 200:
                user = r.json()["user"]
                assert (user or {}).get("name") == (NAMES.get(who) if who != "disabled" else None)
    assert mismatches == []


PAGES = {
    "/login": {"anonymous": 200, "user": 200, "other": 200, "disabled": 200, "admin": 200},
    "/signup": {"anonymous": 200, "user": 200, "other": 200, "disabled": 200, "admin": 200},
    "/account": {"anonymous": 303, "user": 200, "other": 200, "disabled": 303, "admin": 200},
    "/admin": {"anonymous": 303, "user": 403, "other": 403, "disabled": 303, "admin": 200},
    "/submit": {"anonymous": 200, "user": 200, "other": 200, "disabled": 200, "admin": 200},
    "/my-submissions": {"anonymous": 200, "user": 200, "other": 200, "disabled": 200, "admin": 200},
}


def test_page_matrix(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    mismatches = []
    for page, expected in PAGES.items():
        for who in WHO:
            b, _ = _client_for(env, who, "session")
            r = b.client.get(page, follow_redirects=False)
            if r.status_code != expected[who]:
                mismatches.append(f"{page} as {who}: {r.status_code} != {expected[who]}")
                continue
            if r.status_code == 303:
                assert r.headers["location"] == f"/login?next={page}"
            if r.status_code == 200 and who in ("user", "other", "admin"):
                assert f'data-user="{NAMES[who]}"' in r.text and 'name="csrf-token" content=""' not in r.text
                assert ('id="nav-admin"' in r.text) == (who == "admin")
            if r.status_code == 200 and who in ("anonymous", "disabled"):
                assert "data-user=" not in r.text and 'id="nav-login"' in r.text
    assert mismatches == []
