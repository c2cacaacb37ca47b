"""Score ordering and greedy non-maximum suppression (PROTOCOL.md §4.1, tie policy §6)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from . import kernels
from . import protocol as P


def order_by_score(scores: np.ndarray) -> np.ndarray:
    """Indices that sort ``scores`` descending; equal scores keep their input order (stable)."""
    return np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")


def pair_distance(pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """Euclidean distance of point pairs (K,3) as the official sequential float64 sum (no FMA)."""
    d = pi - pj
    return np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])


def pair_dot(di: np.ndarray, dj: np.ndarray) -> np.ndarray:
    """Dot products of RAW direction pairs (K,3), sequential float64 sum (no normalisation)."""
    return (di[:, 0] * dj[:, 0] + di[:, 1] * dj[:, 1]) + di[:, 2] * dj[:, 2]


def nms(rows: np.ndarray) -> np.ndarray:
    """Greedy NMS over rows ALREADY sorted by score (descending).

    ``rows`` (N,≥7): score, direction (camera frame), point (camera frame, metres). Row ``j`` is
    removed by an earlier kept row ``i`` iff ``t < 0.02`` and ``-1 ≤ dot ≤ 1`` (raw directions).
    Returns the indices of the survivors, increasing (i.e. in score order).
    """
    n = rows.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pts = np.ascontiguousarray(rows[:, P.COL_POINT], dtype=np.float64)
    dirs = np.ascontiguousarray(rows[:, P.COL_DIR], dtype=np.float64)
    kernel = kernels.active()
    if kernel is not None and np.isfinite(pts).all():
        return _nms_compiled(kernel, pts, dirs)
    # Candidate pairs from a KD-tree with a slightly larger radius, then the exact official test.
    tree = cKDTree(pts)
    pairs = tree.query_pairs(P.NMS_DIST * (1 + 1e-9) + 1e-12, output_type="ndarray")
    if pairs.shape[0] == 0:
        return np.arange(n)
    i, j = pairs[:, 0], pairs[:, 1]
    t = pair_distance(pts[i], pts[j])
    dot = pair_dot(dirs[i], dirs[j])
    hit = (t < P.NMS_DIST) & (dot >= P.NMS_DOT_MIN) & (dot <= P.NMS_DOT_MAX)
    i, j = i[hit], j[hit]
    lo, hi = np.minimum(i, j), np.maximum(i, j)  # lo suppresses hi when lo is kept
    order = np.argsort(lo, kind="stable")
    lo, hi = lo[order], hi[order]
    starts = np.searchsorted(lo, np.arange(n + 1))
    removed = np.zeros(n, dtype=bool)
    has = np.diff(starts) > 0
    for a in np.flatnonzero(has):
        if not removed[a]:
            removed[hi[starts[a] : starts[a + 1]]] = True
    return np.flatnonzero(~removed)


def _nms_compiled(kernel, pts: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """:func:`nms` with the compiled loop: rows hashed into cubic cells a little larger than the
    NMS distance, so every pair closer than it lies in neighbouring cells."""
    removed = np.zeros(pts.shape[0], dtype=np.uint8)
    kernel.nms_greedy(pts, dirs, P.NMS_DIST * (1 + 1e-9), P.NMS_DIST, P.NMS_DOT_MIN, P.NMS_DOT_MAX, removed)
    return np.flatnonzero(removed == 0)
