"""Issue 24, rows 10-12: tokens after password changes and resets, who may mint tokens, logout,
password strength and Unicode normalisation, reserved and malformed names, an admin un-approving
itself (TestClient over the real app on SQLite, as ``test_accounts.py``)."""

from __future__ import annotations

import unicodedata

import pytest

from server.models import ApiToken, User
from tests.server.accounts_helpers import API, PASSWORD, AccountsEnv, Browser, sqlite_accounts_env  # noqa: F401 -- pytest fixtures imported for their names (and helpers re-exported)


def _me(env: AccountsEnv, token: str) -> int:
    return Browser(env.app).client.get(f"{API}/me", headers={"Authorization": f"Bearer {token}"}).status_code


# ------------------------------------------------------------------------------------------ row 10
def test_admin_reset_revokes_the_users_tokens(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    assert _me(env, env.tokens["bob"]) == 200
    admin = env.browser("admin")
    r = admin.request("POST", f"{API}/admin/users/{env.user_id('bob')}/password", json={"password": "chosen by admin"})
    assert r.status_code == 200 and r.json()["tokens_revoked"] == 1, r.text
    assert _me(env, env.tokens["bob"]) == 401
    assert _me(env, env.tokens["alice"]) == 200  # nobody else's


def test_password_change_revokes_tokens_when_asked(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    bob = env.browser("bob")
    r = bob.request("POST", f"{API}/auth/password", json={"current_password": PASSWORD, "new_password": "a new passphrase 1"})
    assert r.status_code == 200 and r.json()["tokens_revoked"] == 0, r.text
    assert _me(env, env.tokens["bob"]) == 200  # kept unless asked
    bob.csrf = r.json()["csrf_token"]
    r = bob.request("POST", f"{API}/auth/password", json={"current_password": "a new passphrase 1",
                                                           "new_password": "another passphrase 2", "revoke_tokens": True})
    assert r.status_code == 200 and r.json()["tokens_revoked"] == 1, r.text
    assert _me(env, env.tokens["bob"]) == 401


def test_a_token_cannot_mint_tokens(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    anon = Browser(env.app)
    r = anon.client.post(f"{API}/me/tokens", json={"name": "child"}, headers=env.bearer("alice"))
    assert r.status_code == 403 and "session" in r.json()["detail"], r.text
    with env.session() as s:
        assert s.query(ApiToken).filter_by(name="child").count() == 0
    assert env.browser("alice").request("POST", f"{API}/me/tokens", json={"name": "laptop"}).status_code == 201


def test_logout_with_a_bearer_token_still_ends_the_cookie_session(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    b = env.browser("alice")
    cookie = b.session_cookie
    r = b.request("POST", f"{API}/auth/logout", csrf=False, headers=env.bearer("alice"))
    assert r.status_code == 204
    stale = Browser(env.app)
    stale.plant_session_cookie(cookie)  # type: ignore[arg-type]
    assert stale.request("GET", f"{API}/auth/session").json()["user"] is None


# ------------------------------------------------------------------------------------------ row 12
def test_an_admin_cannot_unapprove_itself(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    admin = env.browser("admin")
    r = admin.request("PATCH", f"{API}/admin/users/{env.user_id('admin')}", json={"is_approved": False})
    assert r.status_code == 409, r.text
    with env.session() as s:
        assert s.query(User).filter_by(name="admin").one().is_approved is True
    # others still can be
    assert admin.request("PATCH", f"{API}/admin/users/{env.user_id('bob')}", json={"is_approved": False}).status_code == 200


# ------------------------------------------------------------------------------------------ row 11
WEAK = ["a" * 10, "1234567890", "password12", " " * 10, "\x00" * 10, "Password123", "qwertyuiop", "aaaaabbbbb",
        "12121212121", "letmein2024"]


@pytest.mark.parametrize("password", WEAK, ids=lambda p: repr(p)[:20])
def test_weak_passwords_are_refused(sqlite_accounts_env: AccountsEnv, password: str) -> None:
    env = sqlite_accounts_env
    r = env.browser().signup("frank", "f@example.org", password=password)
    assert r.status_code == 422 and "password" in r.json()["detail"], r.text
    bob = env.browser("bob")
    r = bob.request("POST", f"{API}/auth/password", json={"current_password": PASSWORD, "new_password": password})
    assert r.status_code == 422, r.text
    admin = env.browser("admin")
    r = admin.request("POST", f"{API}/admin/users/{env.user_id('bob')}/password", json={"password": password})
    assert r.status_code == 422, r.text


def test_passwords_are_normalised_nfkc(sqlite_accounts_env: AccountsEnv) -> None:
    env = sqlite_accounts_env
    nfc = unicodedata.normalize("NFC", "Grüße aus Köln, café")
    nfd = unicodedata.normalize("NFD", nfc)
    assert nfc != nfd
    b = env.browser()
    assert b.signup("frank", "f@example.org", password=nfc).status_code == 201
    with env.session() as s:
        s.query(User).filter_by(name="frank").one().is_approved = True
    assert env.browser().login("frank", nfd).status_code == 200
    assert env.browser().login("frank", nfc).status_code == 200


def test_a_password_hashed_before_normalisation_still_logs_in_and_is_rehashed(sqlite_accounts_env: AccountsEnv) -> None:
    from server.passwords import hash_password, verify_password

    env = sqlite_accounts_env
    nfd = unicodedata.normalize("NFD", "Grüße aus Köln, café")
    with env.session() as s:
        s.add(User(name="legacy", password_hash=hash_password(nfd, env.settings), is_approved=True))
    assert env.browser().login("legacy", nfd).status_code == 200
    with env.session() as s:
        stored = s.query(User).filter_by(name="legacy").one().password_hash
    assert verify_password(stored, unicodedata.normalize("NFKC", nfd), env.settings)
    assert env.browser().login("legacy", unicodedata.normalize("NFC", nfd)).status_code == 200  # now either form


@pytest.mark.parametrize("name", ["administrator", "root", "adm1n", "Adm1n_2", "r00t", "ADMIN", "support", "sup.port",
                                  "4dmin", "cli", "superuser", "s-y-s-t-e-m"])
def test_reserved_names_are_refused(sqlite_accounts_env: AccountsEnv, name: str) -> None:
    r = sqlite_accounts_env.browser().signup(name, "r@example.org", password="a fine passphrase")
    assert r.status_code == 422 and "reserved" in r.json()["detail"], r.text


@pytest.mark.parametrize("name", ["frank\n", "frank\r", "fr\tank", "\nfrank", "frank\x00", "frank\x7f"],
                         ids=["trailing-lf", "trailing-cr", "tab", "leading-lf", "nul", "del"])
def test_control_characters_in_names_are_refused(sqlite_accounts_env: AccountsEnv, name: str) -> None:
    r = sqlite_accounts_env.browser().signup(name, "f@example.org", password="a fine passphrase")
    assert r.status_code == 422 and "control" in r.json()["detail"], r.text


def test_ordinary_names_and_passwords_still_work(sqlite_accounts_env: AccountsEnv) -> None:
    b = sqlite_accounts_env.browser()
    for name in ("frank", "rootbeer_fan", "supportive", "grasp-lab"):
        r = b.signup(name, "f@example.org", password="a fine passphrase")
        assert r.status_code == 201, (name, r.text)
