"""The three baselines on the synthetic tiny preset: valid submissions, AP ordering, determinism, CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluator.dataset import Dataset, load_manifest
from evaluator.geometry import transform_points
from evaluator.protocol import TEST_SPLITS
from evaluator.submission import open_submission, view_member
from evaluator.validate import validate_submission

pytestmark = pytest.mark.slow  # bin/run-tests --fast leaves it out: it runs the three baselines over the tiny preset

BASELINE_NAMES = ("normal-std", "random", "oracle")


def _scenes(data: Path, ids=None) -> dict[int, int]:
    manifest = load_manifest(data)
    return {s: manifest.views_per_scene for s in (ids if ids is not None else manifest.test_scenes())}


@pytest.mark.parametrize("name", BASELINE_NAMES)
def test_each_baseline_validates_without_warnings(name: str, submissions: dict[str, Path], tiny_dataset: Path) -> None:
    report = validate_submission(submissions[name], camera="realsense", scenes=_scenes(tiny_dataset))
    assert report.ok, report.format_text()
    assert not report.warnings, report.format_text()  # no tied scores, no other warning
    scene = load_manifest(tiny_dataset).test_scenes()[0]
    with open_submission(submissions[name]) as reader:
        rows = reader.load(view_member(scene, "realsense", 0))
    assert rows.dtype == np.float32 and rows.shape[1] == 7
    if name != "oracle":
        assert rows.shape[0] == 1024


def test_ap_ordering_oracle_normal_std_random_on_every_split(submissions: dict[str, Path], tiny_dataset: Path) -> None:
    from evaluator.evaluate import evaluate

    ap = {
        name: {split: s.metrics["AP"] for split, s in evaluate(tiny_dataset, dump, "realsense", n_boot=10).results.splits.items()
               if split != "all"}
        for name, dump in submissions.items()
    }
    manifest = load_manifest(tiny_dataset)
    splits = [s for s in TEST_SPLITS if manifest.splits.get(s)]
    assert splits
    for split in splits:
        assert ap["oracle"][split] > ap["normal-std"][split] > ap["random"][split], (split, ap)


def test_normal_std_is_deterministic(tiny_dataset: Path, tiny_submission: Path, tmp_path: Path) -> None:
    from evaluator.baselines import run_baseline

    scene = load_manifest(tiny_dataset).test_scenes()[-1]
    again = run_baseline("normal-std", tiny_dataset, "realsense", [scene], out=tmp_path, progress=False)
    for view in range(load_manifest(tiny_dataset).views_per_scene):
        member = view_member(scene, "realsense", view)
        assert (again / member).read_bytes() == (tiny_submission / member).read_bytes()


def test_parallel_run_matches_serial_on_kinect(tiny_dataset: Path, tmp_path: Path) -> None:
    from evaluator.baselines import run_baseline

    scenes = load_manifest(tiny_dataset).test_scenes()[:2]
    serial = run_baseline("random", tiny_dataset, "kinect", scenes, out=tmp_path / "a", progress=False, seed=3)
    parallel = run_baseline("random", tiny_dataset, "kinect", scenes, out=tmp_path / "b", workers=2, progress=False, seed=3)
    assert validate_submission(parallel, camera="kinect", scenes=_scenes(tiny_dataset, scenes)).ok
    files = sorted(p.relative_to(serial) for p in serial.rglob("*.npz"))
    assert len(files) == 2 * load_manifest(tiny_dataset).views_per_scene
    for rel in files:
        assert (serial / rel).read_bytes() == (parallel / rel).read_bytes()


def test_oracle_rows_are_ground_truth_surface_points(oracle_submission: Path, tiny_dataset: Path) -> None:
    scene = load_manifest(tiny_dataset).test_scenes()[0]
    gt = Dataset(tiny_dataset).load_scene(scene, "realsense")
    with open_submission(oracle_submission) as reader:
        rows = reader.load(view_member(scene, "realsense", 1)).astype(np.float64)
    cloud = np.concatenate([transform_points(d, gt.poses[1, i]) for i, d in enumerate(gt.dense)])
    from scipy.spatial import cKDTree

    distance, _ = cKDTree(cloud).query(rows[:, 4:7])
    assert distance.max() < 1e-5  # float32 rounding of points that are dense-cloud points
    assert rows[0, 0] > 0.5  # the best suction of a view is a good one


def test_view_images_are_metres_and_labels(tiny_dataset: Path) -> None:
    from evaluator.baselines.views import load_view_images

    scene = load_manifest(tiny_dataset).test_scenes()[0]
    view = load_view_images(tiny_dataset, scene, "realsense", 0)
    width, height = load_manifest(tiny_dataset).image_size
    assert view.depth.shape == view.label.shape == (height, width)
    valid = view.depth[view.depth > 0]
    assert 0.2 < np.median(valid) < 2.0
    obj_ids = Dataset(tiny_dataset).load_scene(scene, "realsense").obj_ids
    assert set(np.unique(view.label)) - {0} <= {i + 1 for i in obj_ids}
    assert (view.label > 0).sum() > 100


def test_cli_writes_a_valid_submission(tiny_dataset: Path, tmp_path: Path, capsys) -> None:
    from suctionboard.cli import main

    scene = load_manifest(tiny_dataset).test_scenes()[0]
    rc = main(["baseline", "random", "--data", str(tiny_dataset), "--camera", "realsense", "--scenes", str(scene),
               "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    assert validate_submission(tmp_path, camera="realsense", scenes=_scenes(tiny_dataset, [scene])).ok
    assert main(["baseline", "random", "--data", str(tmp_path / "missing"), "--camera", "realsense",
                 "--out", str(tmp_path / "o")]) == 2
    with pytest.raises(SystemExit):
        main(["baseline", "random", "--data", str(tiny_dataset), "--camera", "webcam", "--out", str(tmp_path)])


def test_unknown_baseline_and_camera_are_rejected(tiny_dataset: Path, tmp_path: Path) -> None:
    from evaluator.baselines import run_baseline

    with pytest.raises(ValueError):
        run_baseline("magic", tiny_dataset, "realsense", out=tmp_path)
    with pytest.raises(ValueError):
        run_baseline("random", tiny_dataset, "webcam", out=tmp_path)
