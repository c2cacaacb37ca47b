"""The web tests' fake API builds its leaderboard by the server's rule (``server.leaderboard``):
one row per method (an owner's method name, case-insensitive; its best AP), equal values share a rank."""

from __future__ import annotations

from tests.web.fake_api import FakeApi, FakeSubmission


def test_fake_board_shows_one_row_per_method_with_competition_ranks() -> None:
    api = FakeApi()
    api.subs[9] = FakeSubmission(9, " deepsuction", "realsense", strength=0.2)  # alice's weaker DeepSuction
    api.subs[10] = FakeSubmission(10, "Tie", "realsense", owner="zed", strength=0.62)  # same AP as DeepSuction
    rows = api.leaderboard_rows("realsense", "all", "AP", "desc")
    assert [(r["rank"], r["submission_id"]) for r in rows] == [(1, 2), (1, 10), (3, 1), (4, 3)]
    assert {r["pinned"] for r in rows} == {False}
    by_name = api.leaderboard_rows("realsense", "all", "method_name", "asc")
    assert [r["method_name"] for r in by_name] == ["DeepSuction", "Normal-STD", "RandomSuction", "Tie"]
