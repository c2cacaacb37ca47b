"""What a submission's results reveal of the hidden test scenes, level by level (the table of
``server.disclosure``), through EVERY read route of the real app (enumerated from its route
table: a new route is fetched too, or this test fails for want of its path parameters).

The probe's stored results carry markers: every stored float has the digits ``123456`` past the
third decimal (so any value shown at full precision is found), the outcome counts are 7771/7772
and the curve is 0.6123456 throughout."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from evaluator.protocol import METRIC_NAMES, PAPER_METRICS, PROTOCOL_ID
from server.db import session_scope
from server.main import create_app
from server.models import Benchmark, SceneResult, SplitResult, Submission, User
from server.states import record_created, transition
from tests.server.helpers import BENCH, SPLITS, make_settings, seed

METRIC = 0.4123456
SCENE_METRIC = 0.2123456
CI = [0.3123456, 0.5123456]
CURVE = 0.6123456
#: a stored value at full precision (0.[2-6]123456…) or an outcome count, as a number of its own (never
#: the digits of a timestamp's microseconds or of a token)
LEAKS = re.compile(r"(?<![\w.])0\.[2-6]123456|(?<![\w.])777[12](?![\w.])")


def finish_probe(settings: Any, sid: int) -> None:
    """Store the probe's results as the worker would (every value carries the markers)."""
    with session_scope(settings) as s:
        sub = s.get(Submission, sid)
        for to in ("validating", "queued", "running"):
            transition(s, sub, to)
        buf = io.BytesIO()
        np.save(buf, np.full((2, 50, 4), SCENE_METRIC))
        for split, scenes in SPLITS.items():
            for scene in scenes:
                s.add(SceneResult(submission_id=sid, run=sub.run, scene_id=scene, split=split, evaluator_version="0.1.0",
                                  res=buf.getvalue(), metrics=dict.fromkeys(METRIC_NAMES, SCENE_METRIC),
                                  breakdown={"failures": {"collided": 7772}}))
        for split, n in (("all", 4), *((k, len(v)) for k, v in SPLITS.items())):
            s.add(SplitResult(submission_id=sid, run=sub.run, split=split, evaluator_version="0.1.0",
                              metrics=dict.fromkeys(METRIC_NAMES, METRIC), ci={k: CI for k in METRIC_NAMES},
                              curve=[[CURVE] * 4] * 50, failures={"success": 7771}, n_scenes=n))
        sub.evaluator_version, sub.protocol_id = "0.1.0", PROTOCOL_ID
        from evaluator.results import Results, SplitResults

        sub.summary = Results(evaluator_version="0.1.0", camera=sub.camera, run=sub.run, splits={
            k: SplitResults(metrics=dict.fromkeys(METRIC_NAMES, METRIC), ci={m: CI for m in METRIC_NAMES},
                            failures={"success": 7771}, n_scenes=4) for k in ("all", *SPLITS)}).brief()
        transition(s, sub, "finished")


def probe_site(database_url: str, tmp_path: Path, level: str, include_web: bool = False, **overrides: Any):  # type: ignore[no-untyped-def]
    settings = make_settings(database_url, tmp_path, **overrides)
    tokens = seed(settings, detail_level=level)
    with session_scope(settings) as s:
        bench = s.query(Benchmark).filter_by(name=BENCH).one()
        alice = s.query(User).filter_by(name="alice").one()
        sub = Submission(owner_id=alice.id, benchmark_id=bench.id, camera="realsense", splits=list(bench.splits),
                         method_name="probe", sha256="0" * 64, size_bytes=1, progress_total=4, archive_path=None)
        s.add(sub)
        s.flush()
        record_created(s, sub)
        sid = sub.id
    finish_probe(settings, sid)
    return settings, tokens, sid, create_app(settings, include_web=include_web)


def _auth(tokens: dict[str, str], who: str | None) -> dict[str, str]:
    return {} if who is None else {"Authorization": f"Bearer {tokens[who]}"}


@pytest.mark.parametrize("level", ["none", "per_scene", "full"])
def test_a_probe_submission_at_every_detail_level(database_url: str, tmp_path: Path, level: str) -> None:
    settings, tokens, sid, app = probe_site(database_url, tmp_path, level)
    with TestClient(app) as client:
        for who in (None, "alice", "bob"):  # the owner (alice) is the one who probes: no more than anybody
            r = client.get(f"/api/v1/submissions/{sid}", headers=_auth(tokens, who))
            assert r.status_code == 200, r.text
            res = r.json()["results"]
            for name, split in res["splits"].items():
                shown = {k for k, v in split["metrics"].items() if v is not None}
                assert shown == (set(PAPER_METRICS) if level == "none" else set(METRIC_NAMES)), (level, name)
                if level != "full":
                    assert split["ci"] is None  # 4 scenes or fewer: below ci_min_scenes
                assert (split["curve"] is not None) == (level == "full")
                assert (split["failures"] != {}) == (level == "full")
                if level != "full":
                    assert split["metrics"]["AP"] == round(METRIC, 3)
            if level == "none":
                assert res["scenes"] is None
            else:
                assert [s["scene_id"] for s in res["scenes"]] == [100, 101, 130, 160]
                for scene in res["scenes"]:
                    assert (scene["failures"] is not None) == (level == "full")
                    assert scene["metrics"]["AP"] == (SCENE_METRIC if level == "full" else round(SCENE_METRIC, 3))
            found = set(LEAKS.findall(r.text))
            assert bool(found) == (level == "full"), found
        mine = client.get("/api/v1/submissions", headers=_auth(tokens, "alice")).json()["items"]
        summary = json.dumps(mine[0]["summary"])
        assert bool(LEAKS.findall(summary)) == (level == "full")
        admin = client.get(f"/api/v1/submissions/{sid}", headers=_auth(tokens, "admin")).text
        assert {"0.4123456", "0.2123456", "0.6123456", "7771", "7772"} <= set(LEAKS.findall(admin))  # all stored
        board = client.get(f"/api/v1/leaderboards/{BENCH}").json()["rows"][0]["splits"]["all"]["AP"]
        assert board == ({"value": METRIC, "ci": CI} if level == "full" else {"value": round(METRIC, 3), "ci": None})


def test_intervals_are_rounded_and_withheld_below_the_scene_minimum(database_url: str, tmp_path: Path) -> None:
    settings, tokens, sid, app = probe_site(database_url, tmp_path, "none", ci_min_scenes=2)
    with TestClient(app) as client:
        splits = client.get(f"/api/v1/submissions/{sid}").json()["results"]["splits"]
        assert splits["all"]["ci"]["AP"] == [0.31, 0.51] and splits["test_seen"]["ci"]["AP"] == [0.31, 0.51]
        assert splits["test_similar"]["ci"] is None and splits["test_novel"]["ci"] is None  # one scene each
        assert splits["all"]["ci"]["AP_0.2"] == [None, None]  # not a paper metric: not shown at "none"
        row = client.get(f"/api/v1/leaderboards/{BENCH}").json()["rows"][0]["splits"]
        assert row["all"]["AP"]["ci"] == [0.31, 0.51] and row["test_novel"]["AP"]["ci"] is None
        csv = client.get(f"/api/v1/leaderboards/{BENCH}", params={"format": "csv"}).text
        assert not LEAKS.findall(csv) and "0.31" in csv


#: a value for every path parameter of the app's GET routes (a route with another one fails the test)
def _path_values(sid: int, ids: dict[str, int]) -> dict[str, str]:
    return {"submission_id": str(sid), "benchmark": BENCH, "name": BENCH, "scene_id": "100", "camera": "realsense",
            "view": "0", "user_id": str(ids["alice"]), "path": "css/site.css"}


#: extra query strings of a route (its exports)
EXTRA_QUERIES: dict[str, list[dict[str, str]]] = {
    "/api/v1/leaderboards/{benchmark}": [{"format": "csv"}, {"split": "test_seen"}],
    "/web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}": [{"submission": "1"}],
    "/api/v1/submissions": [{"all": "true"}],
}


def _routes(routes: list[Any], prefix: str = "") -> list[tuple[str, set[str]]]:
    """(path, methods) of every endpoint of a route table, included routers flattened; the static
    files mount is left out (its files are fetched by the page tests)."""
    from starlette.routing import Mount, Route

    out: list[tuple[str, set[str]]] = []
    for route in routes:
        included = getattr(route, "original_router", None)  # FastAPI's include_router wrapper
        if included is not None:
            out += _routes(included.routes, prefix + route.include_context.prefix)
        elif isinstance(route, Mount):
            assert route.path == "/static", f"a mounted app this test does not know: {route.path}"
        else:
            assert isinstance(route, Route), f"a route this test cannot read: {route!r}"
            out.append((prefix + route.path, set(route.methods or ())))
    return out


@pytest.mark.parametrize("level", ["none", "per_scene", "per_scene+options"])
def test_every_read_route_page_and_export_hides_the_hidden_scenes(database_url: str, tmp_path: Path, level: str) -> None:
    settings, tokens, sid, app = probe_site(database_url, tmp_path, level.split("+")[0], include_web=True)
    secret = "no secret"
    with session_scope(settings) as s:
        ids = {u.name: u.id for u in s.query(User)}
        if level.endswith("+options"):  # the Ladder and the private part on: their secret never leaves
            from server.holdout import set_options

            row, _ = set_options(s, s.query(Benchmark).filter_by(name=BENCH).one(), ladder=True, private_split=True)
            secret = str(row.split_secret)
    values = _path_values(sid, ids)
    fetched, uncovered = [], []
    with TestClient(app) as client:
        for path, methods in _routes(app.routes):
            if "GET" not in methods:
                continue
            params = re.findall(r"{(\w+)(?::\w+)?}", path)
            if any(p not in values for p in params):
                uncovered.append(path)
                continue
            url = re.sub(r"{(\w+)(?::\w+)?}", lambda m: values[m.group(1)], path)
            for query in [{}, *EXTRA_QUERIES.get(path, [])]:
                for who in (None, "alice", "bob"):
                    r = client.get(url, params=query, headers=_auth(tokens, who))
                    assert r.status_code < 500, (url, query, who, r.text[:200])
                    body = r.text
                    leaked = LEAKS.findall(body) + ([secret] if secret in body else [])
                    assert not leaked, (url, query, who, leaked, body[:300])
                    fetched.append((path, r.status_code))
    assert uncovered == [], f"GET routes this test cannot fill in (add their parameters): {uncovered}"
    paths = {p for p, _ in fetched}
    assert {"/api/v1/submissions/{submission_id}", "/api/v1/leaderboards/{benchmark}", "/api/v1/submissions",
            "/submissions/{submission_id}", "/web/api/view3d/{benchmark}/{scene_id}/{camera}/{view}"} <= paths
    assert ("/api/v1/submissions/{submission_id}", 200) in fetched
