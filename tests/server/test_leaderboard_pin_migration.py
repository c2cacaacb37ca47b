"""Migration 0005 (leaderboard pins) on SQLite and PostgreSQL: submissions made before it are unpinned
and survive the migration both ways."""

from __future__ import annotations

from sqlalchemy import create_engine, inspect, text

from server import db


def test_existing_submissions_are_unpinned_and_kept_both_ways(empty_database_url: str) -> None:
    db.upgrade(empty_database_url, "0004")
    engine = create_engine(empty_database_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO users (id, name, is_admin, created_at) VALUES (1, 'old', false, CURRENT_TIMESTAMP)"))
            conn.execute(text("INSERT INTO benchmarks (id, name, root, manifest, cameras, splits, views_per_scene, "
                              "detail_level, created_at) VALUES (1, 'b', '/x', '{}', '[\"realsense\"]', '{}', 1, "
                              "'per_scene', CURRENT_TIMESTAMP)"))
            conn.execute(text(
                "INSERT INTO submissions (id, owner_id, benchmark_id, camera, splits, method_name, description, status, "
                "progress_done, progress_total, sha256, size_bytes, submitted_at, updated_at, is_public, is_baseline, "
                "hidden, run) VALUES (7, 1, 1, 'realsense', '[]', 'Old', '', 'finished', 0, 0, :sha, 1, "
                "CURRENT_TIMESTAMP, CURRENT_TIMESTAMP, true, false, false, 1)"), {"sha": "0" * 64})
        assert "pinned_at" not in {c["name"] for c in inspect(engine).get_columns("submissions")}
        db.upgrade(empty_database_url)
        with engine.connect() as conn:
            assert tuple(conn.execute(text("SELECT id, method_name, pinned_at FROM submissions")).one()) == (7, "Old", None)
        db.downgrade(empty_database_url, "0004")
        assert "pinned_at" not in {c["name"] for c in inspect(engine).get_columns("submissions")}
        with engine.connect() as conn:
            assert conn.execute(text("SELECT method_name FROM submissions WHERE id = 7")).scalar_one() == "Old"
    finally:
        engine.dispose()
        db.dispose_engines()
