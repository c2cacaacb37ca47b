"""Row assembly: grid sampling, tie-free scores, unit camera-facing directions."""

from __future__ import annotations

import numpy as np

from evaluator.baselines.rows import grid_best_pixels, make_rows, strictly_decreasing, top_k_order


def test_grid_best_pixels_brute_force() -> None:
    rng = np.random.default_rng(1)
    score = rng.random((23, 17))
    score[rng.random(score.shape) < 0.4] = np.nan
    score[0:5, 0:5] = np.nan  # one empty cell
    cell = 5
    rows, cols = grid_best_pixels(score, cell)
    want = set()
    for i in range(0, 23, cell):
        for j in range(0, 17, cell):
            block = score[i:i + cell, j:j + cell]
            if np.isfinite(block).any():
                k = np.nanargmax(block)
                want.add((i + k // block.shape[1], j + k % block.shape[1]))
    assert set(zip(rows.tolist(), cols.tolist())) == want
    assert (0, 0) not in want and len(rows) == len(want)


def test_top_k_order_is_stable() -> None:
    assert top_k_order(np.array([0.5, 0.9, 0.5, 0.9, 0.1]), 4).tolist() == [1, 3, 0, 2]


def test_strictly_decreasing_breaks_float32_ties() -> None:
    scores = np.array([1.0, 1.0, 1.0, 0.5, 0.5 + 1e-12, 0.2])
    out = strictly_decreasing(np.sort(scores)[::-1])
    assert out.dtype == np.float32
    assert np.all(np.diff(out.astype(np.float64)) < 0)
    assert abs(float(out[2]) - 1.0) < 1e-6


def test_make_rows_layout() -> None:
    rng = np.random.default_rng(2)
    points = rng.normal(size=(50, 3)) * 0.1 + [0, 0, 0.6]
    directions = rng.normal(size=(50, 3)) * 3.0  # any length, either orientation
    scores = rng.integers(0, 5, size=50) / 4.0  # many ties
    rows = make_rows(scores, directions, points)
    assert rows.shape == (50, 7) and rows.dtype == np.float32
    assert np.all(np.diff(rows[:, 0].astype(np.float64)) < 0)
    d = rows[:, 1:4].astype(np.float64)
    assert np.abs(np.linalg.norm(d, axis=1) - 1).max() < 1e-6
    assert np.all(np.einsum("nc,nc->n", d, rows[:, 4:7].astype(np.float64)) < 0)
    # each row's direction is ± the normalised input direction of the same point
    order = np.argsort(-scores, kind="stable")
    unit = directions[order] / np.linalg.norm(directions[order], axis=1, keepdims=True)
    assert np.allclose(np.abs(np.einsum("nc,nc->n", d, unit)), 1.0, atol=1e-6)
    np.testing.assert_allclose(rows[:, 4:7], points[order], atol=1e-6)
