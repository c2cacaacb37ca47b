"""The ground-truth oracle: an upper-bound sanity entry, NOT a method.

It reads the hidden ground truth (object poses, dense clouds with their normals), so it can only run on
the server side — the analogue of BOP's "ground truth as predictions" check. Per view and object:

1. sample dense points, move them into the camera frame; keep those facing the camera and agreeing with
   the depth image (visible); draw ``CANDIDATES_PER_OBJECT`` of them, true normals as directions;
2. compute the evaluator's wrench score and collision check (against all voxelised models and the table
   grid, cropped as in PROTOCOL §4.4) for all, and a cheap seal estimate (:func:`approximate_seal`);
3. pick up to ``SEALED_PER_OBJECT`` collision-free ones by wrench × estimate, at least the NMS distance
   apart (:func:`spread_best`), and score them exactly: score = seal · wrench from ``evaluator.seal`` /
   ``evaluator.wrench`` (0 if colliding).

Its AP shows the protocol's attainable ceiling on a dataset (well below 1 on curved, thin or spiky objects);
a real method far above it would point at a scoring bug.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluator.baselines.random_baseline import view_rng
from evaluator.baselines.rows import ROWS_PER_VIEW, make_rows
from evaluator.baselines.views import camera_folder, load_view_images
from evaluator.geometry import table_grid, transform_points
from evaluator.protocol import (
    COLLISION_BOX_MARGIN,
    NMS_DIST,
    SEAL_FIT_SCALE,
    SEAL_INSIDE_HEIGHT,
    SEAL_RADIUS,
    SEAL_RING_INNER,
    SEAL_RING_OUTER,
)

#: visible surface points sampled per object and view (wrench and collision are computed for all)
CANDIDATES_PER_OBJECT = 128
#: of those, the best by wrench × approximate seal among the collision-free ones, at least the NMS distance
#: apart, get the exact (costly) seal score and are written
SEALED_PER_OBJECT = 16
#: dense points per object and view tested for visibility (candidates are drawn from the visible ones)
VISIBILITY_SAMPLES = 8192
#: angular sectors of the rim ring that must all hold cloud points in the approximate seal
PROXY_SECTORS = 24
#: dense-cloud subsampling for the approximate seal
SPARSE_STRIDE = 4
#: metres; a dense point is visible when the depth image is within this of its depth
VISIBILITY_TOLERANCE = 0.004


def visible_mask(points: np.ndarray, normals: np.ndarray, depth: np.ndarray | None, intrinsics: np.ndarray | None,
                 tolerance: float = VISIBILITY_TOLERANCE) -> np.ndarray:
    """(N,) bool: camera-frame points (metres) facing the camera and consistent with the depth map (metres).

    Without a depth map (datasets without images) only the facing test applies.
    """
    facing = np.einsum("nc,nc->n", normals, points) < 0
    if depth is None or intrinsics is None:
        return facing
    height, width = depth.shape
    z = points[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.round(intrinsics[0, 0] * points[:, 0] / z + intrinsics[0, 2])
        v = np.round(intrinsics[1, 1] * points[:, 1] / z + intrinsics[1, 2])
    inside = (z > 0) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    seen = np.zeros(points.shape[0], dtype=bool)
    idx = np.nonzero(inside & facing)[0]
    measured = depth[v[idx].astype(np.int64), u[idx].astype(np.int64)]
    seen[idx] = (measured > 0) & (np.abs(measured - z[idx]) < tolerance)
    return seen


def crop_to_box(points: np.ndarray, reference: np.ndarray, margin: float = COLLISION_BOX_MARGIN) -> np.ndarray:
    """Points (metres) strictly inside the axis-aligned box of ``reference`` grown by ``margin`` (PROTOCOL §4.4)."""
    lo, hi = reference.min(axis=0) - margin, reference.max(axis=0) + margin
    keep = np.all((points > lo) & (points < hi), axis=1)
    return points[keep]


def approximate_seal(points: np.ndarray, normals: np.ndarray, cloud: np.ndarray, tree,
                     sectors: int = PROXY_SECTORS) -> np.ndarray:
    """Cheap seal estimate (N,) in [0, 1] for surface points with unit normals against their object's cloud.

    Same frame for all (any frame: it is rotation invariant), metres. Heights ``h = (q − p) · n`` of the cloud
    points ``q`` near the cup: 0 if a point inside the rim (r < 1 cm) is higher than 5 mm or if any of
    ``sectors`` equal angular sectors of the rim ring (0.9 < r < 1.1 cm) is empty (cup over an edge), else
    ``exp(−1e5 · var(h over the ring))`` — the protocol's fit term without its 72 bins and deformation.
    """
    out = np.zeros(points.shape[0])
    if points.shape[0] == 0:
        return out
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    tangent_a = np.cross(normals, helper)
    tangent_a /= np.linalg.norm(tangent_a, axis=1, keepdims=True)
    tangent_b = np.cross(normals, tangent_a)
    frames = np.stack([normals, tangent_a, tangent_b], axis=2)  # (N, 3, 3): columns n, a, b
    neighbours = tree.query_ball_point(points, SEAL_RING_OUTER * 1.5, return_sorted=False)
    for i, idx in enumerate(neighbours):
        local = (cloud[np.asarray(idx, dtype=np.int64)] - points[i]) @ frames[i]
        h, x, y = local[:, 0], local[:, 1], local[:, 2]
        r = np.hypot(x, y)
        if np.any((h > SEAL_INSIDE_HEIGHT) & (r < SEAL_RADIUS)):
            continue
        ring = (r > SEAL_RING_INNER) & (r < SEAL_RING_OUTER)
        sector = ((np.arctan2(y[ring], x[ring]) + np.pi) / (2 * np.pi) * sectors).astype(np.int64) % sectors
        if np.unique(sector).size < sectors:
            continue
        out[i] = np.exp(-SEAL_FIT_SCALE * float(np.var(h[ring])))
    return out


def spread_best(points: np.ndarray, priority: np.ndarray, count: int, spacing: float = NMS_DIST) -> np.ndarray:
    """Greedy pick of up to ``count`` indices by descending ``priority``, each ≥ ``spacing`` metres from
    the picked ones (so the protocol's NMS keeps them all); returned sorted."""
    chosen: list[int] = []
    for i in np.argsort(-priority, kind="stable"):
        if len(chosen) == count:
            break
        if not chosen or np.min(np.linalg.norm(points[chosen] - points[i], axis=1)) >= spacing:
            chosen.append(int(i))
    return np.sort(np.asarray(chosen, dtype=np.int64))


class OracleScene:
    """Per-scene state (ground truth, dense normals) of the oracle; ``view_rows(view)`` gives one view's rows."""

    def __init__(self, data: str | Path, scene_id: int, camera: str, seed: int = 0,
                 candidates_per_object: int = CANDIDATES_PER_OBJECT, sealed_per_object: int = SEALED_PER_OBJECT) -> None:
        from evaluator.dataset import Dataset

        self.data = Path(data)
        self.scene_id = scene_id
        self.camera = camera
        self.seed = seed
        self.candidates_per_object = candidates_per_object
        self.sealed_per_object = sealed_per_object
        self.gt = Dataset(self.data).load_scene(scene_id, camera)
        self.dense_normals = [self._dense_normals(obj_id, dense) for obj_id, dense in zip(self.gt.obj_ids, self.gt.dense)]
        self.table = table_grid()
        self.sparse_clouds = [self._sparse_cloud(dense) for dense in self.gt.dense]
        self.dense_centers = [dense.mean(axis=0) for dense in self.gt.dense]

    @staticmethod
    def _sparse_cloud(dense: np.ndarray) -> tuple[np.ndarray, object]:
        """Every ``SPARSE_STRIDE``-th dense point (object frame) and its KD-tree, for :func:`approximate_seal`."""
        from scipy.spatial import cKDTree

        sparse = np.ascontiguousarray(dense[::SPARSE_STRIDE])
        return sparse, cKDTree(sparse)

    def _dense_normals(self, obj_id: int, dense: np.ndarray) -> np.ndarray:
        """Unit outward normals (M,3), object frame, of the object's dense cloud (key ``normals``)."""
        with np.load(self.data / "dense_point_clouds" / f"{obj_id:03d}.npz") as archive:
            if "normals" not in archive.files:
                raise ValueError(f"dense_point_clouds/{obj_id:03d}.npz has no 'normals': the oracle needs them")
            normals = np.asarray(archive["normals"], dtype=np.float64)
        if normals.shape != dense.shape:
            raise ValueError(f"dense_point_clouds/{obj_id:03d}.npz: normals {normals.shape} != points {dense.shape}")
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)

    def _depth(self, view: int) -> tuple[np.ndarray | None, np.ndarray | None]:
        if not (camera_folder(self.data, self.scene_id, self.camera) / "depth").is_dir():
            return None, None
        images = load_view_images(self.data, self.scene_id, self.camera, view)
        return images.depth, images.intrinsics

    def view_rows(self, view: int) -> np.ndarray:
        """Rows (N ≤ 1024, 7) float32 for ``view``: visible GT points, true normals, score = seal·wrench·¬collision."""
        from evaluator.collision import collision_mask
        from evaluator.seal import seal_scores
        from evaluator.wrench import gravity_in_camera, wrench_scores

        rng = view_rng(self.seed, self.scene_id, view, self.camera)
        depth, intrinsics = self._depth(view)
        table_to_camera = self.gt.table_to_camera[view]
        gravity = gravity_in_camera(table_to_camera)
        poses = self.gt.poses[view]
        models = [transform_points(model, poses[i]) for i, model in enumerate(self.gt.models)]
        obstacles_all = np.concatenate(models + [transform_points(self.table, table_to_camera)], axis=0)
        per_object = min(self.sealed_per_object, ROWS_PER_VIEW // max(len(models), 1))
        scores, directions, points = [], [], []
        for i, dense in enumerate(self.gt.dense):
            pose = poses[i]
            rotation = np.asarray(pose[:3, :3], dtype=np.float64)
            subset = np.sort(rng.choice(dense.shape[0], size=min(VISIBILITY_SAMPLES, dense.shape[0]), replace=False))
            p_sub = transform_points(dense[subset], pose)
            n_sub = self.dense_normals[i][subset] @ rotation.T
            candidates = np.nonzero(visible_mask(p_sub, n_sub, depth, intrinsics))[0]
            if candidates.size == 0:
                continue
            pick = np.sort(rng.choice(candidates, size=min(self.candidates_per_object, candidates.size), replace=False))
            p, d = p_sub[pick], n_sub[pick]
            center = transform_points(self.dense_centers[i][None, :], pose)[0]
            wrench = np.nan_to_num(wrench_scores(p, d, center, gravity), nan=0.0)
            collided = collision_mask(p, d, crop_to_box(obstacles_all, models[i]))
            sparse, tree = self.sparse_clouds[i]
            proxy = approximate_seal(dense[subset[pick]], self.dense_normals[i][subset[pick]], sparse, tree)
            best = spread_best(p, np.where(collided, -1.0, wrench * proxy), per_object)
            p, d, wrench, collided = p[best], d[best], wrench[best], collided[best]
            seal = np.zeros(best.size)
            free = ~collided
            if free.any():
                seal[free] = seal_scores(p[free], d[free], transform_points(dense, pose))
            scores.append(np.where(collided, 0.0, np.nan_to_num(seal * wrench, nan=0.0)))
            directions.append(d)
            points.append(p)
        if not scores:
            return np.zeros((0, 7), dtype=np.float32)
        return make_rows(np.concatenate(scores), np.concatenate(directions), np.concatenate(points))
