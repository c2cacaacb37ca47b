"""What one signed-in user can pile up, against ``suctionboard serve`` (issue 24 rows 6 and 7).

Row 6: pin/unpin calls each wrote an audit entry without limit, so 240 of them pushed every admin
action out of the 200 entries the console showed. Now pin changes are limited per user, a no-op
writes nothing, and the audit API filters by actor and by kind (admins / users) and paginates.

Row 7: revoked tokens were kept forever, the listing had no pages and creation no limit.
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select

from tests.security.stack import Stack, start_stack


@pytest.fixture
def user_stack(tmp_path: Path, redis_url: str, tiny_dataset: Path) -> Iterator[Stack]:
    from server import db

    stack = start_stack(tmp_path, f"sqlite:///{tmp_path / 'sb.db'}", redis_url, tiny_dataset, with_worker=False,
                        pin_changes_per_user=30, token_creations_per_user=20)
    try:
        yield stack
    finally:
        stack.server.stop()
        db.dispose_engines()


def _finished_submission(stack: Stack, owner: str) -> int:
    from server.models import Benchmark, Submission, User, utcnow

    with stack.session() as s:
        user = s.scalar(select(User).where(User.name == owner))
        bench = s.scalar(select(Benchmark).where(Benchmark.name == "tiny"))
        now = utcnow()
        sub = Submission(owner_id=user.id, benchmark_id=bench.id, camera="realsense", splits=["test_seen"],
                         method_name="Flooder", sha256="f" * 64, size_bytes=1, status="finished", submitted_at=now,
                         finished_at=now, evaluator_version="0", is_public=True, progress_total=1, progress_done=1)
        s.add(sub)
        s.flush()
        return sub.id


def test_pin_floods_cannot_push_admin_actions_out_of_view(user_stack: Stack) -> None:
    stack = user_stack
    carol = stack.request("GET", "/api/v1/admin/users?q=carol", "admin").json()["items"][0]["id"]
    for change in ({"is_disabled": True}, {"is_disabled": False}):
        assert stack.request("PATCH", f"/api/v1/admin/users/{carol}", "admin", json=change).status_code == 200
    sid = _finished_submission(stack, "alice")
    pin = f"/api/v1/submissions/{sid}/pin"
    assert stack.request("DELETE", pin, "alice").status_code == 200  # not pinned: a no-op, no entry
    codes = [stack.request("PUT" if i % 2 == 0 else "DELETE", pin, "alice").status_code for i in range(240)]
    assert codes[:29] == [200] * 29 and set(codes[29:]) == {429}, codes  # 30 per window, the no-op included
    r = stack.request("PUT", pin, "alice")
    assert r.status_code == 429 and int(r.headers["Retry-After"]) > 0
    # the log holds exactly the 29 real changes of alice...
    mine = stack.request("GET", "/api/v1/admin/audit?actor=ALICE&limit=10&offset=20", "admin").json()
    assert mine["total"] == 29 and len(mine["items"]) == 9
    assert {e["actor"] for e in mine["items"]} == {"alice"}
    users = stack.request("GET", "/api/v1/admin/audit?by=users", "admin").json()
    assert users["total"] == 29
    # ...and the admin's actions are one filter away, newest first
    admins = stack.request("GET", "/api/v1/admin/audit?by=admins&limit=5", "admin").json()
    assert [e["action"] for e in admins["items"]] == ["user.enable", "user.disable"], admins
    assert stack.request("GET", "/api/v1/admin/audit?by=robots", "admin").status_code == 422
    assert stack.request("GET", "/api/v1/admin/audit?by=admins", "alice").status_code == 403


def test_revoked_tokens_are_purged_listing_paginated_creation_limited(user_stack: Stack) -> None:
    from server.models import ApiToken, User

    import httpx

    from server import accounts

    stack = user_stack
    with stack.session() as s:  # tokens are minted from a browser session: alice logs in
        accounts.set_password(s, s.scalar(select(User).where(User.name == "alice")), "a long password!", stack.settings)
    browser = httpx.Client(base_url=stack.url, timeout=60)
    pre = browser.get("/api/v1/auth/csrf").json()["csrf_token"]
    csrf = browser.post("/api/v1/auth/login", json={"name": "alice", "password": "a long password!"},
                        headers={"X-CSRF-Token": pre}).json()["csrf_token"]

    def mint(name: str) -> httpx.Response:
        return browser.post("/api/v1/me/tokens", json={"name": name}, headers={"X-CSRF-Token": csrf})

    created = [mint(f"t{i}") for i in range(10)]
    assert [r.status_code for r in created] == [201] * 10
    ids = [r.json()["id"] for r in created]
    for tid in ids:
        assert stack.request("DELETE", f"/api/v1/me/tokens/{tid}", "alice").status_code == 204
    with stack.session() as s:  # five of them were revoked long ago
        for row in s.scalars(select(ApiToken).where(ApiToken.id.in_(ids[:5]))):
            assert row.revoked_at is not None
            row.revoked_at = row.revoked_at - dt.timedelta(days=31)
    assert mint("fresh").status_code == 201
    with stack.session() as s:
        alice = s.scalar(select(User.id).where(User.name == "alice"))
        left = set(s.scalars(select(ApiToken.id).where(ApiToken.user_id == alice, ApiToken.revoked.is_(True))))
    assert left == set(ids[5:])  # purged after the 30-day retention, the recent ones kept
    page = stack.request("GET", "/api/v1/me/tokens?limit=4&offset=0", "alice")
    rest = stack.request("GET", "/api/v1/me/tokens?limit=4&offset=4", "alice")
    total = 1 + 5 + 1  # the stack's own token, 5 revoked, "fresh"
    assert page.status_code == 200 and len(page.json()) == 4 and len(rest.json()) == total - 4
    assert page.headers["X-Total-Count"] == str(total)
    assert not {t["id"] for t in page.json()} & {t["id"] for t in rest.json()}
    more = [mint(f"m{i}").status_code for i in range(12)]
    assert more == [201] * 9 + [429] * 3, more  # 20 creations per window
