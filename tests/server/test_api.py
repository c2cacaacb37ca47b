"""Happy paths of every endpoint, results visibility, leaderboards (JSON/CSV, best per method, cache)."""

from __future__ import annotations

import csv
import io

from server.models import SplitResult, Submission
from tests.fixtures.results_schema import assert_valid_results
from tests.server.helpers import BENCH, Env, fake_finish, zip_archive


def _submit(env: Env, who: str = "alice", seed: int = 0, **fields) -> int:  # type: ignore[no-untyped-def]
    r = env.upload(zip_archive(seed=seed), who=who, **fields)
    assert r.status_code == 202, r.text
    return int(r.json()["id"])


def test_health_me_and_benchmarks(env: Env) -> None:
    h = env.client.get("/api/v1/health").json()
    assert h["status"] == "ok" and h["database"] == "ok" and h["protocol_id"] == "suctionnet-v1"
    assert env.client.get("/api/v1/me", headers=env.auth("alice")).json() == {"id": 2, "name": "alice", "is_admin": False}
    benches = env.client.get("/api/v1/benchmarks").json()
    assert [b["name"] for b in benches] == [BENCH]
    b = env.client.get(f"/api/v1/benchmarks/{BENCH}").json()
    assert b["scene_counts"] == {"test_seen": 2, "test_similar": 1, "test_novel": 1}
    assert b["cameras"] == ["realsense", "kinect"] and b["gt_sha256"] == "ab" * 32 and "root" not in b
    r = env.client.get("/api/v1/benchmarks/nope")
    assert r.status_code == 404 and r.json() == {"detail": "benchmark 'nope' not found"}
    assert "/api/v1/submissions" in env.client.get("/openapi.json").json()["paths"]
    assert env.client.get("/docs").status_code == 200


def test_submission_lifecycle_detail_and_results(env: Env) -> None:
    sid = _submit(env, description="desc", code_url="https://github.com/x/y")
    d = env.client.get(f"/api/v1/submissions/{sid}", headers=env.auth("alice")).json()
    assert d["status"] == "uploaded" and d["progress"] == {"done": 0, "total": 4} and d["results"] is None
    assert d["owner"] == "alice" and d["code_url"] == "https://github.com/x/y" and d["run"] == 1
    fake_finish(env.settings, sid, ap=33.0)
    # the owner sees what the detail level shows everybody (tests/server/test_hidden_results.py); an admin all of it
    owner = env.client.get(f"/api/v1/submissions/{sid}", headers=env.auth("alice")).json()["results"]
    assert owner["splits"]["all"]["curve"] is None and owner["scenes"][0]["failures"] is None
    d = env.client.get(f"/api/v1/submissions/{sid}", headers=env.auth("admin")).json()
    assert d["status"] == "finished" and d["progress"] == {"done": 4, "total": 4}
    assert [e["to_status"] for e in d["events"]] == ["uploaded", "validating", "queued", "running", "finished"]
    assert d["started_at"] and d["finished_at"] and d["evaluator_version"] == "0.1.0"
    res = d["results"]
    assert_valid_results(res)  # the same schema as the CLI's summary.json
    assert list(res["splits"]) == ["all", "test_seen", "test_similar", "test_novel"]
    assert res["camera"] == "realsense" and res["run"] == 1 and res["evaluator_version"] == "0.1.0"
    assert res["splits"]["all"]["ci"]["AP"] == [32.0, 34.0] and len(res["splits"]["all"]["curve"]) == 50
    assert [s["scene_id"] for s in res["scenes"]] == [100, 101, 130, 160]
    assert res["scenes"][0]["failures"]["seal_failed"] == 2
    # per-suction outcomes never appear
    assert "views" not in str(res) and "rows" not in res["scenes"][0]


def test_list_patch_cancel_rerun(env: Env) -> None:
    a1 = _submit(env, seed=1)
    a2 = _submit(env, seed=2, camera="kinect")
    b1 = _submit(env, who="bob", seed=3)
    mine = env.client.get("/api/v1/submissions", headers=env.auth("alice")).json()
    assert [i["id"] for i in mine["items"]] == [a2, a1] and mine["total"] == 2
    assert [i["id"] for i in env.client.get("/api/v1/submissions?camera=kinect", headers=env.auth("alice")).json()["items"]] == [a2]
    every = env.client.get("/api/v1/submissions?all=true", headers=env.auth("admin")).json()
    assert {i["id"] for i in every["items"]} == {a1, a2, b1}
    assert [i["id"] for i in env.client.get("/api/v1/submissions?owner=bob", headers=env.auth("admin")).json()["items"]] == [b1]
    assert env.client.get("/api/v1/submissions?all=true", headers=env.auth("bob")).json()["total"] == 1  # not admin
    page = env.client.get("/api/v1/submissions?all=true&limit=1&offset=1&status=uploaded", headers=env.auth("admin")).json()
    assert page["total"] == 3 and len(page["items"]) == 1

    r = env.client.patch(f"/api/v1/submissions/{a1}", headers=env.auth("alice"),
                         json={"method_name": "Renamed", "is_public": False, "paper_url": ""})
    assert r.status_code == 200 and r.json()["method_name"] == "Renamed" and r.json()["is_public"] is False
    assert r.json()["paper_url"] is None
    r = env.client.patch(f"/api/v1/submissions/{a1}", headers=env.auth("alice"), json={"is_baseline": True})
    assert r.status_code == 403 and "only admins can change is_baseline" in r.json()["detail"]
    r = env.client.patch(f"/api/v1/submissions/{a1}", headers=env.auth("admin"), json={"is_baseline": True, "hidden": True})
    assert r.status_code == 200 and r.json()["is_baseline"] and r.json()["hidden"]
    r = env.client.patch(f"/api/v1/submissions/{a1}", headers=env.auth("alice"), json={"method_name": ""})
    assert r.status_code == 422 and "method_name" in r.json()["detail"]
    r = env.client.patch(f"/api/v1/submissions/{a1}", headers=env.auth("alice"), json={"bogus": 1})
    assert r.status_code == 422 and "bogus" in r.json()["detail"]

    r = env.client.post(f"/api/v1/submissions/{a2}/cancel", headers=env.auth("alice"))
    assert r.status_code == 200 and r.json()["status"] == "cancelled" and r.json()["status_reason"] == "cancelled by alice"
    r = env.client.post(f"/api/v1/submissions/{a2}/cancel", headers=env.auth("alice"))
    assert r.status_code == 409 and "already cancelled" in r.json()["detail"]

    env.enqueued.clear()
    r = env.client.post(f"/api/v1/submissions/{b1}/rerun", headers=env.auth("admin"))
    assert r.status_code == 409  # still in flight
    fake_finish(env.settings, b1, ap=20.0)
    r = env.client.post(f"/api/v1/submissions/{b1}/rerun", headers=env.auth("admin"))
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["run"] == 2 and d["status"] == "uploaded" and d["results"] is None and env.enqueued == [(b1, 2)]
    with env.session() as s:  # run 1's results are kept as history
        assert s.query(SplitResult).filter_by(submission_id=b1, run=1).count() == 4


def test_bulk_rerun_of_a_benchmark(env: Env) -> None:
    ids = [_submit(env, who=w, seed=i) for i, w in enumerate(["alice", "bob", "alice"])]
    fake_finish(env.settings, ids[0], 10.0)
    fake_finish(env.settings, ids[1], 20.0)
    env.enqueued.clear()
    r = env.client.post(f"/api/v1/benchmarks/{BENCH}/rerun", headers=env.auth("admin"))
    assert r.status_code == 200 and r.json() == {"benchmark": BENCH, "count": 2, "submission_ids": ids[:2]}
    assert env.enqueued == [(ids[0], 2), (ids[1], 2)]
    with env.session() as s:
        assert s.get(Submission, ids[2]).run == 1  # in flight: untouched


def _board(env: Env, **params) -> dict:  # type: ignore[no-untyped-def,type-arg]
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}", params=params)
    assert r.status_code == 200, r.text
    return r.json()


def test_leaderboard_best_per_method_sorting_csv_and_visibility(env: Env) -> None:
    env.settings.ci_min_scenes = 1  # show the (few-scene) intervals
    a_low = _submit(env, seed=1, method_name="MethodA")
    a_high = _submit(env, seed=2, method_name="methoda")  # same method (case-insensitive)
    b = _submit(env, who="bob", seed=3, method_name="Bob Net", paper_url="https://arxiv.org/abs/1")
    priv = _submit(env, who="bob", seed=4, method_name="Secret", is_public="false")
    for sid, ap in ((a_low, 30.0), (a_high, 45.0), (b, 40.0), (priv, 99.0)):
        fake_finish(env.settings, sid, ap)
    board = _board(env)
    rows = board["rows"]
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, a_high), (2, b)]
    assert rows[0]["splits"]["all"]["AP"] == {"value": 45.0, "ci": [44.0, 46.0]}
    assert set(rows[0]["splits"]) == {"all", "test_seen", "test_similar", "test_novel"}
    assert set(rows[0]["splits"]["test_seen"]) == {"AP", "AP_0.8", "AP_0.4", "AP_top1", "AP_top1_0.8", "AP_top1_0.4"}
    assert rows[1]["paper_url"] == "https://arxiv.org/abs/1" and rows[1]["owner"] == "bob"
    assert [r["submission_id"] for r in _board(env, order="asc")["rows"]] == [b, a_high]
    assert [r["submission_id"] for r in _board(env, sort="method_name", order="asc")["rows"]] == [b, a_high]
    assert _board(env, camera="kinect")["rows"] == []
    # baseline flag and hiding (cache invalidated by the change)
    env.client.patch(f"/api/v1/submissions/{b}", headers=env.auth("admin"), json={"is_baseline": True})
    assert _board(env)["rows"][1]["is_baseline"] is True
    env.client.patch(f"/api/v1/submissions/{a_high}", headers=env.auth("admin"), json={"hidden": True})
    assert [r["submission_id"] for r in _board(env)["rows"]] == [b, a_low]
    # CSV
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}", params={"format": "csv"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    table = list(csv.DictReader(io.StringIO(r.text)))
    assert [int(t["submission_id"]) for t in table] == [b, a_low]
    assert float(table[0]["all/AP"]) == 40.0 and float(table[0]["all/AP_ci_lo"]) == 39.0 and table[0]["is_baseline"] == "1"
    assert float(table[1]["test_novel/AP_top1_0.4"]) == 30.0 - 7 * 0.5  # METRIC_NAMES index 7


def test_leaderboard_cache_invalidation_etag_and_errors(env: Env) -> None:
    assert _board(env)["rows"] == []
    sid = _submit(env)
    fake_finish(env.settings, sid, 12.0)  # written "by the worker" (another session): stamp changes
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}")
    assert [x["submission_id"] for x in r.json()["rows"]] == [sid]
    etag = r.headers["etag"]
    r2 = env.client.get(f"/api/v1/leaderboards/{BENCH}", headers={"If-None-Match": etag})
    assert r2.status_code == 304
    cache = env.client.app.state.leaderboard_cache  # type: ignore[attr-defined]
    revalidated, misses = cache.revalidated, cache.misses
    _board(env)
    assert (cache.revalidated, cache.misses) == (revalidated + 1, misses)  # unchanged stamp: not rebuilt
    for params, fragment in (({"sort": "bogus"}, "sort must be one of"), ({"split": "train"}, "split must be one of"),
                             ({"camera": "webcam"}, "camera 'webcam'"), ({"format": "xml"}, "format")):
        r = env.client.get(f"/api/v1/leaderboards/{BENCH}", params=params)
        assert r.status_code == 422 and fragment in r.json()["detail"]
    assert env.client.get("/api/v1/leaderboards/nope").status_code == 404


def test_leaderboard_ttl_serves_without_db_and_api_changes_clear_it(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from server.main import create_app
    from tests.server.helpers import make_settings, seed

    settings = make_settings(database_url, tmp_path, leaderboard_cache_seconds=3600)
    app = create_app(settings, include_web=False)
    env = Env(settings, TestClient(app), seed(settings))
    app.state.enqueuer = lambda sid, run: None
    sid = _submit(env)
    assert _board(env)["rows"] == []
    fake_finish(settings, sid, 12.0)  # another process writes: stale until the TTL expires...
    assert _board(env)["rows"] == []
    cache = app.state.leaderboard_cache
    assert cache.hits >= 1
    cache.ttl_seconds = 0.0  # ...then the stamp check notices the change
    assert [r["submission_id"] for r in _board(env)["rows"]] == [sid]
    cache.ttl_seconds = 3600
    assert _board(env)["rows"][0]["method_name"] == "Method A"
    r = env.client.patch(f"/api/v1/submissions/{sid}", headers=env.auth("alice"), json={"method_name": "B"})
    assert r.status_code == 200
    assert _board(env)["rows"][0]["method_name"] == "B"  # change through the API: visible at once
    gz = env.client.get(f"/api/v1/leaderboards/{BENCH}", headers={"Accept-Encoding": "gzip"})
    assert gz.json()["rows"][0]["method_name"] == "B"


def test_non_finite_metrics_are_served_as_null(env: Env, database_url: str) -> None:
    import pytest

    if not database_url.startswith("sqlite"):
        pytest.skip("PostgreSQL JSON cannot store NaN at all")
    env.settings.ci_min_scenes = 1  # show the (one-scene) intervals
    sid = _submit(env)
    fake_finish(env.settings, sid, 20.0)
    with env.session() as s:
        row = s.query(SplitResult).filter_by(submission_id=sid, split="test_novel").one()
        row.metrics = {**row.metrics, "AP": float("nan")}
        row.ci = {**row.ci, "AP": [float("-inf"), float("nan")]}
        s.get(Submission, sid).description = "touched"  # bump updated_at: results changed
    cell = _board(env)["rows"][0]["splits"]["test_novel"]["AP"]
    assert cell == {"value": None, "ci": [None, None]}
    d = env.client.get(f"/api/v1/submissions/{sid}", headers=env.auth("alice"))
    assert d.status_code == 200 and d.json()["results"]["splits"]["test_novel"]["metrics"]["AP"] is None


def test_leaderboard_cache_evicts_the_least_recently_used_board(env: Env) -> None:
    """A full cache drops only its least recently used body (cachetools LRU), not everything."""
    from server.leaderboard import LeaderboardCache

    cache = LeaderboardCache(ttl_seconds=3600, max_entries=2)
    env.client.app.state.leaderboard_cache = cache  # type: ignore[attr-defined]
    # an explicit camera: no default-camera alias (a TTL'd spelling of its own) is involved
    boards = [{"sort": s, "camera": "realsense"} for s in ("AP", "AP_0.2", "AP_0.4")]
    for params in boards[:2]:
        assert env.client.get(f"/api/v1/leaderboards/{BENCH}", params=params).status_code == 200
    assert cache.misses == 2
    env.client.get(f"/api/v1/leaderboards/{BENCH}", params=boards[0])  # AP is now the most recent
    assert (cache.hits, cache.misses) == (1, 2)
    env.client.get(f"/api/v1/leaderboards/{BENCH}", params=boards[2])  # full: AP_0.2 goes
    assert cache.misses == 3
    env.client.get(f"/api/v1/leaderboards/{BENCH}", params=boards[0])
    assert (cache.hits, cache.misses) == (2, 3)  # kept
    env.client.get(f"/api/v1/leaderboards/{BENCH}", params=boards[1])
    assert cache.misses == 4  # evicted, rebuilt
