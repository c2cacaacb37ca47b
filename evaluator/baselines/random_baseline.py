"""The random lower bound: suctions at random valid depth pixels, image normals, random scores.

The generator is seeded from (seed, scene, view, camera) so every view is reproducible on its own,
whatever the number of worker processes.
"""

from __future__ import annotations

import zlib

import numpy as np

from evaluator.baselines.depth_geometry import backproject, estimate_normals
from evaluator.baselines.rows import ROWS_PER_VIEW, make_rows
from evaluator.baselines.views import ViewImages


def view_rng(seed: int, scene_id: int, view: int, camera: str) -> np.random.Generator:
    """Independent, reproducible generator for one view."""
    return np.random.default_rng([seed, scene_id, view, zlib.crc32(camera.encode())])


def random_view(view: ViewImages, rng: np.random.Generator, rows: int = ROWS_PER_VIEW) -> np.ndarray:
    """Submission rows (N ≤ rows, 7) float32: random pixels with a valid depth and normal, uniform scores."""
    valid = view.depth > 0
    points = backproject(view.depth, view.intrinsics)
    normals, normals_ok = estimate_normals(points, valid)
    v, u = np.nonzero(normals_ok)
    pick = rng.choice(v.size, size=min(rows, v.size), replace=False) if v.size else np.zeros(0, dtype=np.int64)
    v, u = v[pick], u[pick]
    scores = rng.random(v.size)
    return make_rows(scores, normals[v, u], points[v, u])
