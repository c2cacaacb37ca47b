"""Normal-STD and random on analytic views with known geometry (no dataset needed)."""

from __future__ import annotations

import numpy as np

from evaluator.baselines.normal_std import NormalStdParams, normal_std_view, score_map, window_radius
from evaluator.baselines.random_baseline import random_view, view_rng
from evaluator.baselines.views import ViewImages
from tests.baselines.analytic import render


def _view(noise: float = 0.0, **kw) -> tuple[ViewImages, object]:
    scene = render(noise=noise, **kw)
    return ViewImages(scene.depth, scene.label, scene.intrinsics), scene


def _pixels_of(rows: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = rows[:, 4:7].astype(np.float64)
    u = np.round(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(int)
    v = np.round(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(int)
    return v, u


def _check_rows(rows: np.ndarray) -> None:
    assert rows.ndim == 2 and rows.shape[1] == 7 and rows.dtype == np.float32
    assert np.isfinite(rows).all()
    d = rows[:, 1:4].astype(np.float64)
    assert np.abs(np.linalg.norm(d, axis=1) - 1).max() < 1e-6
    assert np.all(np.einsum("nc,nc->n", d, rows[:, 4:7].astype(np.float64)) < 0)
    assert np.unique(rows[:, 0]).size == rows.shape[0]


def test_normal_std_prefers_flat_faces_over_the_sphere() -> None:
    view, scene = _view()
    score, _, _ = score_map(view)
    assert np.isnan(score[view.label == 0]).all()  # only object pixels
    assert np.nanmax(score) == 1.0
    rows = normal_std_view(view)
    _check_rows(rows)
    v, u = _pixels_of(rows, view.intrinsics)
    labels = scene.label[v, u]
    assert (labels > 0).all()
    top = labels[:20]
    assert (top != 3).all(), "the 20 best suctions are on the boxes' flat faces, not the sphere"
    # directions are the surface normals
    dots = np.einsum("nc,nc->n", rows[:, 1:4].astype(np.float64), scene.normals[v, u])
    assert np.median(dots) > 0.999


def test_normal_std_with_noise_still_ranks_flat_first() -> None:
    view, scene = _view(noise=0.0005)
    score, _, _ = score_map(view)
    assert np.nanmedian(score[scene.label < 3]) > np.nanmedian(score[scene.label == 3]) + 0.5
    rows = normal_std_view(view)
    _check_rows(rows)
    v, u = _pixels_of(rows, view.intrinsics)
    assert (scene.label[v, u][:100] < 3).all()


def test_normal_std_caps_rows_and_is_deterministic() -> None:
    view, _ = _view(width=640, height=480)
    params = NormalStdParams(grid_cell=2, rows=300)
    a = normal_std_view(view, params)
    b = normal_std_view(view, params)
    assert a.shape == (300, 7)
    assert a.tobytes() == b.tobytes()


def test_window_radius_follows_depth() -> None:
    view, _ = _view()
    near = window_radius(view.depth, view.label > 0, 600.0, NormalStdParams())
    far = window_radius(view.depth * 2, view.label > 0, 600.0, NormalStdParams())
    assert near > far >= NormalStdParams().min_radius


def test_normal_std_view_without_objects_is_empty() -> None:
    view, _ = _view()
    empty = ViewImages(view.depth, np.zeros_like(view.label), view.intrinsics)
    assert normal_std_view(empty).shape == (0, 7)


def test_random_is_seeded_per_view_and_on_valid_depth() -> None:
    view, scene = _view()
    a = random_view(view, view_rng(0, 100, 3, "realsense"))
    b = random_view(view, view_rng(0, 100, 3, "realsense"))
    c = random_view(view, view_rng(1, 100, 3, "realsense"))
    d = random_view(view, view_rng(0, 100, 4, "realsense"))
    assert a.shape == (1024, 7)
    _check_rows(a)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes() and a.tobytes() != d.tobytes()
    v, u = _pixels_of(a, view.intrinsics)
    np.testing.assert_allclose(a[:, 6], view.depth[v, u], atol=1e-6)
    assert (scene.label[v, u] == 0).mean() > 0.5, "random picks the table too (most of the image)"
