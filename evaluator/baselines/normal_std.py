"""The paper's "Normal STD" heuristic baseline: suction where the surface normals vary least.

Uses only public inputs (depth, intrinsics, object mask). Steps: back-project the depth map; estimate
per-pixel normals; σ = standard deviation of the normals in a window about the cup's size; normalise by
the image's maximum σ; score = 1 − σ/σ_max on object pixels (the paper gives this method the objects'
bounding boxes; otherwise it would pick the flat table); best pixel per grid cell; top 1024 lifted to 3-D
with their normals as directions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaluator.baselines.depth_geometry import backproject, estimate_normals, normal_std
from evaluator.baselines.rows import ROWS_PER_VIEW, grid_best_pixels, make_rows, top_k_order
from evaluator.baselines.views import ViewImages
from evaluator.protocol import CUP_RADIUS


@dataclass(frozen=True)
class NormalStdParams:
    """Tuning of the Normal-STD baseline (pixels unless stated)."""

    window_radius_m: float = CUP_RADIUS  #: σ window half-size in metres at the objects' median depth
    min_radius: int = 2
    max_radius: int = 25
    grid_cell: int = 6  #: grid-sampling cell size (halved while it yields fewer than ``rows`` candidates)
    normal_step: int = 2  #: central-difference half-step for normals
    max_jump: float = 0.01  #: metres; no normal across larger depth steps
    smooth: int = 1  #: point-map smoothing radius before normals
    rows: int = ROWS_PER_VIEW


def window_radius(depth: np.ndarray, mask: np.ndarray, focal: float, params: NormalStdParams) -> int:
    """σ window half-size in pixels: ``window_radius_m`` at the median depth (metres) of the masked pixels."""
    z = depth[mask & (depth > 0)]
    if z.size == 0:
        return params.min_radius
    radius = int(round(focal * params.window_radius_m / float(np.median(z))))
    return int(np.clip(radius, params.min_radius, params.max_radius))


def score_map(view: ViewImages, params: NormalStdParams = NormalStdParams()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Normal-STD score (H, W) in [0, 1] (NaN off the objects or where σ is undefined), point map and normals.

    Point map and normals are (H, W, 3), camera frame, metres / unit vectors facing the camera.
    """
    valid = view.depth > 0
    points = backproject(view.depth, view.intrinsics)
    normals, normals_ok = estimate_normals(
        points, valid, step=params.normal_step, max_jump=params.max_jump, smooth=params.smooth
    )
    objects = view.label > 0
    radius = window_radius(view.depth, objects, float(view.intrinsics[0, 0]), params)
    sigma = normal_std(normals, normals_ok, radius)
    sigma[~objects] = np.nan
    finite = np.isfinite(sigma)
    if not finite.any():
        return sigma, points, normals
    top = float(sigma[finite].max())
    score = 1.0 - sigma / top if top > 0 else np.where(finite, 1.0, np.nan)
    return score, points, normals


def normal_std_view(view: ViewImages, params: NormalStdParams = NormalStdParams()) -> np.ndarray:
    """Submission rows (N ≤ params.rows, 7) float32 for one view; see :mod:`evaluator.baselines.rows`."""
    score, points, normals = score_map(view, params)
    cell = params.grid_cell
    v, u = grid_best_pixels(score, cell)
    while v.size < params.rows and cell > 1:  # small objects in the image: sample finer
        cell = max(1, cell // 2)
        v, u = grid_best_pixels(score, cell)
    values = score[v, u]
    pick = top_k_order(values, params.rows)
    v, u = v[pick], u[pick]
    return make_rows(values[pick], normals[v, u], points[v, u])
