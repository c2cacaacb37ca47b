"""Sign-up, approval, login sessions, CSRF, expiry, password changes, rate limits, named tokens,
admin console API and the audit log (TestClient over the real app; SQLite and PostgreSQL)."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from server import audit
from server.models import ApiToken, AuditEntry, Benchmark, User, WebSession
from tests.server.accounts_helpers import API, PASSWORD, AccountsEnv, Browser, accounts_env, build, sqlite_accounts_env  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)
from tests.server.helpers import zip_archive


def test_signup_waits_for_approval_then_login_token_and_logout(accounts_env: AccountsEnv) -> None:
    env = accounts_env
    b = env.browser()
    r = b.signup("carol", "carol@example.org")
    assert r.status_code == 201, r.text
    assert r.json()["active"] is False and r.json()["user"]["is_approved"] is False
    with env.session() as s:
        carol = s.query(User).filter_by(name="carol").one()
        assert carol.password_hash.startswith("$argon2id$") and PASSWORD not in carol.password_hash
        assert carol.email == "carol@example.org"
    r = b.login("carol")
    assert r.status_code == 403 and "approval" in r.json()["detail"]
    assert b.session_cookie is None
    # the admin approves through the API (token-authenticated: no CSRF needed)
    cid = env.user_id("carol")
    r = b.client.patch(f"{API}/admin/users/{cid}", json={"is_approved": True}, headers=env.bearer("admin"))
    assert r.status_code == 200 and r.json()["is_approved"] is True
    r = b.login("carol")
    assert r.status_code == 200, r.text
    cookie = next(h for h in r.headers.get_list("set-cookie") if h.startswith("sb_session="))
    assert "HttpOnly" in cookie and "SameSite=lax" in cookie.replace("Lax", "lax") and "Secure" not in cookie
    assert b.request("GET", f"{API}/auth/session").json()["user"]["name"] == "carol"
    assert b.request("GET", f"{API}/me").json() == {"id": cid, "name": "carol", "is_admin": False}
    # a named token: secret once, then prefix / created / last use
    r = b.request("POST", f"{API}/me/tokens", json={"name": "laptop"})
    assert r.status_code == 201, r.text
    secret = r.json()["token"]
    assert secret.startswith(r.json()["prefix"]) and r.json()["last_used_at"] is None
    anon = Browser(env.app)
    assert anon.client.get(f"{API}/me", headers={"Authorization": f"Bearer {secret}"}).json()["name"] == "carol"
    listed = b.request("GET", f"{API}/me/tokens").json()
    assert [t["name"] for t in listed] == ["laptop"] and "token" not in listed[0]
    assert listed[0]["last_used_at"] is not None
    # upload with the session cookie (CSRF header) works like with a token
    r = b.request("POST", f"{API}/submissions", data={"benchmark": "tiny", "camera": "realsense", "method_name": "M"},
                  files={"file": ("s.zip", zip_archive(), "application/zip")})
    assert r.status_code == 202, r.text
    # revoke, then the token is refused
    assert b.request("DELETE", f"{API}/me/tokens/{listed[0]['id']}").status_code == 204
    assert anon.client.get(f"{API}/me", headers={"Authorization": f"Bearer {secret}"}).status_code == 401
    # logout ends the session server-side
    old_cookie = b.session_cookie
    assert b.request("POST", f"{API}/auth/logout").status_code == 204
    assert b.request("GET", f"{API}/auth/session").json()["user"] is None
    anon.plant_session_cookie(old_cookie)
    assert anon.client.get(f"{API}/me").status_code == 401


def test_signup_active_at_once_when_approval_is_off(tmp_path: Path) -> None:
    from server import db

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    env = build(url, tmp_path, signup_requires_approval=False)
    b = env.browser()
    r = b.signup("erin")
    assert r.status_code == 201 and r.json()["active"] is True
    assert b.login("erin").status_code == 200


def test_signup_rules(sqlite_accounts_env: AccountsEnv) -> None:
    b = sqlite_accounts_env.browser()
    assert b.signup("ALICE").status_code == 409  # taken, case-insensitively
    assert b.signup("x").status_code == 422
    assert b.signup("frank", email="not-an-email").status_code == 422
    assert b.signup("frank", password="short").status_code == 422
    r = b.client.post(f"{API}/auth/signup", json={"name": "frank", "email": "f@example.org", "password": PASSWORD})
    assert r.status_code == 403 and "CSRF" in r.json()["detail"]  # no pre-session token


def test_secure_cookie_setting(tmp_path: Path) -> None:
    from server import db

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    env = build(url, tmp_path, cookie_secure=True, session_lifetime_seconds=3600)
    b = Browser(env.app, base_url="https://testserver")  # Secure cookies travel over HTTPS only
    csrf = b.presession()
    r = b.client.post(f"{API}/auth/login", json={"name": "alice", "password": PASSWORD}, headers={"X-CSRF-Token": csrf})
    cookie = next(h for h in r.headers.get_list("set-cookie") if h.startswith("sb_session="))
    assert "Secure" in cookie and "Max-Age=3600" in cookie and "HttpOnly" in cookie
    assert Browser(env.app).login("alice").status_code == 403  # over plain HTTP the CSRF cookie is not sent back


def test_generic_message_for_unknown_user_and_wrong_password(sqlite_accounts_env: AccountsEnv) -> None:
    b = sqlite_accounts_env.browser()
    unknown, wrong = b.login("nobody-here"), b.login("alice", "wrong password!")
    assert unknown.status_code == wrong.status_code == 401
    assert unknown.json() == wrong.json() == {"detail": "invalid username or password"}


def test_csrf_refused_without_the_token(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    b = env.browser("alice")
    r = b.request("POST", f"{API}/me/tokens", csrf=False, json={"name": "x"})
    assert r.status_code == 403 and "CSRF" in r.json()["detail"]
    r = b.request("POST", f"{API}/me/tokens", csrf=False, json={"name": "x"}, headers={"X-CSRF-Token": "forged"})
    assert r.status_code == 403
    assert b.request("POST", f"{API}/auth/logout", csrf=False).status_code == 403
    r = b.request("POST", f"{API}/submissions", csrf=False, data={"benchmark": "tiny", "camera": "realsense", "method_name": "M"},
                  files={"file": ("s.zip", zip_archive(), "application/zip")})
    assert r.status_code == 403
    with env.session() as s:
        assert s.query(ApiToken).filter_by(name="x").count() == 0
    # another session's token does not fit this session
    other = env.browser("alice")
    assert b.request("POST", f"{API}/me/tokens", csrf=False, json={"name": "x"},
                     headers={"X-CSRF-Token": other.csrf}).status_code == 403
    # token-authenticated requests need no CSRF token, even with a session cookie present
    r = b.client.delete(f"{API}/me/tokens/999999", headers=env.bearer("alice"))
    assert r.status_code == 404
    # safe methods need none
    assert b.request("GET", f"{API}/me/tokens", csrf=False).status_code == 200
    # login without the double-submit cookie value is refused
    fresh = Browser(env.app)
    fresh.presession()
    r = fresh.client.post(f"{API}/auth/login", json={"name": "alice", "password": PASSWORD}, headers={"X-CSRF-Token": "guess"})
    assert r.status_code == 403 and fresh.session_cookie is None


def test_new_session_id_at_login_no_fixation(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    b = env.browser()
    b.plant_session_cookie("attacker-chosen-value")
    assert b.login("alice").status_code == 200
    first = b.session_cookie
    assert first and first != "attacker-chosen-value"
    assert b.login("alice").status_code == 200
    assert b.session_cookie != first
    stale = Browser(env.app)
    stale.plant_session_cookie(first)
    assert stale.client.get(f"{API}/me").status_code == 401  # the replaced session is gone


def test_session_expiry(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    b = env.browser("alice")
    assert b.request("GET", f"{API}/me").status_code == 200
    with env.session() as s:
        row = s.query(WebSession).one()
        assert dt.timedelta(seconds=env.settings.session_lifetime_seconds - 60) < row.expires_at - row.created_at \
            <= dt.timedelta(seconds=env.settings.session_lifetime_seconds)
        row.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
    assert b.request("GET", f"{API}/me").status_code == 401
    assert b.request("GET", f"{API}/auth/session").json()["user"] is None
    with env.session() as s:
        assert s.query(WebSession).count() == 0  # expired rows are removed


def test_password_change_ends_other_sessions(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    laptop, phone = env.browser("alice"), env.browser("alice")
    r = laptop.request("POST", f"{API}/auth/password", json={"current_password": "wrong one!!", "new_password": "another long one"})
    assert r.status_code == 403
    r = laptop.request("POST", f"{API}/auth/password", json={"current_password": PASSWORD, "new_password": "another long one"})
    assert r.status_code == 200, r.text
    laptop.csrf = r.json()["csrf_token"]
    assert phone.request("GET", f"{API}/me").status_code == 401
    assert laptop.request("GET", f"{API}/me").status_code == 200  # the browser that changed it got a new session
    assert laptop.request("POST", f"{API}/me/tokens", json={"name": "n"}).status_code == 201
    assert env.browser().login("alice").status_code == 401
    assert env.browser().login("alice", "another long one").status_code == 200
    # API tokens are not passwords: they keep working
    assert laptop.client.get(f"{API}/me", headers=env.bearer("alice")).status_code == 200


def test_admin_password_reset(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    bob = env.browser("bob")
    admin = env.browser("admin")
    bid = env.user_id("bob")
    r = admin.request("POST", f"{API}/admin/users/{bid}/password", json={})
    assert r.status_code == 200 and r.json()["sessions_ended"] == 1
    generated = r.json()["password"]
    assert generated and len(generated) >= 10
    assert bob.request("GET", f"{API}/me").status_code == 401
    assert env.browser().login("bob", generated).status_code == 200
    r = admin.request("POST", f"{API}/admin/users/{bid}/password", json={"password": "chosen by admin"})
    assert r.status_code == 200 and r.json()["password"] is None
    assert env.browser().login("bob", "chosen by admin").status_code == 200
    actions = [a["action"] for a in admin.request("GET", f"{API}/admin/audit").json()["items"]]
    assert actions == ["user.reset_password", "user.reset_password"]


def test_login_rate_limit_per_account_and_ip(tmp_path: Path) -> None:
    from server import db

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    env = build(url, tmp_path, login_attempts_per_account=3, login_attempts_per_ip=6, rate_limit_window_seconds=600)
    b = env.browser()
    assert [b.login("alice", "bad password!").status_code for _ in range(3)] == [401, 401, 401]
    r = b.login("alice", "bad password!")  # this address's guesses at alice are used up
    assert r.status_code == 429 and 1 <= int(r.headers["Retry-After"]) <= 600
    assert b.login("bob").status_code == 200  # other accounts are not locked out...
    codes = [b.login("nobody", "bad password!").status_code for _ in range(2)]
    assert codes[:1] == [401] and codes[1] == 429  # ...until the address's limit (6 attempts)
    assert b.login("bob").status_code == 429


def test_signup_rate_limit_per_ip(tmp_path: Path) -> None:
    from server import db

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    env = build(url, tmp_path, signup_attempts_per_ip=2)
    b = env.browser()
    assert b.signup("user-one").status_code == 201
    assert b.signup("user-two").status_code == 201
    r = b.signup("user-three")
    assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0


def test_disabled_user_loses_sessions_and_tokens(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    bob = env.browser("bob")
    admin = env.browser("admin")
    bid = env.user_id("bob")
    assert admin.request("PATCH", f"{API}/admin/users/{bid}", json={"is_disabled": True}).status_code == 200
    assert bob.request("GET", f"{API}/me").status_code == 401
    assert bob.client.get(f"{API}/me", headers=env.bearer("bob")).status_code == 401
    r = env.browser().login("bob")
    assert r.status_code == 403 and "disabled" in r.json()["detail"]
    assert admin.request("PATCH", f"{API}/admin/users/{bid}", json={"is_disabled": False}).status_code == 200
    assert bob.client.get(f"{API}/me", headers=env.bearer("bob")).status_code == 200
    # admins cannot lock themselves out
    aid = env.user_id("admin")
    assert admin.request("PATCH", f"{API}/admin/users/{aid}", json={"is_admin": False}).status_code == 409
    assert admin.request("PATCH", f"{API}/admin/users/{aid}", json={"is_disabled": True}).status_code == 409


def _dataset_folder(tmp_path: Path) -> Path:
    """The smallest folder ``register_benchmark`` accepts (a manifest with a GT hash)."""
    import json

    root = tmp_path / "ds"
    root.mkdir()
    (root / "benchmark.json").write_text(json.dumps({
        "name": "synth", "version": "1", "cameras": ["realsense"], "views_per_scene": 2, "gt_sha256": "cd" * 32,
        "splits": {"train": [0], "test_seen": [100], "test_novel": [160]}}))
    return root


def test_admin_console_api_and_audit_log(accounts_env: AccountsEnv, tmp_path: Path) -> None:
    env = accounts_env
    tiny_dataset = _dataset_folder(tmp_path)
    admin = env.browser("admin")
    alice = env.browser("alice")
    r = alice.request("POST", f"{API}/submissions", data={"benchmark": "tiny", "camera": "realsense", "method_name": "M"},
                      files={"file": ("s.zip", zip_archive(), "application/zip")})
    sid = r.json()["id"]
    # users: make admin and back
    bid = env.user_id("bob")
    assert admin.request("PATCH", f"{API}/admin/users/{bid}", json={"is_admin": True}).json()["is_admin"] is True
    assert admin.request("PATCH", f"{API}/admin/users/{bid}", json={"is_admin": False}).json()["is_admin"] is False
    pending = admin.request("GET", f"{API}/admin/users?state=disabled").json()["items"]
    assert [u["name"] for u in pending] == ["dave"] and pending[0]["email"] is None
    # submissions: all / filtered, hide, baseline, cancel
    listed = admin.request("GET", f"{API}/submissions?all=true&owner=alice&status=uploaded").json()
    assert [i["id"] for i in listed["items"]] == [sid]
    assert admin.request("PATCH", f"{API}/submissions/{sid}", json={"hidden": True, "is_baseline": True}).status_code == 200
    assert admin.request("POST", f"{API}/submissions/{sid}/cancel").json()["status"] == "cancelled"
    # benchmarks: register from a server path, detail level, bulk rerun
    r = admin.request("POST", f"{API}/admin/benchmarks", json={"name": "synth", "root": str(tiny_dataset), "detail_level": "none"})
    assert r.status_code == 201, r.text
    assert r.json()["detail_level"] == "none" and r.json()["scene_counts"]
    assert admin.request("POST", f"{API}/admin/benchmarks", json={"name": "synth", "root": str(tiny_dataset)}).status_code == 409
    assert admin.request("POST", f"{API}/admin/benchmarks", json={"name": "bad", "root": "/nonexistent/x"}).status_code == 422
    r = admin.request("PATCH", f"{API}/admin/benchmarks/synth", json={"detail_level": "full"})
    assert r.status_code == 200 and r.json()["detail_level"] == "full"
    r = admin.request("POST", f"{API}/benchmarks/tiny/rerun?include_failed=true")
    assert r.status_code == 200
    with env.session() as s:
        assert s.query(Benchmark).filter_by(name="synth").one().detail_level == "full"
    log = admin.request("GET", f"{API}/admin/audit").json()
    assert [e["action"] for e in reversed(log["items"])] == [
        "user.make_admin", "user.remove_admin", "submission.edit", "submission.cancel", "benchmark.register",
        "benchmark.detail_level", "benchmark.rerun"]
    assert all(e["actor"] == "admin" for e in log["items"]) and log["total"] == 7
    edit = next(e for e in log["items"] if e["action"] == "submission.edit")
    assert edit["target"] == f"submission:{sid}" and edit["details"]["changes"] == {"hidden": True, "is_baseline": True}
    assert admin.request("GET", f"{API}/admin/audit?action=user.").json()["total"] == 2
    # the owner's own edits and cancels are not admin actions
    alice.request("PATCH", f"{API}/submissions/{sid}", json={"description": "mine"})
    assert admin.request("GET", f"{API}/admin/audit").json()["total"] == 7


def test_audit_log_is_append_only(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    with env.session() as s:
        admin = s.query(User).filter_by(name="admin").one()
        audit.record(s, admin, "user.approve", "user:9")
    with pytest.raises(audit.AuditLogIsAppendOnly):
        with env.session() as s:
            s.query(AuditEntry).one().action = "user.disable"
    with pytest.raises(audit.AuditLogIsAppendOnly):
        with env.session() as s:
            s.delete(s.query(AuditEntry).one())
    with env.session() as s:
        assert [(e.action, e.target) for e in s.query(AuditEntry).all()] == [("user.approve", "user:9")]


def test_cli_created_users_and_tokens_keep_working(sqlite_accounts_env: AccountsEnv) -> None:
    """Accounts made before this change (no password, no e-mail, token only) still authenticate."""
    env = sqlite_accounts_env
    c = Browser(env.app).client
    assert c.get(f"{API}/me", headers=env.bearer("alice")).json()["name"] == "alice"
    r = c.post(f"{API}/submissions", headers=env.bearer("alice"),
               data={"benchmark": "tiny", "camera": "realsense", "method_name": "M"},
               files={"file": ("s.zip", zip_archive(), "application/zip")})
    assert r.status_code == 202
    with env.session() as s:
        u = User(name="legacy")  # as `suctionboard admin create-user` made them
        s.add(u)
    assert env.browser().login("legacy", "").status_code in (401, 422)
    assert env.browser().login("legacy", "anything long enough").status_code == 401


def test_default_hash_parameters_and_rehash_on_login(sqlite_accounts_env: AccountsEnv) -> None:
    from server.passwords import hash_password, needs_rehash, verify_password
    from server.settings import Settings

    default = Settings(database_url="sqlite://", broker_url="memory://")
    h = hash_password("a long password", default)
    assert h.startswith("$argon2id$") and "m=19456,t=2,p=1" in h
    assert verify_password(h, "a long password", default) and not verify_password(h, "another one!", default)
    assert needs_rehash(h, sqlite_accounts_env.settings)  # test settings use cheaper parameters
    with sqlite_accounts_env.session() as s:
        s.query(User).filter_by(name="alice").one().password_hash = h
    assert sqlite_accounts_env.browser().login("alice", "a long password").status_code == 200
    with sqlite_accounts_env.session() as s:
        assert "m=1024,t=1,p=1" in s.query(User).filter_by(name="alice").one().password_hash


def test_password_change_guesses_are_rate_limited(tmp_path: Path) -> None:
    from server import db

    url = f"sqlite:///{tmp_path / 'a.db'}"
    db.upgrade(url)
    env = build(url, tmp_path, password_changes_per_account=2)
    b = env.browser("bob")
    body = {"current_password": "a wrong guess", "new_password": "a new long password"}
    assert [b.request("POST", f"{API}/auth/password", json=body).status_code for _ in range(3)] == [403, 403, 429]
    r = b.request("POST", f"{API}/auth/password", json={**body, "current_password": PASSWORD})
    assert r.status_code == 429 and "Retry-After" in r.headers


def test_password_hashing_is_bounded_in_concurrency(monkeypatch) -> None:
    """A flood of log-ins queues for the hashing slots instead of allocating argon2 memory per request."""
    import threading
    import time

    from server import passwords
    from server.settings import Settings

    settings = Settings(database_url="sqlite://", broker_url="memory://", password_hash_concurrency=2)
    active, peak, lock = [0], [0], threading.Lock()

    class Slow:
        def hash(self, password: str) -> str:
            with lock:
                active[0] += 1
                peak[0] = max(peak[0], active[0])
            time.sleep(0.05)
            with lock:
                active[0] -= 1
            return "$argon2id$fake"

    monkeypatch.setattr(passwords, "hasher", lambda _s: Slow())
    threads = [threading.Thread(target=passwords.hash_password, args=("pw", settings)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert peak[0] == 2
