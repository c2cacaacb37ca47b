"""3-D view data: point-map sampling, outcome classes, access rules and the JSON endpoint on the
synthetic tiny benchmark (real images, real ground truth, real scoring core)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from evaluator.baselines.depth_geometry import backproject
from evaluator.baselines.views import load_view_images
from evaluator.protocol import OUTCOMES, THRESHOLDS, TOP_K
from server.view_cache import scored_from_cache, write_cached
from tests.evaluator import helpers as H
from tests.web.fake_api import FakeApi, StaticLookup, build_app
from web.access import BenchmarkInfo, SubmissionInfo, Viewer, may_inspect_scene, split_of
from web.pointcloud import sample_point_map, stride_for_budget
from worker.view3d import baseline_rows, compute_outcomes

SPLITS = {"test_seen": [100], "test_similar": [130], "test_novel": [160]}
TRAIN = frozenset({0})  # the tiny preset's manifest lists scene 0 as train
ALICE, BOB, ADMIN = Viewer(1, "alice"), Viewer(2, "bob"), Viewer(3, "root", is_admin=True)


def test_stride_and_sampling_respect_the_budget_and_geometry() -> None:
    assert stride_for_budget(360, 640, 10**9) == 1
    assert stride_for_budget(360, 640, 20_000) == 4  # ceil(sqrt(230400 / 20000)) = ceil(3.39)
    with pytest.raises(ValueError):
        stride_for_budget(10, 10, 0)
    depth = np.full((90, 120), 0.8)
    depth[:10, :] = 0.0  # no return
    k = np.array([[100.0, 0, 60], [0, 100.0, 45], [0, 0, 1]])
    pts, pix = sample_point_map(backproject(depth, k), depth > 0, 1000)
    assert len(pts) <= 1000 and len(pts) > 500
    assert (pix[:, 0] >= 10).all()  # invalid pixels dropped
    v, u = pix[-1]
    np.testing.assert_allclose(pts[-1], [0.8 * (u - 60) / 100, 0.8 * (v - 45) / 100, 0.8])


def test_access_rules() -> None:
    per_scene = BenchmarkInfo("b", "/x", "per_scene", ("realsense",), SPLITS, TRAIN)
    full = BenchmarkInfo("b", "/x", "full", ("realsense",), SPLITS, TRAIN)
    assert split_of(per_scene, 0) == "train" and split_of(per_scene, 130) == "test_similar"
    assert split_of(per_scene, 1) is None  # listed nowhere: hidden, not "train"
    for viewer in (None, ALICE):
        assert may_inspect_scene(per_scene, 0, viewer)
        assert not may_inspect_scene(per_scene, 100, viewer)
        assert may_inspect_scene(full, 160, viewer)
        assert not may_inspect_scene(full, 1, viewer) and not may_inspect_scene(per_scene, 120, viewer)
    assert may_inspect_scene(per_scene, 100, ADMIN) and may_inspect_scene(per_scene, 1, ADMIN)


def test_worker_cache_counts_match_the_evaluator_failure_counts(tiny_dataset: Path) -> None:
    """The worker's cached outcomes of the top 50 count like ``SceneResult.failures`` (real data)."""
    from evaluator.dataset import Dataset
    from evaluator.scene import score_scene

    gt = Dataset(tiny_dataset).load_scene(0, "realsense")
    rows = {v: baseline_rows(tiny_dataset, 0, "realsense", v) for v in range(2)}
    result = score_scene(gt, rows, views=[0, 1])
    ours: Counter[str] = Counter()
    for v in range(2):
        scored = scored_from_cache(compute_outcomes(tiny_dataset, 0, "realsense", v, rows[v]))
        assert scored is not None
        top = np.argsort(-scored["rows"][:, 0], kind="stable")[:TOP_K]
        ours.update(str(x) for x in scored["outcome"][top])
    expected = {k: v for k, v in result.failures().items() if k != "missing" and v}
    assert dict(ours) == expected
    assert len(set(ours)) >= 2  # the data exercises more than one class


PLATE_TOP = 0.02  # m, top face of tests.evaluator.helpers.plate_shape() (object frame z)


def test_worker_outcomes_on_a_hand_made_scene() -> None:
    """Independent expectations from the geometry (PROTOCOL §4.4-4.6), not from the code: a 6 cm
    plate seen by a tilted camera; a cup at the centre of its top face seals (1.0) with a wrench
    above the loosest threshold -> success; a cup on the top face's edge leaves half the ring in
    the air -> seal_failed; a cup on a side face 5 mm above the table dips its 1 cm cylinder into
    the table -> collided. Suctions > 2 cm apart, so NMS keeps all three."""
    from evaluator.scene import score_view

    gt = H.make_scene([H.plate_shape()], [H.rigid()], H.tilted_camera())
    centre = H.surface_suction(gt, 0, (0.0, 0.0, PLATE_TOP), (0.0, 0.0, 1.0))
    edge = H.surface_suction(gt, 0, (0.03, 0.0, PLATE_TOP), (0.0, 0.0, 1.0))
    side = H.surface_suction(gt, 0, (-0.03, 0.0, 0.005), (-1.0, 0.0, 0.0))
    rows = H.rows([0.7, 0.9, 0.8], np.stack([side[1], centre[1], edge[1]]), np.stack([side[0], centre[0], edge[0]]))

    def scorer(_root, _scene, _camera, view, r):  # type: ignore[no-untyped-def]
        d = score_view(r, gt, view)
        return {"rows": np.asarray(d.rows), "seal": np.asarray(d.seal), "wrench": np.asarray(d.wrench),
                "collision": np.asarray(d.collision, dtype=bool)}

    entry = compute_outcomes(Path("/unused"), 100, "realsense", 0, rows, scorer=scorer)
    scored = scored_from_cache(entry)
    assert scored is not None and entry["n_rows"] == 3
    order = np.argsort(-scored["rows"][:, 0], kind="stable")
    assert scored["rows"][order, 0].tolist() == [0.9, 0.8, 0.7]
    assert [str(x) for x in scored["outcome"][order]] == ["success", "seal_failed", "collided"]
    assert scored["seal"][order][0] == pytest.approx(1.0, abs=1e-9) and scored["seal"][order][1] == 0.0
    assert scored["wrench"][order][0] >= THRESHOLDS[0]
    assert scored["collision"][order].tolist() == [False, False, True]


def _rule(seal: float | None, wrench: float | None, collided: bool) -> str:
    """PROTOCOL's outcome rule restated: collided; else seal <= 0; else wrench not > 0; else
    success when seal x wrench >= 0.2, else below the threshold."""
    if collided:
        return "collided"
    if seal is None or not seal > 0:
        return "seal_failed"
    if wrench is None or not wrench > 0:
        return "wrench_failed"
    return "success" if seal * wrench >= 0.2 else "below_threshold"


@pytest.fixture(scope="module")
def client(tiny_dataset: Path, tiny_submission: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    lookup = StaticLookup(
        benchmarks={
            "tiny": BenchmarkInfo("tiny", str(tiny_dataset), "per_scene", ("realsense", "kinect"), SPLITS, TRAIN),
            "tiny-full": BenchmarkInfo("tiny-full", str(tiny_dataset), "full", ("realsense", "kinect"), SPLITS, TRAIN),
        },
        submissions={
            10: SubmissionInfo(10, ALICE.user_id, "tiny-full", "realsense", str(tiny_submission), is_public=False),
            11: SubmissionInfo(11, BOB.user_id, "tiny-full", "realsense", str(tiny_submission), is_public=True),
            12: SubmissionInfo(12, BOB.user_id, "tiny-full", "realsense", str(tiny_submission), is_public=True,
                               status="failed"),
        },
        tokens={"alice-token": ALICE, "bob-token": BOB},
    )
    app = build_app(FakeApi(), lookup)
    app.state.view_cache_dir = tmp_path_factory.mktemp("view3d")
    app.state.root = str(tiny_dataset)
    app.state.view_requests = []  # what was sent to "the worker"
    app.state.view_enqueuer = app.state.view_requests.append
    with TestClient(app) as c:
        yield c


def _worker_computes(client: TestClient, rows_of=None) -> int:  # type: ignore[no-untyped-def]
    """Play the worker's role: compute and cache every requested view (as worker/view3d.py does)."""
    state = client.app.state  # type: ignore[attr-defined]
    keys = list(state.view_requests)
    state.view_requests.clear()
    for key in keys:
        rows = None if key.submission_id is None else rows_of(key)
        write_cached(state.view_cache_dir, key, compute_outcomes(Path(state.root), key.scene_id, key.camera, key.view, rows))
    return len(keys)


def test_train_scene_point_cloud_with_baseline_outcomes(client: TestClient, tiny_dataset: Path) -> None:
    # nothing is scored in the request: the first answer is the point cloud, the worker is asked once
    r = client.get("/web/api/view3d/tiny/0/realsense/0", params={"max_points": 5000, "top": 20})
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["outcomes"] is False and d["pending"] is True and d["suctions"] == [] and d["n_points"] > 1000
    assert client.get("/web/api/view3d/tiny/0/realsense/0", params={"max_points": 5000}).json()["pending"] is True
    assert _worker_computes(client) == 1  # asked once, not per request
    r = client.get("/web/api/view3d/tiny/0/realsense/0", params={"max_points": 5000, "top": 20})
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["pending"] is False
    assert d["split"] == "train" and d["outcomes"] is True and d["source"] == "the Normal-STD baseline"
    pts = np.array(d["points"]).reshape(-1, 3)
    assert 1000 < len(pts) <= 5000 and len(d["colors"]) == 3 * len(pts)
    images = load_view_images(tiny_dataset, 0, "realsense", 0)
    valid = images.depth[images.depth > 0]
    assert valid.min() - 1e-3 <= pts[:, 2].min() and pts[:, 2].max() <= valid.max() + 1e-3  # metres, camera z
    scores = [s["score"] for s in d["suctions"]]
    assert 0 < len(scores) <= 20 and scores == sorted(scores, reverse=True)
    assert {s["outcome"] for s in d["suctions"]} <= set(OUTCOMES)
    assert all(s["outcome"] == _rule(s["seal"], s["wrench"], s["collided"]) for s in d["suctions"])
    for s in d["suctions"]:
        assert np.linalg.norm(s["direction"]) == pytest.approx(1.0, abs=1e-4)


def test_hidden_scene_needs_full_detail(client: TestClient) -> None:
    r = client.get("/web/api/view3d/tiny/100/realsense/0")
    assert r.status_code == 403 and "hidden test scene" in r.json()["detail"]
    assert client.get("/web/api/view3d/nope/0/realsense/0").status_code == 404
    assert client.get("/web/api/view3d/tiny/0/realsense/99").status_code == 404  # no such view image
    assert client.get("/web/api/view3d/tiny/0/realsense/0", headers={"Authorization": "Bearer wrong"}).status_code == 401


def test_submission_suctions_scored_like_the_evaluator(client: TestClient, tiny_dataset: Path, tiny_submission: Path) -> None:
    from evaluator.submission import open_submission, view_member

    alice = {"Authorization": "Bearer alice-token"}
    with open_submission(tiny_submission) as reader:
        rows = reader.load(view_member(100, "realsense", 2))
    r = client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 10, "top": 500}, headers=alice)
    assert r.status_code == 200, r.text
    d = r.json()  # the raw (validated) rows at once, outcomes once the worker computed them
    assert d["outcomes"] is False and d["pending"] is True and len(d["suctions"]) == min(500, len(rows))
    assert _worker_computes(client, lambda key: np.asarray(rows, dtype=np.float64)) == 1
    r = client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 10, "top": 500}, headers=alice)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["source"] == "submission 10" and d["split"] == "test_seen" and d["outcomes"]
    # the kept rows only (<= 10 per object, NMS survivors: a subset of the submitted scores), best first
    scores = [s["score"] for s in d["suctions"]]
    assert 0 < len(scores) < len(rows) and scores == sorted(scores, reverse=True)
    assert set(scores) <= {float(x) for x in np.asarray(rows)[:, 0]}
    assert all(s["outcome"] == _rule(s["seal"], s["wrench"], s["collided"]) for s in d["suctions"])
    assert len({s["outcome"] for s in d["suctions"]}) >= 2
    # private submission of alice: invisible to bob and to anonymous users; bob's public one is visible
    bob = {"Authorization": "Bearer bob-token"}
    assert client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 10}, headers=bob).status_code == 404
    assert client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 10}).status_code == 404
    assert client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 11}).status_code == 200
    # only finished (validated) submissions are shown; ids out of range are 4xx, never 500
    r = client.get("/web/api/view3d/tiny-full/100/realsense/2", params={"submission": 12})
    assert r.status_code == 409 and "only finished" in r.json()["detail"]
    for bad in ({"submission": 2**40}, {"submission": 0}, {"submission": "x"}):
        assert client.get("/web/api/view3d/tiny-full/100/realsense/2", params=bad).status_code == 422
    assert client.get("/web/api/view3d/tiny-full/100/realsense/-1").status_code == 422
    # wrong camera / benchmark for that submission
    assert client.get("/web/api/view3d/tiny-full/100/kinect/2", params={"submission": 10}, headers=alice).status_code == 400
    assert client.get("/web/api/view3d/tiny/100/realsense/2", params={"submission": 10}, headers=alice).status_code == 403


def test_the_pages_use_the_protocol_outcome_names() -> None:
    """The scripts' colour tables name exactly ``evaluator.protocol.OUTCOMES`` (+ the ``missing``
    count of the failure table): a renamed outcome cannot silently lose its colour."""
    import re

    from evaluator.protocol import NO_SUCTION

    static = Path(__file__).resolve().parents[2] / "web" / "static" / "js"
    view3d = (static / "view3d.js").read_text()
    colours = re.search(r"OUTCOME_COLORS\s*=\s*\{(.*?)\}", view3d, re.S)
    assert colours is not None
    assert set(re.findall(r"(\w+)\s*:", colours.group(1))) == set(OUTCOMES)
    submission = (static / "submission.js").read_text()
    colours = re.search(r"FAIL_COLORS\s*=\s*\{(.*?)\}", submission, re.S)
    assert colours is not None
    assert set(re.findall(r"(\w+)\s*:", colours.group(1))) == set(OUTCOMES) | {NO_SUCTION}
    assert "FAILURES = [" not in submission  # the labels come from Python (window.SB.failures)


def test_the_failure_labels_served_to_the_pages() -> None:
    from web.constants import page_constants

    facts = page_constants()
    assert facts["failures"] == [["collided", "collided"], ["seal_failed", "seal failed"],
                                 ["wrench_failed", "wrench failed"], ["below_threshold", "below threshold"],
                                 ["success", "success"], ["missing", "no suction"]]
    assert facts["resultSplits"] == ["all", "test_seen", "test_similar", "test_novel"]
