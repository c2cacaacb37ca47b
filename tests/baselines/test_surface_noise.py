"""The surface-noise submission generator (real-size rows for benches and tests, not a method):
valid rows, 1024 per view, deterministic, the same rows on a benchmark without images, and a score
between the random baseline's and the oracle's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from evaluator.baselines import run_baseline
from evaluator.dataset import load_manifest
from evaluator.submission import open_submission, view_member
from evaluator.validate import validate_submission


@pytest.fixture(scope="module")
def surface_noise(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_baseline("surface-noise", tiny_dataset, "realsense", out=tmp_path_factory.mktemp("sn"), progress=False)


def _eval_only_copy(src: Path, dst: Path) -> Path:
    """The files the evaluator reads (links), without any image: what ``--eval-only`` writes."""
    for f in src.rglob("*"):
        rel = f.relative_to(src)
        if f.is_file() and not ({"depth", "rgb", "label", "meta"} & set(rel.parts)):
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            (dst / rel).symlink_to(f)
    return dst


def test_rows_are_valid_and_real_size(surface_noise: Path, tiny_dataset: Path) -> None:
    manifest = load_manifest(tiny_dataset)
    scenes = {s: manifest.views_per_scene for s in manifest.test_scenes()}
    report = validate_submission(surface_noise, camera="realsense", scenes=scenes)
    assert report.ok and not report.warnings, report.format_text()
    with open_submission(surface_noise) as r:
        for s in scenes:
            rows = r.load(view_member(s, "realsense", 0))
            assert rows.dtype == np.float32 and rows.shape == (1024, 7)
            assert np.all(np.diff(rows[:, 0]) < 0)  # distinct scores, sorted
            assert np.allclose(np.linalg.norm(rows[:, 1:4], axis=1), 1, atol=1e-6)
            assert np.all(np.einsum("nc,nc->n", rows[:, 1:4], rows[:, 4:7]) < 0)  # towards the camera


def test_deterministic_and_needs_no_images(surface_noise: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    lean = _eval_only_copy(tiny_dataset, tmp_path / "lean")
    scene = load_manifest(tiny_dataset).test_scenes()[0]
    again = run_baseline("surface-noise", lean, "realsense", [scene], out=tmp_path / "again", progress=False)
    other = run_baseline("surface-noise", lean, "realsense", [scene], out=tmp_path / "other", progress=False, seed=1)
    with open_submission(surface_noise) as a, open_submission(again) as b, open_submission(other) as c:
        m = view_member(scene, "realsense", 1)
        np.testing.assert_array_equal(a.load(m), b.load(m))
        assert not np.array_equal(a.load(m), c.load(m))


def test_scores_between_random_and_oracle(surface_noise: Path, random_submission: Path, oracle_submission: Path,
                                          tiny_dataset: Path) -> None:
    from evaluator.evaluate import evaluate

    ap = {name: evaluate(tiny_dataset, sub, "realsense", n_boot=0).results.splits["all"].metrics["AP"]
          for name, sub in (("random", random_submission), ("surface-noise", surface_noise),
                            ("oracle", oracle_submission))}
    assert ap["random"] < ap["surface-noise"] < ap["oracle"], ap
