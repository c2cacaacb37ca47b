"""Issue 24, row 13, against the real ``suctionboard serve`` process: forwarded addresses are used
only from the proxies in ``trusted_proxies`` (each real client then has its own log-in budget),
ignored from anyone else and by default, and the session cookies are ``Secure`` whenever the
request came over https (as a trusted proxy's ``X-Forwarded-Proto`` says) or ``cookie_secure`` is on."""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.fixtures.services import free_port, service_env
from tests.security.stack import ServerProcess

PER_IP = 3


@pytest.fixture
def serve(tmp_path: Path) -> Iterator:  # type: ignore[type-arg]
    servers: list[ServerProcess] = []

    def start(**values: object) -> ServerProcess:
        d = tmp_path / f"s{len(servers)}"
        (d / "var").mkdir(parents=True)
        env = service_env({"data_dir": d / "var", "database_url": f"sqlite:///{d / 'sb.db'}", "broker_url": "memory://",
                           "password_hash_time_cost": 1, "password_hash_memory_kib": 1024,
                           "login_attempts_per_ip": PER_IP, **values})
        server = ServerProcess(env, d / "server.log", port=free_port())
        servers.append(server)
        return server

    yield start
    for s in servers:
        s.stop()


def _login(server: ServerProcess, forwarded_for: str | None = None, proto: str | None = None) -> httpx.Response:
    headers = {}
    if forwarded_for:
        headers["X-Forwarded-For"] = forwarded_for
    if proto:
        headers["X-Forwarded-Proto"] = proto
    with httpx.Client(base_url=server.url, headers=headers) as c:
        csrf = c.get("/api/v1/auth/csrf").json()["csrf_token"]
        return c.post("/api/v1/auth/login", json={"name": f"nobody{secrets.token_hex(3)}", "password": "x" * 12},
                      headers={"X-CSRF-Token": csrf})


def _budget_used(server: ServerProcess, forwarded_for: str | None) -> list[int]:
    return [_login(server, forwarded_for).status_code for _ in range(PER_IP + 1)]


def test_forwarded_addresses_from_a_trusted_proxy_get_their_own_budget(serve) -> None:  # type: ignore[no-untyped-def]
    server = serve(trusted_proxies="127.0.0.1")
    assert _budget_used(server, "203.0.113.7") == [401] * PER_IP + [429]
    assert _login(server, "203.0.113.8").status_code == 401  # another client behind the proxy: not limited
    assert _login(server, "203.0.113.7").status_code == 429


@pytest.mark.parametrize("proxies", ["", "10.9.9.9,192.0.2.0/24"], ids=["default", "other-proxies"])
def test_forwarded_addresses_from_anyone_else_are_ignored(serve, proxies: str) -> None:  # type: ignore[no-untyped-def]
    server = serve(trusted_proxies=proxies)
    assert _budget_used(server, "203.0.113.7") == [401] * PER_IP + [429]
    assert _login(server, "203.0.113.8").status_code == 429  # the peer's budget: the header is not believed


def _cookie_flags(response: httpx.Response, name: str) -> str:
    return next(h for h in response.headers.get_list("set-cookie") if h.startswith(name + "="))


def test_cookies_are_secure_over_https_behind_a_trusted_proxy(serve) -> None:  # type: ignore[no-untyped-def]
    trusted, untrusted = serve(trusted_proxies="127.0.0.1"), serve()
    https = httpx.get(trusted.url + "/api/v1/auth/csrf", headers={"X-Forwarded-Proto": "https"})
    assert "secure" in _cookie_flags(https, "sb_csrf").lower()
    plain = httpx.get(trusted.url + "/api/v1/auth/csrf")
    assert "secure" not in _cookie_flags(plain, "sb_csrf").lower()
    spoofed = httpx.get(untrusted.url + "/api/v1/auth/csrf", headers={"X-Forwarded-Proto": "https"})
    assert "secure" not in _cookie_flags(spoofed, "sb_csrf").lower()


def test_cookie_secure_setting_always_sets_the_flag(serve) -> None:  # type: ignore[no-untyped-def]
    server = serve(cookie_secure="true")
    assert "secure" in _cookie_flags(httpx.get(server.url + "/api/v1/auth/csrf"), "sb_csrf").lower()


def test_a_wildcard_proxy_list_is_refused() -> None:
    from pydantic import ValidationError

    from server.settings import Settings

    with pytest.raises(ValidationError, match="believe forwarded addresses from anyone"):
        Settings(trusted_proxies="*")
