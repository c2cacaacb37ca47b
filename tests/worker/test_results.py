"""Idempotent upserts and the submission lock (SQLite; PostgreSQL runs in the e2e test)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from server.db import session_scope
from server.models import Benchmark, SceneResult, SplitResult, Submission, User
from worker import results


def _submission(settings) -> int:  # type: ignore[no-untyped-def]
    with session_scope(settings) as s:
        user = User(name="bob")
        bench = Benchmark(name="b", root="/nowhere", manifest={}, cameras=["realsense"],
                          splits={"test_seen": [100]}, views_per_scene=2)
        s.add_all([user, bench])
        s.flush()
        sub = Submission(owner_id=user.id, benchmark_id=bench.id, camera="realsense", splits=["test_seen"],
                         method_name="m", sha256="0" * 64, size_bytes=1)
        s.add(sub)
        s.flush()
        return int(sub.id)


def _settings(sqlite_url: str, tmp_path: Path):  # type: ignore[no-untyped-def]
    from server.settings import Settings

    return Settings(data_dir=tmp_path, database_url=sqlite_url)


def test_res_round_trip() -> None:
    res = np.random.default_rng(0).random((3, 50, 4))
    back = results.decode_res(results.encode_res(res))
    assert back.dtype == np.float64 and np.array_equal(back, res)


def test_scene_upsert_twice_keeps_one_row_and_old_runs(sqlite_url: str, tmp_path: Path) -> None:
    settings = _settings(sqlite_url, tmp_path)
    sid = _submission(settings)
    res = np.full((2, 50, 4), 0.5)
    for value in (0.25, 0.75):
        with session_scope(settings) as s:
            results.upsert_scene_result(s, submission_id=sid, run=1, scene_id=100, split="test_seen",
                                        evaluator_version="t", res=res * value / 0.5,
                                        metrics={"AP": value}, breakdown={"failures": {"collided": 1}})
    with session_scope(settings) as s:
        results.upsert_scene_result(s, submission_id=sid, run=2, scene_id=100, split="test_seen",
                                    evaluator_version="t", res=res, metrics={"AP": 0.5}, breakdown=None)
    with session_scope(settings) as s:
        rows = s.query(SceneResult).order_by(SceneResult.run).all()
        assert [(r.run, r.scene_id, r.metrics["AP"]) for r in rows] == [(1, 100, 0.75), (2, 100, 0.5)]
        assert np.allclose(results.decode_res(rows[0].res), 0.75)
        assert results.scene_ids_done(s, sid, 1) == {100}
        assert results.count_scene_results(s, sid, 2) == 1


def test_split_upsert_is_idempotent(sqlite_url: str, tmp_path: Path) -> None:
    settings = _settings(sqlite_url, tmp_path)
    sid = _submission(settings)
    for ap in (0.1, 0.2):
        with session_scope(settings) as s:
            results.upsert_split_result(s, submission_id=sid, run=1, split="all", evaluator_version="t",
                                        metrics={"AP": ap}, ci={"AP": (0.0, 1.0)}, curve=[[0.0] * 4] * 50,
                                        failures={"collided": 2}, n_scenes=1)
    with session_scope(settings) as s:
        rows = s.query(SplitResult).all()
        assert len(rows) == 1 and rows[0].metrics == {"AP": 0.2} and rows[0].ci == {"AP": [0.0, 1.0]}


def test_lock_submission_touches_heartbeat_and_reads_fresh(sqlite_url: str, tmp_path: Path) -> None:
    settings = _settings(sqlite_url, tmp_path)
    sid = _submission(settings)
    with session_scope(settings) as s:
        sub = results.lock_submission(s, sid)
        assert sub is not None and sub.heartbeat_at is not None
        assert results.lock_submission(s, sid + 1000) is None
