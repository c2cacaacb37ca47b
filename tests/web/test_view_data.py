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
from evaluator.protocol import TOP_K
from tests.web.fake_api import FakeApi, StaticLookup, build_app
from web.access import BenchmarkInfo, SubmissionInfo, Viewer, may_inspect_scene, split_of
from web.pointcloud import sample_point_map, stride_for_budget
from web.scene_view import baseline_rows, classify_outcomes, compute_outcomes, score_rows, write_cached

SPLITS = {"test_seen": [100], "test_similar": [130], "test_novel": [160]}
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
    per_scene = BenchmarkInfo("b", "/x", "per_scene", ("realsense",), SPLITS)
    full = BenchmarkInfo("b", "/x", "full", ("realsense",), SPLITS)
    assert split_of(per_scene, 0) == "train" and split_of(per_scene, 130) == "test_similar"
    for viewer in (None, ALICE):
        assert may_inspect_scene(per_scene, 0, viewer)
        assert not may_inspect_scene(per_scene, 100, viewer)
        assert may_inspect_scene(full, 160, viewer)
    assert may_inspect_scene(per_scene, 100, ADMIN)


def test_outcome_classes_match_the_evaluator_failure_counts(tiny_dataset: Path) -> None:
    """Per-suction outcomes use the rule of ``SceneResult.failures`` (same counts on real data)."""
    from evaluator.dataset import Dataset
    from evaluator.scene import score_scene

    gt = Dataset(tiny_dataset).load_scene(0, "realsense")
    rows = {v: baseline_rows(tiny_dataset, 0, "realsense", v) for v in range(2)}
    result = score_scene(gt, rows, views=[0, 1])
    ours: Counter[str] = Counter()
    for detail in result.views:
        r = detail.ranked()[:TOP_K]
        ours.update(classify_outcomes(detail.seal[r], detail.wrench[r], detail.collision[r]))
    expected = {k: v for k, v in result.failures().items() if k != "missing" and v}
    assert dict(ours) == expected
    assert len(set(ours)) >= 2  # the data exercises more than one class


@pytest.fixture(scope="module")
def client(tiny_dataset: Path, tiny_submission: Path, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    lookup = StaticLookup(
        benchmarks={
            "tiny": BenchmarkInfo("tiny", str(tiny_dataset), "per_scene", ("realsense", "kinect"), SPLITS),
            "tiny-full": BenchmarkInfo("tiny-full", str(tiny_dataset), "full", ("realsense", "kinect"), SPLITS),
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
    assert {s["outcome"] for s in d["suctions"]} <= {"success", "below_threshold", "wrench_failed", "seal_failed", "collided"}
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
    scored = score_rows(tiny_dataset, 100, "realsense", 2, np.asarray(rows, dtype=np.float64))
    order = np.argsort(-scored["rows"][:, 0], kind="stable")
    assert [s["score"] for s in d["suctions"]] == pytest.approx(scored["rows"][order, 0].tolist())
    assert [s["collided"] for s in d["suctions"]] == scored["collision"][order].tolist()
    assert [s["outcome"] for s in d["suctions"]] == [
        classify_outcomes(scored["seal"], scored["wrench"], scored["collision"])[i] for i in order]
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
