"""Down-sampling a depth image's point map for display (pure functions).

Frames and units: the camera frame of the view (x right, y down, z forward), metres; pixel
indices ``(v, u)`` = (row, column).
"""

from __future__ import annotations

import math

import numpy as np


def stride_for_budget(height: int, width: int, max_points: int) -> int:
    """Smallest pixel stride whose grid has at most ``max_points`` pixels (>= 1)."""
    if max_points <= 0:
        raise ValueError("max_points must be positive")
    return max(1, math.ceil(math.sqrt(height * width / max_points)))


def sample_point_map(point_map: np.ndarray, valid: np.ndarray, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` valid points of an (H, W, 3) point map, on a uniform pixel grid.

    ``valid``: (H, W) bool (e.g. ``depth > 0``). Returns ``(points (N, 3) float64 camera frame m,
    pixels (N, 2) int64 (v, u))`` in row-major pixel order.
    """
    if point_map.ndim != 3 or point_map.shape[2] != 3 or valid.shape != point_map.shape[:2]:
        raise ValueError(f"expected (H, W, 3) points and (H, W) mask, got {point_map.shape} and {valid.shape}")
    h, w = valid.shape
    stride = stride_for_budget(h, w, max_points)
    vs, us = np.mgrid[0:h:stride, 0:w:stride]
    keep = valid[vs, us]
    vs, us = vs[keep], us[keep]
    return point_map[vs, us].astype(np.float64), np.stack([vs, us], axis=1).astype(np.int64)
