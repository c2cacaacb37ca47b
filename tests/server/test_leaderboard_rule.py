"""The leaderboard rule (issue 16 item 4): a method's row is ONE fixed submission (its owner's pin,
else its best AP on ``all``, the earlier one on a tie); sorting only reorders; equal values share a
rank; pins are owner-only, for finished public submissions. On SQLite and PostgreSQL (``env``)."""

from __future__ import annotations

import csv
import datetime as dt
import io
from typing import Any

from fastapi.testclient import TestClient

from server.leaderboard import RULE, SORT_FIELDS, order_and_rank
from server.models import AuditEntry, Submission
from tests.server.helpers import BENCH, Env
from tests.server.leaderboard_helpers import add as add_submission

ORDERS = ("desc", "asc")
SPLITS = ("all", "test_novel")


def add(env: Env, **kwargs: Any) -> int:
    return add_submission(env.settings, **kwargs)


def board(env: Env, **params: str) -> dict[str, Any]:
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}", params=params)
    assert r.status_code == 200, r.text
    return r.json()


def shown(env: Env, **params: str) -> list[int]:
    return [row["submission_id"] for row in board(env, **params)["rows"]]


def csv_rows(env: Env, **params: str) -> list[dict[str, str]]:
    r = env.client.get(f"/api/v1/leaderboards/{BENCH}", params={**params, "format": "csv"})
    assert r.status_code == 200, r.text
    return list(csv.DictReader(io.StringIO(r.text)))


def pin(env: Env, sid: int, who: str = "alice", method: str = "PUT") -> Any:
    return env.client.request(method, f"/api/v1/submissions/{sid}/pin", headers=env.auth(who))


def test_a_row_shows_one_submission_whatever_the_sort_until_its_owner_pins_another(env: Env) -> None:
    a = add(env, method="Net", ap=50.0, ap08=30.0)  # best AP of alice's "Net"
    b = add(env, method="net ", ap=45.0, ap08=40.0)  # same method (case and spaces), best AP_0.8
    c = add(env, who="bob", method="Other", ap=47.0, ap08=35.0)
    for sort in SORT_FIELDS:
        for order in ORDERS:
            for split in SPLITS:
                assert sorted(shown(env, sort=sort, order=order, split=split)) == [a, c], (sort, order, split)
    for sort in ("AP", "AP_0.8", "submitted_at", "method_name"):
        assert {int(r["submission_id"]) for r in csv_rows(env, sort=sort, split="test_novel")} == {a, c}, sort
    # re-sorting reorders the same rows (the old rule showed B, the best AP_0.8, here)
    assert shown(env, sort="AP") == [a, c]
    assert shown(env, sort="AP_0.8") == [c, a]
    assert shown(env, sort="AP_0.8", order="asc") == [a, c]
    assert [int(r["submission_id"]) for r in csv_rows(env, sort="AP_0.8")] == [c, a]
    assert [r["pinned"] for r in board(env)["rows"]] == [False, False]

    r = pin(env, b)
    assert r.status_code == 200, r.text
    assert r.json()["pinned"] is True and r.json()["unpinned"] == [] and r.json()["submission_id"] == b
    for sort in SORT_FIELDS:
        for order in ORDERS:
            assert sorted(shown(env, sort=sort, order=order)) == [b, c], (sort, order)
    assert shown(env, sort="AP") == [c, b]  # B's 45 < C's 47
    assert shown(env, sort="AP_0.8") == [b, c]
    rows = {int(t["submission_id"]): t for t in csv_rows(env, sort="AP")}
    assert set(rows) == {b, c} and rows[b]["pinned"] == "1" and rows[c]["pinned"] == "0"
    assert float(rows[b]["all/AP_0.8"]) == 40.0 and rows[b]["rank"] == "2"

    r = pin(env, b, method="DELETE")
    assert r.status_code == 200 and r.json()["pinned"] is False
    assert shown(env) == [a, c]


def test_equal_values_share_a_rank_and_rows_without_a_value_come_last(env: Env) -> None:
    env.settings.ci_min_scenes = 1  # show the (few-scene) intervals: the cells are this test's subject
    top = add(env, method="Top", ap=60.0, ap08=20.0)
    b = add(env, method="Bravo", ap=50.0, ap08=20.0)
    a = add(env, who="bob", method="Alpha", ap=50.0, ap08=10.0)
    low = add(env, who="bob", method="Low", ap=40.0, ap08=None)  # no AP_0.8 at all
    rows = board(env)["rows"]
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, top), (2, a), (2, b), (4, low)]  # ties by name
    rows = board(env, order="asc")["rows"]
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, low), (2, a), (2, b), (4, top)]
    # a missing value sorts last in either order and takes the last rank
    rows = board(env, sort="AP_0.8")["rows"]
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, b), (1, top), (3, a), (4, low)]
    assert rows[-1]["splits"]["all"]["AP_0.8"] == {"value": None, "ci": None}
    assert rows[0]["splits"]["all"]["AP_0.8"] == {"value": 20.0, "ci": [18.0, 22.0]}
    rows = board(env, sort="AP_0.8", order="asc")["rows"]
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, a), (2, b), (2, top), (4, low)]
    assert [t["rank"] for t in csv_rows(env, sort="AP_0.8")] == ["1", "1", "3", "4"]
    assert board(env)["rule"] == RULE


def test_on_equal_ap_the_earlier_submission_wins(env: Env) -> None:
    t0 = dt.datetime(2026, 12, 1, 12, 0, tzinfo=dt.UTC)
    add(env, method="Net", ap=50.0, ap08=45.0, submitted_at=t0 + dt.timedelta(hours=1))
    earlier = add(env, method="NET", ap=50.0, ap08=5.0, submitted_at=t0)  # higher id, submitted first
    assert shown(env) == [earlier]
    assert shown(env, sort="AP_0.8") == [earlier]
    same_time = add(env, who="bob", method="Twin", ap=30.0, submitted_at=t0)
    add(env, who="bob", method="twin", ap=30.0, submitted_at=t0)
    assert shown(env) == [earlier, same_time]  # same time: the lower id


def test_pin_authorisation_and_what_may_be_pinned(env: Env) -> None:
    who_expect = {  # visibility -> who -> status of PUT (pin) and DELETE (unpin)
        "public": {"anonymous": (401, 401), "alice": (200, 200), "bob": (403, 403), "admin": (403, 403)},
        "private": {"anonymous": (401, 401), "alice": (409, 200), "bob": (404, 404), "admin": (403, 403)},
        "hidden": {"anonymous": (401, 401), "alice": (409, 200), "bob": (404, 404), "admin": (403, 403)},
    }
    mismatches = []
    for vis, per_who in who_expect.items():
        for who, (want_put, want_delete) in per_who.items():
            sid = add(env, method=f"m-{vis}-{who}", public=vis != "private", hidden=vis == "hidden")
            headers = env.auth(None if who == "anonymous" else who)
            for method, want in (("PUT", want_put), ("DELETE", want_delete)):
                r = env.client.request(method, f"/api/v1/submissions/{sid}/pin", headers=headers)
                if r.status_code != want:
                    mismatches.append(f"{method} {vis} as {who}: {r.status_code} != {want} ({r.text[:100]})")
                if r.status_code == 404:  # the same answer as for a submission that does not exist
                    assert r.json() == {"detail": f"submission {sid} not found"}
    assert mismatches == []
    assert pin(env, 99_999, who="bob").json() == {"detail": "submission 99999 not found"}
    unfinished = add(env, method="Running", finished=False)
    r = pin(env, unfinished)
    assert r.status_code == 409 and "only a finished submission" in r.json()["detail"]
    private = add(env, method="Mine", public=False)
    r = pin(env, private)
    assert r.status_code == 409 and "private" in r.json()["detail"]
    with env.session() as s:  # nothing refused was pinned
        pinned = {sid for (sid,) in s.query(Submission.id).filter(Submission.pinned_at.is_not(None))}
    assert pinned == set()  # the owner's successful PUTs were each undone by the DELETE after them


def test_one_pin_per_method_audited_and_a_pin_counts_only_while_public(env: Env) -> None:
    a = add(env, method="Net", ap=50.0)
    b = add(env, method="Net", ap=45.0)
    c = add(env, method="Net", ap=40.0)
    other = add(env, method="Other", ap=10.0)
    assert pin(env, other).status_code == 200
    assert pin(env, b).json()["unpinned"] == []
    r = pin(env, c)
    assert r.status_code == 200 and r.json()["unpinned"] == [b]
    assert pin(env, c).json()["unpinned"] == []  # pinning again changes nothing
    with env.session() as s:
        pinned = {sid for (sid,) in s.query(Submission.id).filter(Submission.pinned_at.is_not(None))}
        actions = [(e.action, e.target, e.actor_name) for e in s.query(AuditEntry).order_by(AuditEntry.id)]
    assert pinned == {c, other}  # one pin per method; the other method's pin untouched
    assert actions == [("submission.pin", f"submission:{other}", "alice"), ("submission.pin", f"submission:{b}", "alice"),
                       ("submission.pin", f"submission:{c}", "alice")]
    assert set(shown(env)) == {c, other}
    # the pinned submission made private: the row falls back to the best AP, and back when public again
    r = env.client.patch(f"/api/v1/submissions/{c}", headers=env.auth("alice"), json={"is_public": False})
    assert r.status_code == 200
    assert set(shown(env)) == {a, other}
    env.client.patch(f"/api/v1/submissions/{c}", headers=env.auth("alice"), json={"is_public": True})
    assert set(shown(env)) == {c, other}
    # a rename that brings two pins into one method: the most recent pin wins
    env.client.patch(f"/api/v1/submissions/{other}", headers=env.auth("alice"), json={"method_name": "NET"})
    assert shown(env) == [c]
    assert pin(env, other).json()["unpinned"] == [c]
    assert shown(env) == [other]


def test_pinning_clears_the_cached_board(database_url: str, tmp_path) -> None:  # type: ignore[no-untyped-def]
    from server.main import create_app
    from tests.server.helpers import make_settings, seed

    settings = make_settings(database_url, tmp_path, leaderboard_cache_seconds=3600)
    env = Env(settings, TestClient(create_app(settings, include_web=False)), seed(settings))
    a = add(env, ap=50.0)
    b = add(env, ap=45.0)
    assert shown(env) == [a]
    assert pin(env, b).status_code == 200
    assert shown(env) == [b]  # served at once, although the cached body was an hour from expiring
    assert pin(env, b, method="DELETE").status_code == 200
    assert shown(env) == [a]


def _row(sid: int, name: str, **metrics: float | None) -> dict[str, Any]:
    return {"submission_id": sid, "method_name": name, "submitted_at": f"2026-12-0{sid}T00:00:00Z",
            "_raw": {"all": {k: v for k, v in metrics.items() if v is not None}}}


def test_order_and_rank_is_standard_competition_ranking() -> None:
    rows = [_row(1, "d", AP=0.5), _row(2, "c", AP=0.7), _row(3, "b", AP=0.5), _row(4, "a", AP=float("nan")),
            _row(5, "e", AP=0.5), _row(6, "f", AP=None)]
    desc = order_and_rank(rows, "AP", "all", "desc")
    assert [(r["rank"], r["submission_id"]) for r in desc] == [(1, 2), (2, 3), (2, 1), (2, 5), (5, 4), (5, 6)]
    asc = order_and_rank(rows, "AP", "all", "asc")
    assert [(r["rank"], r["submission_id"]) for r in asc] == [(1, 3), (1, 1), (1, 5), (4, 2), (5, 4), (5, 6)]
    by_name = order_and_rank(rows, "method_name", "all", "asc")
    assert [r["method_name"] for r in by_name] == ["a", "b", "c", "d", "e", "f"] and by_name[-1]["rank"] == 6
    assert [r["rank"] for r in order_and_rank(rows, "AP_0.8", "all", "desc")] == [1] * 6  # nobody has a value
    assert all("rank" not in r for r in rows)  # the input rows are not changed
