"""The hidden-set options an organiser switches on per benchmark (``server/holdout.py``): the
Ladder (Blum & Hardt 2015) and the private part, through the real app, API, CLI and database
(SQLite and PostgreSQL), and migration 0007c both ways with data."""

from __future__ import annotations

import datetime as dt
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, inspect, text

from evaluator.protocol import METRIC_NAMES, PROTOCOL_ID
from evaluator.results import Results, SplitResults
from server.db import session_scope
from server.holdout import ladder
from server.main import create_app
from server.models import Benchmark, BenchmarkOptions, SceneResult, SplitResult, Submission, User
from server.states import record_created, transition
from tests.server.helpers import BENCH, SPLITS, make_settings, seed

T0 = dt.datetime(2026, 12, 1, 12, 0, tzinfo=dt.UTC)
SCENES = [(scene, split) for split, ids in SPLITS.items() for scene in ids]


def test_the_ladder_moves_only_beyond_the_margin_and_rounds_to_it() -> None:
    steps = ladder([(1, 0.30), (2, 0.305), (3, 0.3162), (4, 0.3299), (5, None), (6, 0.5049), (7, 0.10)], 0.01)
    assert steps == {1: (1, 0.3), 2: (1, 0.3), 3: (3, 0.32), 4: (3, 0.32), 5: (3, 0.32), 6: (6, 0.5), 7: (6, 0.5)}
    assert ladder([(1, None), (2, 0.2)], 0.05) == {1: None, 2: (2, 0.2)}
    assert ladder([(1, 0.123456)], 0.001) == {1: (1, 0.123)}


def add(settings: Any, who: str, method: str, scene_ap: dict[int, float], at: dt.datetime,
        public: bool = True) -> int:
    """A finished submission whose scene ``s`` has AP ``scene_ap[s]`` (every metric the same)."""
    with session_scope(settings) as s:
        bench = s.query(Benchmark).filter_by(name=BENCH).one()
        owner = s.query(User).filter_by(name=who).one()
        sub = Submission(owner_id=owner.id, benchmark_id=bench.id, camera="realsense", splits=list(bench.splits),
                         method_name=method, sha256="0" * 64, size_bytes=1, progress_total=4, submitted_at=at,
                         is_public=public)
        s.add(sub)
        s.flush()
        record_created(s, sub)
        for to in ("validating", "queued", "running"):
            transition(s, sub, to)
        buf = io.BytesIO()
        np.save(buf, np.zeros((2, 50, 4)))
        for scene, split in SCENES:
            s.add(SceneResult(submission_id=sub.id, run=1, scene_id=scene, split=split, evaluator_version="0.1.0",
                              res=buf.getvalue(), metrics=dict.fromkeys(METRIC_NAMES, scene_ap[scene]),
                              breakdown={"failures": {"success": 1}}))
        groups = {"all": [sc for sc, _ in SCENES], **SPLITS}
        summary = {}
        for split, ids in groups.items():
            ap = sum(scene_ap[i] for i in ids) / len(ids)
            s.add(SplitResult(submission_id=sub.id, run=1, split=split, evaluator_version="0.1.0",
                              metrics=dict.fromkeys(METRIC_NAMES, ap), ci=None, curve=None, failures={}, n_scenes=len(ids)))
            summary[split] = SplitResults(metrics=dict.fromkeys(METRIC_NAMES, ap), n_scenes=len(ids))
        sub.protocol_id = PROTOCOL_ID
        sub.summary = Results(evaluator_version="0.1.0", camera="realsense", run=1, splits=summary).brief()
        transition(s, sub, "finished")
        return int(sub.id)


@pytest.fixture
def site(database_url: str, tmp_path: Path):  # type: ignore[no-untyped-def]
    settings = make_settings(database_url, tmp_path)
    tokens = seed(settings)
    with TestClient(create_app(settings, include_web=False)) as client:
        yield settings, client, {k: {"Authorization": f"Bearer {v}"} for k, v in tokens.items()}


def _set(client: TestClient, auth: dict[str, str], **options: bool) -> dict[str, Any]:
    r = client.patch(f"/api/v1/admin/benchmarks/{BENCH}/options", headers=auth, json=options)
    assert r.status_code == 200, r.text
    return r.json()


def test_ladder_feedback_and_board(site) -> None:  # type: ignore[no-untyped-def]
    settings, client, auth = site
    for who in ("alice", None):
        assert client.patch(f"/api/v1/admin/benchmarks/{BENCH}/options", headers=auth.get(who or "", {}),
                            json={"ladder": True}).status_code in (401, 403)
    assert _set(client, auth["admin"], ladder=True)["ladder"] is True
    flat = lambda ap: dict.fromkeys([sc for sc, _ in SCENES], ap)  # noqa: E731 -- a named one-line key/helper reads better than a def here
    first = add(settings, "alice", "Probe", flat(0.40), T0)
    small = add(settings, "alice", "probe", flat(0.4049), T0 + dt.timedelta(hours=1))  # same method, +0.0049
    private = add(settings, "alice", "PROBE", flat(0.4071), T0 + dt.timedelta(hours=2), public=False)
    bob = add(settings, "bob", "Other", flat(0.3333), T0)

    def feedback(sid: int) -> dict[str, Any]:
        res = client.get(f"/api/v1/submissions/{sid}", headers=auth["alice"]).json()["results"]
        assert list(res["splits"]) == ["all"] and res["scenes"] is None
        shown = {k: v for k, v in res["splits"]["all"]["metrics"].items() if v is not None}
        return shown

    assert feedback(first) == {"AP": 0.4}
    assert feedback(small) == {"AP": 0.4}  # not beyond the margin: the previous shown score
    assert feedback(private) == {"AP": 0.4}  # private submissions are on the owner's ladder too
    better = add(settings, "alice", "probe", flat(0.4251), T0 + dt.timedelta(hours=3))
    assert feedback(better) == {"AP": 0.43}
    admin = client.get(f"/api/v1/submissions/{small}", headers=auth["admin"]).json()["results"]
    assert admin["splits"]["all"]["metrics"]["AP"] == pytest.approx(0.4049)  # admins see the stored values
    board = client.get(f"/api/v1/leaderboards/{BENCH}").json()
    assert board["rule"].startswith("The Ladder is on")
    rows = board["rows"]
    assert [(r["submission_id"], r["splits"]["all"]["AP"]["value"]) for r in rows] == [(better, 0.43), (bob, 0.33)]
    assert rows[0]["splits"]["all"]["AP_0.8"]["value"] is None and rows[0]["splits"]["test_seen"]["AP"]["value"] is None
    listed = client.get("/api/v1/submissions", headers=auth["alice"]).json()["items"]
    assert {i["id"]: i["summary"]["splits"]["all"]["metrics"]["AP"] for i in listed}[small] == 0.4
    audit = client.get("/api/v1/admin/audit", headers=auth["admin"], params={"action": "benchmark.options"}).json()
    assert audit["items"][0]["details"] == {"changes": {"ladder": [False, True]}}


def test_private_part_feedback_private_ranking_and_reveal(site) -> None:  # type: ignore[no-untyped-def]
    settings, client, auth = site
    out = _set(client, auth["admin"], private_split=True)
    assert out["private_split"] is True and out["private_scene_counts"] == {"test_seen": 1, "test_similar": 0,
                                                                             "test_novel": 0}
    with session_scope(settings) as s:
        secret = s.query(BenchmarkOptions).one().split_secret
    assert secret and len(secret) == 64
    from server.holdout import private_scenes

    with session_scope(settings) as s:
        bench = s.query(Benchmark).filter_by(name=BENCH).one()
        private = private_scenes(bench, s.query(BenchmarkOptions).one(), settings.private_fraction)
    assert len(private) == 1 and private <= {100, 101}
    hidden = next(iter(private))
    public = [sc for sc, _ in SCENES if sc != hidden]
    a = add(settings, "alice", "A", {100: 0.9 if hidden == 100 else 0.1, 101: 0.9 if hidden == 101 else 0.1,
                                     130: 0.2, 160: 0.3}, T0)
    b = add(settings, "bob", "B", {100: 0.5, 101: 0.5, 130: 0.25, 160: 0.35}, T0)
    res = client.get(f"/api/v1/submissions/{a}", headers=auth["alice"]).json()["results"]
    assert [s["scene_id"] for s in res["scenes"]] == public  # the private scene never shows
    assert res["splits"]["all"]["metrics"]["AP"] == pytest.approx(0.2) and res["splits"]["all"]["n_scenes"] == 3
    assert res["splits"]["test_seen"]["metrics"]["AP"] == pytest.approx(0.1)
    board = client.get(f"/api/v1/leaderboards/{BENCH}").json()["rows"]
    assert [(r["submission_id"], r["splits"]["all"]["AP"]["value"]) for r in board] == [(b, pytest.approx(0.3667, abs=1e-3)),
                                                                                        (a, pytest.approx(0.2))]
    assert client.get(f"/api/v1/leaderboards/{BENCH}/private").status_code == 403
    assert client.get(f"/api/v1/leaderboards/{BENCH}/private", headers=auth["alice"]).status_code == 403
    assert client.get(f"/api/v1/admin/benchmarks/{BENCH}/private-leaderboard", headers=auth["alice"]).status_code == 403
    final = client.get(f"/api/v1/admin/benchmarks/{BENCH}/private-leaderboard", headers=auth["admin"]).json()
    assert [(r["submission_id"], r["splits"]["all"]["AP"]["value"]) for r in final["rows"]] == [(a, 0.9), (b, 0.5)]
    assert final["revealed"] is False
    for body in (json.dumps(res), json.dumps(board), json.dumps(final), json.dumps(out)):
        assert secret not in body
    assert client.post(f"/api/v1/admin/benchmarks/{BENCH}/reveal-private", headers=auth["alice"]).status_code == 403
    assert client.post(f"/api/v1/admin/benchmarks/{BENCH}/reveal-private", headers=auth["admin"]).status_code == 200
    revealed = client.get(f"/api/v1/leaderboards/{BENCH}/private").json()
    assert revealed["revealed"] is True and [r["submission_id"] for r in revealed["rows"]] == [a, b]
    audit = client.get("/api/v1/admin/audit", headers=auth["admin"], params={"action": "benchmark."}).json()["items"]
    assert [e["action"] for e in audit][:2] == ["benchmark.reveal_private", "benchmark.options"]
    # a private part and level "full" exclude each other
    r = client.patch(f"/api/v1/admin/benchmarks/{BENCH}", headers=auth["admin"], json={"detail_level": "full"})
    assert r.status_code == 422 and "private part" in r.json()["detail"]


def test_cli_sets_and_shows_the_options(database_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from server.settings import get_settings
    from suctionboard.cli import main

    settings = make_settings(database_url, tmp_path)
    seed(settings)
    monkeypatch.setenv("SUCTIONBOARD_DATABASE_URL", database_url)
    monkeypatch.setenv("SUCTIONBOARD_DATA_DIR", str(tmp_path / "var"))
    get_settings.cache_clear()
    try:
        assert main(["admin", "benchmark-options", BENCH]) == 0
        assert "ladder off" in capsys.readouterr().out
        assert main(["admin", "benchmark-options", BENCH, "--reveal-private"]) == 1
        assert "no private part" in capsys.readouterr().err
        assert main(["admin", "benchmark-options", BENCH, "--ladder", "on", "--private-split", "on"]) == 0
        out = capsys.readouterr().out
        assert "ladder on (margin 0.01)" in out and "private part on (1 of 4 test scenes)" in out
        assert main(["admin", "benchmark-options", BENCH, "--reveal-private"]) == 0
        assert "revealed" in capsys.readouterr().out
        with session_scope(settings) as s:
            row = s.query(BenchmarkOptions).one()
            assert row.ladder and row.private_split and row.private_revealed_at is not None
    finally:
        get_settings.cache_clear()


def test_migration_0007c_both_ways_with_data(empty_database_url: str) -> None:
    from server import db

    db.upgrade(empty_database_url, "0006")
    engine = create_engine(empty_database_url)
    try:
        with engine.begin() as conn:
            conn.execute(text("INSERT INTO benchmarks (id, name, root, manifest, cameras, splits, views_per_scene, "
                              "detail_level, created_at) VALUES (1, 'b', '/x', '{}', '[\"realsense\"]', '{}', 1, "
                              "'per_scene', CURRENT_TIMESTAMP)"))
        assert "benchmark_options" not in inspect(engine).get_table_names()
        db.upgrade(empty_database_url)
        with engine.begin() as conn:  # a benchmark made before has no row: every option off
            assert conn.execute(text("SELECT count(*) FROM benchmark_options")).scalar_one() == 0
            conn.execute(text("INSERT INTO benchmark_options (benchmark_id, updated_at) VALUES (1, CURRENT_TIMESTAMP)"))
            assert tuple(conn.execute(text("SELECT ladder, private_split, split_secret FROM benchmark_options")).one()) \
                == (False, False, None)
        db.downgrade(empty_database_url, "0006")
        assert "benchmark_options" not in inspect(engine).get_table_names()
        with engine.connect() as conn:
            assert conn.execute(text("SELECT name FROM benchmarks WHERE id = 1")).scalar_one() == "b"
    finally:
        engine.dispose()
        db.dispose_engines()
