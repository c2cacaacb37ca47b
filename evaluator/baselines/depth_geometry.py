"""Pure image-space geometry on depth maps: back-projection, per-pixel normals, box statistics.

All 3-D arrays are in the camera frame (x right, y down, z forward), metres. Images are (H, W)
with row index v and column index u; point maps are (H, W, 3).
"""

from __future__ import annotations

import numpy as np


def backproject(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Point map (H, W, 3), metres, camera frame, of a depth map (H, W) in metres.

    Pixels without depth (0) map to the origin; use ``depth > 0`` as their validity mask.
    """
    height, width = depth.shape
    fx, fy = intrinsics[0, 0], intrinsics[1, 1]
    cx, cy = intrinsics[0, 2], intrinsics[1, 2]
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    points = np.empty((height, width, 3), dtype=np.float64)
    points[..., 2] = depth
    points[..., 0] = depth * ((u - cx) / fx)[None, :]
    points[..., 1] = depth * ((v - cy) / fy)[:, None]
    return points


def box_sum(values: np.ndarray, radius: int) -> np.ndarray:
    """Sum of ``values`` (H, W[, C]) over the (2r+1)×(2r+1) window around each pixel (zero outside)."""
    from scipy.ndimage import uniform_filter

    size = 2 * radius + 1
    values = np.asarray(values, dtype=np.float64)
    sizes = (size, size) + (1,) * (values.ndim - 2)
    return uniform_filter(values, size=sizes, mode="constant", cval=0.0) * float(size * size)


def estimate_normals(
    points: np.ndarray, valid: np.ndarray, *, step: int = 2, max_jump: float = 0.01, smooth: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel unit normals of a point map, oriented towards the camera (n · p < 0).

    points: (H, W, 3) metres, camera frame; valid: (H, W) bool. The point map is first averaged over
    valid pixels in a (2·smooth+1)² window (sensor noise), then the normal is the cross product of the
    central differences ``step`` pixels apart along v and u. A normal is valid when the pixel and its four
    neighbours are valid and no neighbour's depth differs from the pixel's by ``max_jump`` metres or more
    (no normal across depth discontinuities). Returns (normals (H, W, 3) float64, normals_valid (H, W) bool);
    invalid normals are 0.
    """
    valid = valid.astype(bool)
    if smooth > 0:
        weight = valid.astype(np.float64)
        sums = box_sum(points * weight[..., None], smooth)
        counts = box_sum(weight, smooth)
        with np.errstate(invalid="ignore", divide="ignore"):
            points = np.where(valid[..., None], sums / np.maximum(counts, 1.0)[..., None], 0.0)
    s = step
    height, width = valid.shape
    normals = np.zeros_like(points)
    ok = np.zeros((height, width), dtype=bool)
    if height <= 2 * s or width <= 2 * s:
        return normals, ok
    centre = points[s:-s, s:-s]
    left, right = points[s:-s, :-2 * s], points[s:-s, 2 * s:]
    up, down = points[:-2 * s, s:-s], points[2 * s:, s:-s]
    inner_ok = valid[s:-s, s:-s] & valid[s:-s, :-2 * s] & valid[s:-s, 2 * s:] & valid[:-2 * s, s:-s] & valid[2 * s:, s:-s]
    z = centre[..., 2]
    for neighbour in (left, right, up, down):
        inner_ok &= np.abs(neighbour[..., 2] - z) < max_jump
    a, b = down - up, right - left
    n = np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                  a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                  a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)  # a × b
    norm = np.linalg.norm(n, axis=-1)
    inner_ok &= norm > 0
    n = n / np.where(norm > 0, norm, 1.0)[..., None]
    facing_away = np.einsum("hwc,hwc->hw", n, centre) > 0
    n[facing_away] *= -1.0
    n[~inner_ok] = 0.0
    normals[s:-s, s:-s] = n
    ok[s:-s, s:-s] = inner_ok
    return normals, ok


def normal_std(normals: np.ndarray, valid: np.ndarray, radius: int, min_fraction: float = 0.75) -> np.ndarray:
    """Standard deviation of unit normals in the (2r+1)² window around each pixel (H, W), NaN if undefined.

    σ² = mean‖n − n̄‖² = 1 − ‖n̄‖² over the window's valid normals. A pixel whose window has fewer than
    ``min_fraction`` valid normals (near holes and depth edges) gets NaN.
    """
    weight = valid.astype(np.float64)
    counts = box_sum(weight, radius)
    sums = box_sum(normals * weight[..., None], radius)
    area = (2 * radius + 1) ** 2
    enough = counts >= min_fraction * area
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / counts[..., None]
        variance = 1.0 - np.einsum("hwc,hwc->hw", mean, mean)
    sigma = np.sqrt(np.clip(variance, 0.0, None))
    sigma[~(enough & valid)] = np.nan
    return sigma
