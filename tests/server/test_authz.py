"""Authorisation matrix: anonymous / owner / other user / admin x every endpoint x public/private/hidden."""

from __future__ import annotations

import datetime as dt

import pytest

from server.models import ApiToken, Benchmark, Submission
from server.security import hash_token
from server.states import record_created
from tests.server.helpers import BENCH, Env, fake_finish, zip_archive

WHO = ("anonymous", "owner", "other", "admin")
VISIBILITY = ("public", "private", "hidden")


def _make_submission(env: Env, visibility: str, finished: bool = True) -> int:
    """Insert a submission of alice directly (no upload) with the given visibility."""
    with env.session() as s:
        bench = s.query(Benchmark).filter_by(name=BENCH).one()
        archive = env.settings.archives_dir / f"direct-{visibility}-{s.query(Submission).count()}.zip"
        archive.parent.mkdir(parents=True, exist_ok=True)
        archive.write_bytes(b"PK\x05\x06" + bytes(18))
        sub = Submission(owner_id=2, benchmark_id=bench.id, camera="realsense", splits=list(bench.splits),
                         method_name=f"m-{visibility}", sha256="0" * 64, size_bytes=1, progress_total=4,
                         is_public=visibility != "private", hidden=visibility == "hidden",
                         archive_path=str(archive), validation_report={"ok": True, "errors": []})
        s.add(sub)
        s.flush()
        record_created(s, sub)
        sid = sub.id
    if finished:
        fake_finish(env.settings, sid, 50.0)
    return sid


def _who(env: Env, who: str) -> dict[str, str]:
    return env.auth({"anonymous": None, "owner": "alice", "other": "bob", "admin": "admin"}[who])


# endpoint -> (method, path template, json body, expected status per (who, visibility))
def _expect_view(who: str, vis: str) -> int:
    return 200 if vis == "public" or who in ("owner", "admin") else 404


def _expect_edit(who: str, vis: str) -> int:
    if who == "anonymous":
        return 401
    if who in ("owner", "admin"):
        return 200
    return 403 if vis == "public" else 404


def _expect_admin(who: str, vis: str) -> int:
    return {"anonymous": 401, "owner": 403, "other": 403, "admin": 200}[who]


SUBMISSION_ENDPOINTS = {
    "get": ("GET", "/api/v1/submissions/{id}", None, False, _expect_view),
    "patch": ("PATCH", "/api/v1/submissions/{id}", {"description": "x"}, False, _expect_edit),
    "cancel": ("POST", "/api/v1/submissions/{id}/cancel", None, True, _expect_edit),  # needs an unfinished one
    "rerun": ("POST", "/api/v1/submissions/{id}/rerun", None, False, _expect_admin),
}


def test_submission_endpoint_matrix(env: Env) -> None:
    mismatches = []
    for name, (method, path, body, unfinished, expect) in SUBMISSION_ENDPOINTS.items():
        for vis in VISIBILITY:
            for who in WHO:
                sid = _make_submission(env, vis, finished=not unfinished)
                r = env.client.request(method, path.format(id=sid), headers=_who(env, who), json=body)
                want = expect(who, vis)
                if r.status_code != want:
                    mismatches.append(f"{name} {vis} as {who}: {r.status_code} != {want} ({r.text[:120]})")
                assert "detail" in r.json() if r.status_code >= 400 else True
    assert mismatches == []


def test_collection_and_global_endpoint_matrix(env: Env) -> None:
    expected = {
        ("GET", "/api/v1/health"): {"anonymous": 200, "owner": 200, "other": 200, "admin": 200},
        ("GET", "/api/v1/me"): {"anonymous": 401, "owner": 200, "other": 200, "admin": 200},
        ("GET", "/api/v1/benchmarks"): {"anonymous": 200, "owner": 200, "other": 200, "admin": 200},
        ("GET", f"/api/v1/benchmarks/{BENCH}"): {"anonymous": 200, "owner": 200, "other": 200, "admin": 200},
        ("POST", f"/api/v1/benchmarks/{BENCH}/rerun"): {"anonymous": 401, "owner": 403, "other": 403, "admin": 200},
        ("GET", "/api/v1/submissions"): {"anonymous": 401, "owner": 200, "other": 200, "admin": 200},
        ("GET", f"/api/v1/leaderboards/{BENCH}"): {"anonymous": 200, "owner": 200, "other": 200, "admin": 200},
    }
    mismatches = []
    for (method, path), per_who in expected.items():
        for who, want in per_who.items():
            r = env.client.request(method, path, headers=_who(env, who))
            if r.status_code != want:
                mismatches.append(f"{method} {path} as {who}: {r.status_code} != {want}")
    assert mismatches == []
    for who, want in (("anonymous", 401), ("owner", 202), ("other", 202), ("admin", 202)):
        r = env.upload(zip_archive(seed=len(who)), who={"anonymous": None, "owner": "alice", "other": "bob",
                                                          "admin": "admin"}[who])  # type: ignore[arg-type]
        assert r.status_code == want, (who, r.text)


def test_lists_and_leaderboard_show_only_what_each_may_see(env: Env) -> None:
    ids = {vis: _make_submission(env, vis) for vis in VISIBILITY}
    listed = {w: {i["id"] for i in env.client.get("/api/v1/submissions", headers=_who(env, w)).json()["items"]}
              for w in ("owner", "other")}
    assert listed == {"owner": set(ids.values()), "other": set()}
    everyone = env.client.get("/api/v1/submissions?all=true", headers=_who(env, "admin")).json()["items"]
    assert {i["id"] for i in everyone} == set(ids.values())
    board = env.client.get(f"/api/v1/leaderboards/{BENCH}").json()["rows"]
    assert [r["submission_id"] for r in board] == [ids["public"]]


def test_report_and_scene_detail_visibility(env: Env) -> None:
    sid = _make_submission(env, "public")
    seen = {w: env.client.get(f"/api/v1/submissions/{sid}", headers=_who(env, w)).json() for w in WHO}
    assert {w: d["validation_report"] is not None for w, d in seen.items()} == {
        "anonymous": False, "owner": True, "other": False, "admin": True}
    assert all(len(d["results"]["scenes"]) == 4 for d in seen.values())  # detail_level per_scene
    with env.session() as s:
        s.query(Benchmark).filter_by(name=BENCH).one().detail_level = "none"
    seen = {w: env.client.get(f"/api/v1/submissions/{sid}", headers=_who(env, w)).json() for w in WHO}
    assert {w: d["results"]["scenes"] is not None for w, d in seen.items()} == {
        "anonymous": False, "owner": False, "other": False, "admin": True}
    assert all("all" in d["results"]["splits"] for d in seen.values())


@pytest.mark.parametrize("problem", ["unknown", "expired", "revoked"])
def test_bad_tokens_are_401(env: Env, problem: str) -> None:
    token = env.tokens["alice"]
    if problem == "unknown":
        token = "sb_not-a-real-token"
    else:
        with env.session() as s:
            row = s.query(ApiToken).filter_by(token_hash=hash_token(token)).one()
            if problem == "expired":
                row.expires_at = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=1)
            else:
                row.revoked = True
    r = env.client.get("/api/v1/me", headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 401 and "invalid, expired or revoked" in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"
    # a bad token is a 401 everywhere, the public leaderboard included (issue 12); no token is anonymous
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}", headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
    assert env.client.get(f"/api/v1/leaderboards/{BENCH}").status_code == 200


def test_token_last_used_is_recorded(env: Env) -> None:
    env.client.get("/api/v1/me", headers=env.auth("bob"))
    with env.session() as s:
        row = s.query(ApiToken).filter_by(token_hash=hash_token(env.tokens["bob"])).one()
        assert row.last_used_at is not None and row.token_hash != env.tokens["bob"]
