"""Migration 0007a_auth_limits (``api_tokens.revoked_at``) on SQLite and PostgreSQL: tokens revoked
before it are dated at the upgrade, live ones are not, and every token survives both ways."""

from __future__ import annotations

from sqlalchemy import create_engine, inspect, text

from server import db


def test_revoked_tokens_are_dated_and_kept_both_ways(empty_database_url: str) -> None:
    db.upgrade(empty_database_url, "0006")
    engine = create_engine(empty_database_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO users (id, name, is_admin, created_at) VALUES (1, 'old', false, CURRENT_TIMESTAMP)"))
            for tid, revoked in ((1, False), (2, True)):
                conn.execute(text("INSERT INTO api_tokens (id, user_id, token_hash, prefix, created_at, revoked, name) "
                                  "VALUES (:id, 1, :h, 'sb_', CURRENT_TIMESTAMP, :r, '')"),
                             {"id": tid, "h": f"{tid:064x}", "r": revoked})
        assert "revoked_at" not in {c["name"] for c in inspect(engine).get_columns("api_tokens")}
        db.upgrade(empty_database_url)
        with engine.connect() as conn:
            rows = dict(conn.execute(text("SELECT id, revoked_at FROM api_tokens")).all())
        assert rows[1] is None and rows[2] is not None
        db.downgrade(empty_database_url, "0006")
        assert "revoked_at" not in {c["name"] for c in inspect(engine).get_columns("api_tokens")}
        with engine.connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM api_tokens")).scalar_one() == 2
    finally:
        engine.dispose()
        db.dispose_engines()
