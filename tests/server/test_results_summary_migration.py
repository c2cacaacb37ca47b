"""Migration 0006 (summaries in the ``Results.brief()`` layout) on SQLite and PostgreSQL: finished
submissions stored before it in the old ``{overall, per_split}`` layout keep their metrics, and the
list API ("My submissions") shows their AP after the upgrade; running it again changes nothing; the
downgrade gives the old layout back."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from evaluator.protocol import METRIC_NAMES
from evaluator.results import Results, SplitResults
from server import db
from server.db import session_scope
from server.main import create_app
from server.models import User
from server.security import issue_token
from tests.server.helpers import make_settings


def _metrics(ap: float) -> dict[str, float]:
    return {name: ap - i for i, name in enumerate(METRIC_NAMES)}


def _summaries(engine: Any) -> dict[int, Any]:
    with engine.connect() as conn:
        rows = conn.execute(text("SELECT id, summary FROM submissions ORDER BY id")).all()
    return {i: (json.loads(s) if isinstance(s, str) else s) for i, s in rows}


def _insert_pre_0006(engine: Any) -> None:
    sub_sql = text(
        "INSERT INTO submissions (id, owner_id, benchmark_id, camera, splits, method_name, description, status, "
        "progress_done, progress_total, sha256, size_bytes, submitted_at, updated_at, is_public, is_baseline, "
        "hidden, run, summary, evaluator_version) VALUES (:id, 1, 1, 'realsense', '[]', :name, '', :status, 0, 0, "
        ":sha, 1, CURRENT_TIMESTAMP, CURRENT_TIMESTAMP, true, false, false, :run, :summary, '0.1.0')")
    split_sql = text(
        "INSERT INTO split_results (submission_id, run, split, evaluator_version, metrics, ci, curve, failures, "
        "n_scenes, created_at) VALUES (:sid, :run, :split, '0.1.0', :metrics, :ci, NULL, :failures, :n, "
        "CURRENT_TIMESTAMP)")
    old = {"overall": _metrics(40.0), "per_split": {"test_seen": _metrics(50.0)}}
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO users (id, name, is_admin, created_at) VALUES (1, 'old', false, CURRENT_TIMESTAMP)"))
        conn.execute(text("INSERT INTO benchmarks (id, name, root, manifest, cameras, splits, views_per_scene, "
                          "detail_level, created_at) VALUES (1, 'b', '/x', '{}', '[\"realsense\"]', '{}', 1, "
                          "'per_scene', CURRENT_TIMESTAMP)"))
        # 7: finished in run 2, old layout; its run-1 rows (other metrics) must not be used
        # 8: finished, no split rows: keeps what it has; 9: failed: untouched; 10: already new layout
        new = Results(evaluator_version="kept", splits={"all": SplitResults(metrics=_metrics(77.0), n_scenes=1)}).brief()
        for sid, name, status, run, summary in ((7, "Old", "finished", 2, old), (8, "NoRows", "finished", 1, old),
                                                (9, "Failed", "failed", 1, old), (10, "New", "finished", 1, new)):
            conn.execute(sub_sql, {"id": sid, "name": name, "status": status, "run": run, "sha": f"{sid:064d}",
                                   "summary": json.dumps(summary)})
        for run, ap in ((1, 11.0), (2, 40.0)):
            for split, n in (("all", 3), ("test_seen", 2), ("test_novel", 1)):
                conn.execute(split_sql, {"sid": 7, "run": run, "split": split, "n": n,
                                         "metrics": json.dumps(_metrics(ap + (10.0 if split == "test_seen" else 0))),
                                         "ci": json.dumps({k: [ap - 2, ap + 2] for k in METRIC_NAMES}),
                                         "failures": json.dumps({"success": n})})
        conn.execute(split_sql, {"sid": 10, "run": 1, "split": "all", "n": 1, "metrics": json.dumps(_metrics(1.0)),
                                 "ci": None, "failures": None})
        conn.execute(split_sql, {"sid": 9, "run": 1, "split": "all", "n": 1, "metrics": json.dumps(_metrics(5.0)),
                                 "ci": None, "failures": None})


def test_old_summaries_are_rebuilt_from_split_rows_and_listed_with_ap(empty_database_url: str, tmp_path: Path) -> None:
    db.upgrade(empty_database_url, "0005")
    engine = create_engine(empty_database_url)
    try:
        _insert_pre_0006(engine)
        before = _summaries(engine)
        db.upgrade(empty_database_url, "0006")
        after = _summaries(engine)

        s7 = after[7]
        assert list(s7["splits"]) == ["all", "test_seen", "test_novel"]  # split order, not insertion order
        assert s7["splits"]["all"]["metrics"] == _metrics(40.0)  # the current run (2), not run 1
        assert s7["splits"]["test_seen"]["metrics"] == _metrics(50.0)
        assert s7["splits"]["all"]["ci"]["AP"] == [38.0, 42.0]
        assert s7["splits"]["test_novel"]["n_scenes"] == 1 and s7["splits"]["all"]["failures"] == {"success": 3}
        assert "curve" not in s7["splits"]["all"] and "scenes" not in s7
        assert (s7["benchmark"], s7["camera"], s7["run"], s7["evaluator_version"]) == ("b", "realsense", 2, "0.1.0")
        assert after[8] == before[8] and after[9] == before[9]

        assert after[10] == before[10]  # already in the new layout: left as it is (so a rerun changes nothing)

        db.upgrade(empty_database_url)  # the app below needs the current schema (later revisions too)
        assert _summaries(engine) == after
        settings = make_settings(empty_database_url, tmp_path)
        with session_scope(settings) as s:
            owner = s.get(User, 1)
            assert owner is not None
            token = issue_token(s, owner, settings)
        with TestClient(create_app(settings, include_web=False)) as client:
            r = client.get("/api/v1/submissions", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200, r.text
        listed = {item["id"]: item["summary"] for item in r.json()["items"]}
        assert listed[7]["splits"]["all"]["metrics"]["AP"] == 40.0
        assert listed[7]["splits"]["test_seen"]["metrics"]["AP"] == 50.0
        assert listed[8] is None  # old layout, nothing to rebuild from: still not served
        assert listed[10]["splits"]["all"]["metrics"]["AP"] == 77.0

        db.downgrade(empty_database_url, "0005")
        down = _summaries(engine)
        assert down[7] == {"overall": _metrics(40.0),
                           "per_split": {"test_seen": _metrics(50.0), "test_novel": _metrics(40.0)}}
        assert down[8] == before[8] and down[9] == before[9]
        assert down[10] == {"overall": _metrics(77.0), "per_split": {}}
        db.upgrade(empty_database_url)
        again = _summaries(engine)
        assert again[7] == after[7] and again[8] == after[8] and again[9] == after[9]
        assert again[10]["splits"]["all"]["metrics"] == _metrics(1.0)  # rebuilt from its rows this time
    finally:
        engine.dispose()
        db.dispose_engines()
