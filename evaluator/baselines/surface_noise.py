"""Surface-noise submissions: realistic, real-size rows for benches and tests, NOT a method.

Like the oracle it reads the hidden ground truth (object poses and dense clouds with normals), so it
only runs on the server side. It needs no images, so it works on ``--eval-only`` benchmarks, and it
is cheap (no scoring): about a millisecond per view, which makes full-size submissions (90 scenes ×
256 views × 1024 rows, ~0.66 GB as stored) practical. Per view:

1. draw :data:`SAMPLES_PER_OBJECT` dense points of every object (with replacement) and move them into the camera frame
   with the view's annotated pose; keep those facing the camera (normal · point < 0);
2. draw :data:`~evaluator.baselines.rows.ROWS_PER_VIEW` of them, move each point by Gaussian noise of
   :data:`POINT_NOISE` m per axis and tilt each normal by Gaussian noise of :data:`NORMAL_NOISE`
   (per component, then renormalised) — the suction directions;
3. give them uniform random scores, made distinct (:func:`~evaluator.baselines.rows.make_rows`).

A mix of good suctions (small noise on flat patches), poor ones and collisions results, so every step
of the evaluator does real work.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluator.baselines.random_baseline import view_rng
from evaluator.baselines.rows import ROWS_PER_VIEW, make_rows

#: dense points drawn per object and view before the facing test
SAMPLES_PER_OBJECT = 2048
#: metres, standard deviation of the point noise per axis (camera frame)
POINT_NOISE = 0.002
#: standard deviation of the noise added to each unit normal's components before renormalising
NORMAL_NOISE = 0.15


def load_dense_with_normals(data: Path, obj_id: int) -> tuple[np.ndarray, np.ndarray]:
    """(D,3) points and unit normals (object frame, float64) of ``dense_point_clouds/NNN.npz``."""
    with np.load(data / "dense_point_clouds" / f"{obj_id:03d}.npz") as z:
        if "normals" not in z.files:
            raise ValueError(f"dense_point_clouds/{obj_id:03d}.npz has no 'normals': surface-noise needs them")
        points = np.asarray(z["points"], dtype=np.float64)
        normals = np.asarray(z["normals"], dtype=np.float64)
    if normals.shape != points.shape:
        raise ValueError(f"dense_point_clouds/{obj_id:03d}.npz: normals {normals.shape} != points {points.shape}")
    return points, normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


class SurfaceNoiseScene:
    """One scene and camera; ``view_rows(view)`` gives that view's (N ≤ 1024, 7) float32 rows."""

    def __init__(self, data: str | Path, scene_id: int, camera: str, seed: int = 0,
                 rows: int = ROWS_PER_VIEW) -> None:
        from evaluator.dataset import Dataset

        self.data = Path(data)
        self.scene_id, self.camera, self.seed, self.rows = scene_id, camera, seed, rows
        gt = Dataset(self.data).load_scene(scene_id, camera)
        self.poses = np.asarray(gt.poses, dtype=np.float64)  # (V, n, 4, 4) object -> camera
        self.clouds = [load_dense_with_normals(self.data, obj_id) for obj_id in gt.obj_ids]

    def view_rows(self, view: int) -> np.ndarray:
        rng = view_rng(self.seed, self.scene_id, view, self.camera)
        points, normals = [], []
        for j, (dense, dense_normals) in enumerate(self.clouds):
            if dense.shape[0] == 0:
                continue
            # with replacement: drawing without it permutes the whole cloud (~100k points) every view
            idx = rng.integers(0, dense.shape[0], size=SAMPLES_PER_OBJECT)
            rot, trans = self.poses[view, j, :3, :3], self.poses[view, j, :3, 3]
            p = dense[idx] @ rot.T + trans
            n = dense_normals[idx] @ rot.T
            facing = np.einsum("nc,nc->n", n, p) < 0
            points.append(p[facing])
            normals.append(n[facing])
        if not points or sum(len(p) for p in points) == 0:
            return np.zeros((0, 7), dtype=np.float32)
        p, n = np.concatenate(points), np.concatenate(normals)
        pick = rng.choice(p.shape[0], size=min(self.rows, p.shape[0]), replace=False)
        p = p[pick] + rng.normal(0.0, POINT_NOISE, size=(pick.size, 3))
        n = n[pick] + rng.normal(0.0, NORMAL_NOISE, size=(pick.size, 3))
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return make_rows(rng.random(pick.size), n, p)
