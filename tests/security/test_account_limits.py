"""Log-in limits against ``suctionboard serve`` (issue 24 rows 2 and 4).

Row 2: a stranger's wrong guesses at a name must not lock its owner out: guesses are limited per
(name, address) and per name over all the addresses that never logged into it, and an address
the owner logged in from keeps its own budget. With ``--workers 2`` and the Redis storage the
limits hold across the worker processes.

Row 4: requests refused by the per-address limit must not grow the server: 30,000 log-ins and
10,000 sign-ups, each with a name of its own, cost <= 8 MiB of peak RSS.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.security import auth_load as L
from tests.security.conftest import _figures
from tests.security.stack import Meter, Stack, start_stack

PASSWORD = "correct horse battery"
LIMITED_BOUND_MIB = 8
LOGINS, SIGNUPS = 30_000, 10_000  # limited requests, each with a name of its own


def _with_password(stack: Stack, name: str = "alice") -> None:
    from sqlalchemy import select

    from server import accounts
    from server.models import User

    with stack.session() as s:
        user = s.scalar(select(User).where(User.name == name))
        accounts.set_password(s, user, PASSWORD, stack.settings)


@pytest.fixture
def limits_stack(request: pytest.FixtureRequest, tmp_path: Path, redis_url: str, tiny_dataset: Path) -> Iterator[Stack]:
    from server import db

    overrides = dict(getattr(request, "param", {}))
    workers = overrides.pop("workers", 1)
    if overrides.pop("redis_limits", False):
        overrides["rate_limit_storage_url"] = redis_url
    stack = start_stack(tmp_path, f"sqlite:///{tmp_path / 'sb.db'}", redis_url, tiny_dataset, with_worker=False,
                        workers=workers, **overrides)
    _with_password(stack)
    try:
        yield stack
    finally:
        stack.server.stop()
        db.dispose_engines()


@pytest.mark.parametrize("limits_stack", [{"login_attempts_per_account_total": 15}], indirect=True)
def test_strangers_cannot_lock_the_owner_out(limits_stack: Stack) -> None:
    url = limits_stack.url
    owner, stranger = "127.0.0.1", "127.0.0.2"
    # a stranger guesses: 5 wrong passwords count, then that address is refused for this name
    codes = [L.login(url, "alice", f"guess number {i}", source=stranger).status_code for i in range(8)]
    assert codes == [401] * 5 + [429] * 3, codes
    r = L.login(url, "alice", "guess number 9", source=stranger)
    assert r.status_code == 429 and 1 <= int(r.headers["Retry-After"]) <= 300
    # ...and the owner's right password still works from their own address (it was 429 before)
    assert L.login(url, "alice", PASSWORD, source=owner).status_code == 200
    # more strangers use up the name's total: 15 attempts from addresses that had not logged in
    # (the stranger's 5, the owner's first log-in above, 9 of these), the rest refused unhashed
    more = L.failed_logins(url, L.loopback(3, first=3), 5, name="alice", concurrency=1)
    assert more[401] == 9 and more[429] == 6, more
    assert L.login(url, "alice", PASSWORD, source="127.0.0.30").status_code == 429  # a new address waits
    # the owner's known address keeps its own budget: a typo, then the right password
    assert L.login(url, "alice", "a typo of mine", source=owner).status_code == 401
    assert L.login(url, "alice", PASSWORD, source=owner).status_code == 200
    # other accounts are untouched
    assert L.login(url, "bob", "anything at all", source=stranger).status_code == 401


@pytest.mark.parametrize("limits_stack", [{"workers": 2, "redis_limits": True}], indirect=True)
def test_limits_hold_across_worker_processes(limits_stack: Stack) -> None:
    """``--workers 2`` with the Redis storage: 12 guesses from one address over fresh connections
    (spread over both processes) still get exactly 5 tries at a name and 20 per address."""
    url, stranger = limits_stack.url, "127.0.0.2"
    codes = [L.login(url, "alice", f"guess number {i}", source=stranger).status_code for i in range(12)]
    assert codes == [401] * 5 + [429] * 7, codes
    other = L.failed_logins(url, [stranger], 20, concurrency=1, tag="ip")
    assert other[401] == 8 and other[429] == 12, other  # 12 + 8 = the address's 20


def _csrf(url: str) -> dict[str, str]:
    r = httpx.get(url + L.CSRF)
    token = r.json()["csrf_token"]
    cookie = "; ".join(f"{k}={v}" for k, v in r.cookies.items())
    return {"X-CSRF-Token": token, "Cookie": cookie}


@pytest.mark.slow
def test_limited_requests_do_not_grow_the_server(limits_stack: Stack) -> None:
    """30,000 log-ins and 10,000 sign-ups with distinct names, all over the address's limit."""
    stack = limits_stack
    host, port = "127.0.0.1", stack.server.port
    headers = _csrf(stack.url)
    L.failed_logins(stack.url, [None], 20, tag="use-up")  # the address's 20 log-ins
    for i in range(5):  # and its 5 sign-ups
        httpx.post(stack.url + "/api/v1/auth/signup", headers=headers,
                   json={"name": f"fresh-user-{i}", "email": f"u{i}@example.org", "password": "a long password"})
    pad = "x" * 30  # names of 50 characters: what a key costs shows
    logins = [json.dumps({"name": f"sprayed-{pad}-{i:08d}", "password": "x"}).encode() for i in range(LOGINS)]
    signups = [json.dumps({"name": f"sprayed-{pad}-{i:08d}", "email": f"s{i}@example.org",
                           "password": "a long password"}).encode() for i in range(SIGNUPS)]
    L.raw_posts(host, port, L.LOGIN, [b'{"name": "warm-up-name", "password": "x"}'] * 500, headers)  # warm the path
    meter = Meter({"server": stack.server.pids})
    meter.start()
    login_codes = L.raw_posts(host, port, L.LOGIN, logins, headers)
    signup_codes = L.raw_posts(host, port, "/api/v1/auth/signup", signups, headers)
    growth = meter.stop()["server"]
    _figures.add(f"limited-requests-{LOGINS}+{SIGNUPS}", {"server": growth}, [])
    assert login_codes == {429: LOGINS} and signup_codes == {429: SIGNUPS}, (login_codes, signup_codes)
    assert growth <= LIMITED_BOUND_MIB, f"server grew {growth} MiB over {LOGINS + SIGNUPS} limited requests"
