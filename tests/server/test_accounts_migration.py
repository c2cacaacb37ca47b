"""Migration 0004 (accounts) on SQLite and PostgreSQL: rows made before it keep working."""

from __future__ import annotations

from sqlalchemy import create_engine, text

from server import db
from server.security import authenticate, generate_token, hash_token


def test_existing_users_and_tokens_survive_the_accounts_migration(empty_database_url: str) -> None:
    db.upgrade(empty_database_url, "0002")
    token = generate_token()
    engine = create_engine(empty_database_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO users (id, name, is_admin, created_at) VALUES (1, 'old', false, CURRENT_TIMESTAMP)"))
            conn.execute(text("INSERT INTO api_tokens (user_id, token_hash, prefix, created_at, revoked) "
                              "VALUES (1, :h, :p, CURRENT_TIMESTAMP, false)"), {"h": hash_token(token), "p": token[:10]})
        db.upgrade(empty_database_url)
        with engine.connect() as conn:
            row = conn.execute(text("SELECT is_approved, is_disabled, password_hash, email FROM users")).one()
            assert tuple(row) == (True, False, None, None)
            assert conn.execute(text("SELECT name FROM api_tokens")).scalar_one() == ""
            assert set(conn.execute(text("SELECT count(*) FROM web_sessions UNION ALL SELECT count(*) FROM audit_log")).scalars()) == {0}
        from sqlalchemy.orm import Session

        with Session(engine) as s:
            user = authenticate(s, token)
            assert user is not None and user.name == "old" and user.is_active
        db.downgrade(empty_database_url, "0002")
        with engine.connect() as conn:  # back to the old schema, data kept
            assert conn.execute(text("SELECT name FROM users")).scalar_one() == "old"
            assert conn.execute(text("SELECT count(*) FROM api_tokens")).scalar_one() == 1  # no FK cascade on SQLite
    finally:
        engine.dispose()
        db.dispose_engines()
