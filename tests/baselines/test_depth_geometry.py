"""Back-projection, normals and normal σ against analytic surfaces."""

from __future__ import annotations

import numpy as np

from evaluator.baselines.depth_geometry import backproject, box_sum, estimate_normals, normal_std
from tests.baselines.analytic import render


def test_backproject_inverts_projection() -> None:
    scene = render(64, 48)
    points = backproject(scene.depth, scene.intrinsics)
    K = scene.intrinsics
    v, u = 17, 40
    p = points[v, u]
    assert p[2] == scene.depth[v, u]
    assert np.isclose(K[0, 0] * p[0] / p[2] + K[0, 2], u)
    assert np.isclose(K[1, 1] * p[1] / p[2] + K[1, 2], v)


def test_box_sum_matches_brute_force() -> None:
    values = np.random.default_rng(0).random((9, 13))
    radius = 2
    got = box_sum(values, radius)
    padded = np.pad(values, radius)
    want = np.array([[padded[i:i + 5, j:j + 5].sum() for j in range(13)] for i in range(9)])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_normals_match_analytic_faces_and_face_the_camera() -> None:
    scene = render()
    points = backproject(scene.depth, scene.intrinsics)
    normals, ok = estimate_normals(points, scene.depth > 0)
    assert ok.mean() > 0.85
    dots = np.einsum("hwc,hwc->hw", normals, scene.normals)[ok]
    assert np.median(dots) > 0.9999
    assert (dots > 0.99).mean() > 0.99
    assert (np.einsum("hwc,hwc->hw", normals, points)[ok] < 0).all()
    np.testing.assert_allclose(np.linalg.norm(normals[ok], axis=1), 1.0, atol=1e-12)


def test_no_normals_across_depth_steps() -> None:
    scene = render()
    points = backproject(scene.depth, scene.intrinsics)
    _, ok = estimate_normals(points, scene.depth > 0, step=2, max_jump=0.01)
    # the front face of box 1 is 10 cm above the table behind it: its silhouette has no normals
    box = scene.label == 1
    edge = box & ~np.roll(box, 3, axis=1)
    assert edge.any() and not ok[edge].any()


def test_sigma_is_zero_on_planes_and_large_on_spheres() -> None:
    scene = render()
    points = backproject(scene.depth, scene.intrinsics)
    normals, ok = estimate_normals(points, scene.depth > 0)
    sigma = normal_std(normals, ok, radius=3)
    box_front = (scene.label == 1) & (scene.normals[..., 2] < -0.99)
    sphere = scene.label == 3
    assert np.nanmedian(sigma[box_front]) < 1e-6
    assert np.nanmedian(sigma[sphere]) > 0.05
    assert np.isnan(sigma[~ok]).all()
