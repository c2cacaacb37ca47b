"""``web.lookup.ServerLookup`` over a real migrated SQLite database (the server's models and rules)."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest

from web.lookup import InvalidToken, ServerLookup


@pytest.fixture
def lookup(tmp_path: Path, tiny_dataset: Path):  # type: ignore[no-untyped-def]
    from server import db
    from server.benchmarks import register_benchmark
    from server.models import Submission, User
    from server.security import issue_token
    from server.settings import Settings

    settings = Settings(data_dir=tmp_path, database_url=f"sqlite:///{tmp_path / 'sb.db'}")
    db.upgrade(settings.database_url)
    with db.session_scope(settings) as s:
        bench = register_benchmark(s, "tiny", tiny_dataset, detail_level="full")
        alice, bob = User(name="alice"), User(name="bob")
        s.add_all([alice, bob])
        s.flush()
        tokens = {"alice": issue_token(s, alice, settings), "bob": issue_token(s, bob, settings)}
        expired = issue_token(s, bob, settings)
        subs = {}
        for name, public in (("private", False), ("public", True)):
            sub = Submission(owner_id=alice.id, benchmark_id=bench.id, camera="realsense", splits=["test_seen"],
                             method_name=name, status="finished", sha256="0" * 64, size_bytes=1,
                             archive_path=f"/archives/{name}.zip", is_public=public)
            s.add(sub)
            s.flush()
            subs[name] = sub.id
    from sqlalchemy import select

    from server.models import ApiToken
    from server.security import hash_token

    with db.session_scope(settings) as s:
        row = s.scalar(select(ApiToken).where(ApiToken.token_hash == hash_token(expired)))
        row.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(days=1)
    yield ServerLookup(db.session_factory(settings)), tokens, subs, expired
    db.dispose_engines()


def test_benchmark_viewer_and_visibility(lookup, tiny_dataset: Path) -> None:  # type: ignore[no-untyped-def]
    lk, tokens, subs, expired = lookup
    b = lk.benchmark("tiny")
    assert b is not None and b.detail_level == "full" and Path(b.root) == tiny_dataset.resolve()
    assert "train" not in b.test_splits and b.test_splits["test_seen"] == [100]
    assert lk.benchmark("nope") is None
    alice, bob = lk.viewer(tokens["alice"]), lk.viewer(tokens["bob"])
    assert alice.name == "alice" and bob.name == "bob" and not alice.is_admin
    assert lk.viewer(None) is None
    for bad in ("sb_not_a_token", expired):
        with pytest.raises(InvalidToken):
            lk.viewer(bad)
    private = lk.visible_submission(subs["private"], alice)
    assert private is not None and private.archive_path == "/archives/private.zip" and private.benchmark == "tiny"
    assert lk.visible_submission(subs["private"], bob) is None
    assert lk.visible_submission(subs["private"], None) is None
    assert lk.visible_submission(subs["public"], None) is not None
    assert lk.visible_submission(999, alice) is None
