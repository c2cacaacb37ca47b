"""Assemble submission rows (PROTOCOL §1): score, unit direction, point — and pick pixels from score maps.

Rows are (N, 7) float32: column 0 score (strictly decreasing, so no two rows tie), 1:4 unit direction
(camera frame, pointing out of the surface towards the camera: d · p < 0), 4:7 point (camera frame, metres).
"""

from __future__ import annotations

import numpy as np

#: rows every baseline writes per view (fewer only when a view has fewer candidates)
ROWS_PER_VIEW = 1024


def grid_best_pixels(score: np.ndarray, cell: int) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the highest-scoring pixel in every ``cell``×``cell`` block of a score map.

    score: (H, W) float, NaN = not a candidate. Blocks without a candidate yield nothing; within a block
    the first pixel (row-major) wins ties. Returned in block row-major order.
    """
    height, width = score.shape
    bh, bw = -(-height // cell), -(-width // cell)
    padded = np.full((bh * cell, bw * cell), -np.inf)
    padded[:height, :width] = np.where(np.isnan(score), -np.inf, score)
    blocks = padded.reshape(bh, cell, bw, cell).transpose(0, 2, 1, 3).reshape(bh, bw, cell * cell)
    best = blocks.argmax(axis=2)
    best_value = np.take_along_axis(blocks, best[..., None], axis=2)[..., 0]
    keep = np.isfinite(best_value)
    block_v, block_u = np.nonzero(keep)
    offset = best[keep]
    return block_v * cell + offset // cell, block_u * cell + offset % cell


def top_k_order(scores: np.ndarray, k: int) -> np.ndarray:
    """Indices of the ``k`` highest scores, descending; equal scores keep their input order."""
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    return order[:k]


def strictly_decreasing(scores: np.ndarray) -> np.ndarray:
    """float32 copy of descending ``scores`` nudged down by ulps where needed so every value is distinct."""
    out = np.asarray(scores, dtype=np.float32).copy()
    for i in range(1, out.size):
        if out[i] >= out[i - 1]:
            out[i] = np.nextafter(out[i - 1], np.float32(-np.inf))
    return out


def unit_directions_towards_camera(directions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """float32 unit directions (N, 3), flipped where needed so that d · p < 0 (towards the camera).

    Normalised in float64, cast to float32, then normalised again from the float32 values so the stored
    norm is within 1e-6 of 1.
    """
    d = np.asarray(directions, dtype=np.float64)
    flip = np.einsum("nc,nc->n", d, np.asarray(points, dtype=np.float64)) > 0
    d = np.where(flip[:, None], -d, d)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    d32 = d.astype(np.float32)
    return (d32.astype(np.float64) / np.linalg.norm(d32.astype(np.float64), axis=1, keepdims=True)).astype(np.float32)


def make_rows(scores: np.ndarray, directions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 7) float32 rows sorted by score descending, scores distinct, directions unit and camera-facing.

    scores (N,), directions (N, 3) any non-zero length, points (N, 3) metres camera frame.
    """
    order = top_k_order(scores, len(scores))
    rows = np.empty((len(order), 7), dtype=np.float32)
    rows[:, 0] = strictly_decreasing(np.asarray(scores, dtype=np.float64)[order])
    rows[:, 1:4] = unit_directions_towards_camera(directions[order], points[order])
    rows[:, 4:7] = np.asarray(points, dtype=np.float64)[order].astype(np.float32)
    return rows
