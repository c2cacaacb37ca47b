"""The per-view and per-scene scoring pipeline (PROTOCOL.md §4): NMS → association → cap →
collision → seal → wrench → precision@k, with the details kept for breakdowns.

Per-object data (KD-trees over the dense clouds, voxelised models) live in the object frame and
are shared by every view; only the few candidate points near each kept suction are mapped into
the camera frame, with the official arithmetic, before the exact tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import kernels
from . import protocol as P
from .aggregate import metrics as _metrics
from .association import cap_sorted, cluster_spheres, nearest_object, nearest_object_clustered
from .collision import (CUP_BOUND_RADIUS, collision_batch, collisions_compiled, cup_bound_centers, cup_candidates,
                        table_axes)
from .dataset import SceneGT, table_points
from .exact import (center_of, center_rounding, margin_bound, near_threshold, official_center,
                    official_cloud, official_gravity, official_seal_at, official_wrench, quality_margin, recheck_enabled,
                    seal_rounding)
from .fma import fma
from .geometry import transform_points
from .nms import nms, order_by_score
from .precision import precision_at_k
from .seal import (CANDIDATE_RADIUS, frame_margins, pose_deviation, rim_heights, rim_heights_object, seal_frames,
                   seal_from_heights)
from .wrench import gravity_in_camera, wrench_scores

#: margin added to candidate searches done in the object frame (float32 poses are not exactly
#: orthonormal; 1e-4 m is orders of magnitude above that error)
_FRAME_MARGIN = 1e-4
#: pass-1 seal candidates cover the approach line from this far behind the suction point (m)
_BACK_REACH = 0.02
_TABLE_STEP = (P.TABLE_X[1] - P.TABLE_X[0]) / (P.TABLE_X[2] - 1)
_THRESHOLDS = np.asarray(P.THRESHOLDS)
_TABLE_AXES: list = []  # [(table array, its axes)], filled on first use


def _table_axes(table: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`evaluator.collision.table_axes` of the protocol's table grid, once per process."""
    if not _TABLE_AXES or _TABLE_AXES[0][0] is not table:
        _TABLE_AXES[:] = [(table, table_axes(table, (P.TABLE_X[2], P.TABLE_Y[2], P.TABLE_Z[2])))]
    return _TABLE_AXES[0][1]


#: views scored together by :func:`score_scene` (their rim profiles in one compiled call per object)
VIEW_BATCH = 64

#: outcome labels of a scored suction, best first (see :func:`classify_outcomes`; defined in protocol)
OUTCOMES = P.OUTCOMES


def classify_outcomes(seal: np.ndarray, wrench: np.ndarray, collision: np.ndarray,
                      threshold: float = P.THRESHOLDS[0]) -> np.ndarray:
    """Outcome label of each scored suction, (K,) str: ``collided``; else ``seal_failed``
    (seal ≤ 0); else ``wrench_failed`` (wrench not > 0, NaN included); else ``success`` when
    seal × wrench ≥ ``threshold`` (default the loosest protocol threshold), else ``below_threshold``."""
    seal = np.asarray(seal, dtype=np.float64)
    wrench = np.asarray(wrench, dtype=np.float64)
    collision = np.asarray(collision, dtype=bool)
    with np.errstate(invalid="ignore"):
        ok = seal * wrench >= threshold
        conds = [collision, ~(seal > 0), ~(wrench > 0), ok]
    success, below, wrench_failed, seal_failed, collided = P.OUTCOMES
    return np.select(conds, [collided, seal_failed, wrench_failed, success], default=below)


@dataclass
class ViewDetail:
    """Outcome of one view.

    ``rows`` (K,7) the kept suctions (objects in XML order, each object's rows in its top-10
    order), ``obj_index`` (K,) XML position of each row's object, ``seal``/``wrench`` (K,)
    (0 for collided rows), ``collision`` (K,) bool, ``precision`` (50,4). ``nms`` (M,7) the NMS
    survivors in score order, only when requested. ``rechecked`` how many rows lay on a knife
    edge and were recomputed in the official order (PROTOCOL §7).
    """

    view: int
    n_rows: int
    rows: np.ndarray
    obj_index: np.ndarray
    seal: np.ndarray
    wrench: np.ndarray
    collision: np.ndarray
    precision: np.ndarray
    n_survivors: int = 0
    nms: np.ndarray | None = None
    rechecked: int = 0

    @property
    def quality(self) -> np.ndarray:
        return self.seal * self.wrench

    def ranked(self) -> np.ndarray:
        """Indices of ``rows`` in the order precision@k ranks them (score descending, stable)."""
        return order_by_score(self.rows[:, P.COL_SCORE])

    def outcomes(self) -> np.ndarray:
        """:func:`classify_outcomes` of every kept row (in ``rows`` order)."""
        return classify_outcomes(self.seal, self.wrench, self.collision)


def _empty_detail(view: int, n_rows: int, keep_nms: bool) -> ViewDetail:
    z = np.zeros(0)
    return ViewDetail(view, n_rows, np.zeros((0, 7)), np.zeros(0, np.int64), z, z, np.zeros(0, bool),
                      np.zeros((P.TOP_K, len(P.THRESHOLDS))), 0, np.zeros((0, 7)) if keep_nms else None)


def homo_product(h: np.ndarray, T3: np.ndarray) -> np.ndarray:
    """``h @ T3`` for homogeneous rows ``h`` (M,4) and pose blocks ``T3`` (…,4,3) (broadcast over
    leading axes), float64, each entry the FMA chain over the four terms in order — the
    reference machine's product and the compiled ``homo_product``, whatever the host's BLAS."""
    h = np.asarray(h, dtype=np.float64)
    T3 = np.asarray(T3, dtype=np.float64)
    acc = h[..., :, 0:1] * T3[..., 0:1, :]
    for k in range(1, 4):
        acc = fma(h[..., :, k : k + 1], T3[..., k : k + 1, :], acc)
    return acc


def _table_candidates(centers_cam: np.ndarray, camera_to_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Table-grid points (indices in :func:`geometry.table_grid` order) near each cup's bounding
    sphere, with the suction each belongs to. The grid is regular in the table frame, so a fixed
    index window around each centre replaces a search structure."""
    K = centers_cam.shape[0]
    empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if K == 0:
        return empty
    c = centers_cam @ camera_to_table[:3, :3].T + camera_to_table[:3, 3]
    r = CUP_BOUND_RADIUS + _FRAME_MARGIN
    lo_z, hi_z = P.TABLE_Z[3], P.TABLE_Z[1] + P.TABLE_Z[3]
    nx, ny, nz = P.TABLE_X[2], P.TABLE_Y[2], P.TABLE_Z[2]
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(c), axis=1) & (c[:, 2] - r <= hi_z) & (c[:, 2] + r >= lo_z)
    if not ok.any():
        return empty
    c = np.where(ok[:, None], c, 0.0)
    ix0 = np.floor((c[:, 0] - r - P.TABLE_X[3]) / _TABLE_STEP).astype(np.int64) - 1
    iy0 = np.floor((c[:, 1] - r - P.TABLE_Y[3]) / _TABLE_STEP).astype(np.int64) - 1
    w = int(np.ceil(2 * r / _TABLE_STEP)) + 3
    a = np.arange(w)
    ix = ix0[:, None, None, None] + a[None, :, None, None]
    iy = iy0[:, None, None, None] + a[None, None, :, None]
    iz = np.arange(nz)[None, None, None, :]
    valid = ok[:, None, None, None] & (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    flat = (ix * ny + iy) * nz + iz
    owner = np.broadcast_to(np.arange(K)[:, None, None, None], flat.shape)
    valid = np.broadcast_to(valid, flat.shape)
    return flat[valid], owner[valid]


@dataclass
class _ViewScene:
    """The models of one view in the camera frame, shared by the steps of :func:`score_view`:
    ``points`` (M,3) every object's model concatenated in XML order, object ``o`` being
    ``points[starts[o]:starts[o+1]]`` (``labels`` (M,) its position), and their boxes."""

    points: np.ndarray
    labels: np.ndarray
    starts: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    _tree: cKDTree | None = None
    _spheres: tuple[np.ndarray, np.ndarray] | None = None

    @classmethod
    def of(cls, plan: _ScenePlan, poses: np.ndarray, kernel=None) -> _ViewScene:
        """The view's models: each object's homogeneous model (from ``plan``) times its pose
        ``poses[i]`` ((n,4,3): the first three columns of each float32 pose's transpose, as
        float64: :attr:`_ScenePlan.poses_t3`), the official way (:func:`geometry.transform_points`:
        the product's three columns are those of ``[P, 1] @ T.T``), written into one array; the
        boxes with the compiled ``kernel`` when given."""
        starts = plan.starts
        points = np.empty((int(starts[-1]), 3))
        # h @ T as the reference machine's product rounds it (FMA chains; never the host's BLAS)
        for h, T, a, b in zip(plan.homo, poses, plan.bounds, plan.bounds[1:]):
            if kernel is not None:
                kernel.homo_product(h, np.ascontiguousarray(T), points[a:b])
            else:
                points[a:b] = homo_product(h, T)
        if kernel is not None:  # one pass over the points, empty objects included
            lo, hi = np.empty((plan.n_obj, 3)), np.empty((plan.n_obj, 3))
            kernel.segment_boxes(points, starts, lo, hi)
        elif plan.all_nonempty:  # one reduction over every object's segment
            lo = np.minimum.reduceat(points, starts[:-1], axis=0)
            hi = np.maximum.reduceat(points, starts[:-1], axis=0)
        else:  # an object without model points gets an empty (inverted) box
            models = [points[a:b] for a, b in zip(plan.bounds, plan.bounds[1:])]
            lo = np.array([m.min(axis=0) if len(m) else np.full(3, np.inf) for m in models]).reshape(-1, 3)
            hi = np.array([m.max(axis=0) if len(m) else np.full(3, -np.inf) for m in models]).reshape(-1, 3)
        return cls(points, plan.labels, starts, lo, hi)

    def tree(self) -> cKDTree:
        """A KD-tree over ``points`` (the numpy path's association and collision share it)."""
        if self._tree is None:
            self._tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)  # cheap build
        return self._tree

    def spheres(self, kernel, clusters: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Bounding spheres of the model clusters and of the objects (the compiled association
        and collision share them), :func:`evaluator.association.cluster_spheres`."""
        if self._spheres is None:
            self._spheres = cluster_spheres(kernel, self.points, *clusters)
        return self._spheres


class _ScenePlan:
    """What :func:`score_view` needs of a scene that does not depend on the view, computed once
    per scene (on first use, kept on the :class:`SceneGT`; rebuilt if its poses or objects are
    replaced): each object's model as homogeneous (M,4) float64 rows, the segments ``starts``
    (n+1,) and ``labels`` (M,) of the concatenated models, the concatenated model clusters
    (``cluster_order``/``cluster_offsets``, shifted to those segments), ``camera_to_table``
    (V,4,4) and ``pose_inv`` (V,n,4,4) float64 — batched inverses, the same values as one
    ``np.linalg.inv`` call per matrix — and, lazily, the wrench centres of float64 clouds."""

    def __init__(self, gt: SceneGT) -> None:
        objs = gt.objects
        # the arrays and objects themselves (not their ids: a freed array's id can be reused)
        self.key = (gt.poses, gt.table_to_camera, tuple(objs))
        self.homo = []
        for o in objs:
            m = np.asarray(o.model, dtype=np.float64)
            h = np.empty((m.shape[0], 4), dtype=np.float64)
            h[:, :3] = m
            h[:, 3] = 1.0
            self.homo.append(h)
        sizes = [h.shape[0] for h in self.homo]
        self.starts = np.cumsum([0] + sizes)
        self.bounds = self.starts.tolist()
        #: (V,n,4,4) the poses as float64 (the same values)
        self.poses64 = poses64 = gt.poses.astype(np.float64)
        #: (V,n,4,3) float64: the first three columns of each pose's transpose (see _ViewScene.of)
        self.poses_t3 = np.ascontiguousarray(np.swapaxes(poses64, -1, -2)[..., :3])
        self.all_nonempty = bool(len(sizes) and min(sizes) > 0)
        self.labels = np.repeat(np.arange(len(sizes)), sizes)
        self.n_obj = len(objs)
        self._clusters: tuple[np.ndarray, np.ndarray] | None = None
        self.camera_to_table = np.linalg.inv(gt.table_to_camera)
        self.pose_inv = np.linalg.inv(poses64) if poses64.size else poses64
        self.float32 = [o.float32_cloud for o in objs]
        self._centers: dict[int, np.ndarray] = {}
        self.table_to_camera = gt.table_to_camera
        #: (V,n) :func:`evaluator.seal.pose_deviation` of every pose (batched: the same values)
        self.pose_eps = pose_deviation(gt.poses.reshape(-1, 4, 4)).reshape(gt.poses.shape[:2])
        self._gravity: dict[int, np.ndarray] = {}

    def clusters(self, gt: SceneGT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every object's model clusters (:attr:`ObjectGT.model_clusters`) as one set over the
        concatenated models: ``order`` (M,), ``offsets`` (C+1,) and ``groups`` (n+1,), object
        ``o``'s clusters being ``groups[o]:groups[o+1]``; int64, C-contiguous."""
        if self._clusters is None:
            clusters = [o.model_clusters for o in gt.objects]
            order = np.concatenate([c[0] + s for c, s in zip(clusters, self.starts)])
            offsets = np.concatenate([[0]] + [c[1][1:] + s for c, s in zip(clusters, self.starts)])
            groups = np.cumsum([0] + [len(c[1]) - 1 for c in clusters])
            self._clusters = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (order, offsets, groups))
        return self._clusters

    def gravity(self, view: int) -> np.ndarray:
        """:func:`evaluator.wrench.gravity_in_camera` of a view (3,), computed on first use."""
        g = self._gravity.get(view)
        if g is None:
            g = self._gravity[view] = gravity_in_camera(self.table_to_camera[view])
        return g

    def center(self, gt: SceneGT, obj: int, view: int) -> np.ndarray:
        """Wrench centre (3,) of a float64-cloud object in a view: its object-frame mean through
        the pose, as :func:`geometry.transform_points` computes it; every view's at once on
        first use (one stacked product, the same values as one call per view)."""
        c = self._centers.get(obj)
        if c is None:
            homo = np.empty((1, 4), dtype=np.float64)
            homo[0, :3] = gt.objects[obj].dense_mean
            homo[0, 3] = 1.0
            T3 = np.swapaxes(gt.poses[:, obj].astype(np.float64), 1, 2)[:, :, :3]  # (V,4,3)
            c = homo_product(homo, T3)[:, 0, :]
            self._centers[obj] = c
        return c[view]


def _same(a: tuple, b: tuple) -> bool:
    """The plan's key still describes the scene: the same pose arrays and the same objects."""
    return a[0] is b[0] and a[1] is b[1] and len(a[2]) == len(b[2]) and all(x is y for x, y in zip(a[2], b[2]))


def _plan(gt: SceneGT) -> _ScenePlan:
    plan = getattr(gt, "_plan", None)
    if plan is None or not _same(plan.key, (gt.poses, gt.table_to_camera, tuple(gt.objects))):
        plan = _ScenePlan(gt)
        gt._plan = plan
    return plan


def score_view(suctions: np.ndarray, gt: SceneGT, view: int, *, keep_nms: bool = False) -> ViewDetail:
    """Score one view's suctions (N,≥7): score, direction, point (camera frame, metres)."""
    return _score_views(gt, [(view, suctions)], keep_nms)[0]


def _score_views(gt: SceneGT, batch: Sequence[tuple[int, np.ndarray]], keep_nms: bool) -> list[ViewDetail]:
    """Score several views of a scene, ``batch`` = (view, suctions) pairs: each view up to its
    rim profiles (:func:`_until_rims`), then every view's rim profiles object by object in one
    compiled call per object (:func:`_rim_profiles_batch`: neighbouring suctions of all the views
    together, the object's points then read once from memory), then each view's seal, knife-edge
    re-check and precision (:func:`_finish`). Each view's result is what scoring it alone gives."""
    plan = _plan(gt)
    kernel = kernels.active()
    staged = [_until_rims(suctions, gt, plan, kernel, view, keep_nms) for view, suctions in batch]
    pending = [s for s in staged if isinstance(s, _PendingView) and s.rows.size]
    if pending:
        if kernel is not None:
            _rim_profiles_batch(kernel, gt, plan, pending)
        else:
            for pv in pending:
                pv.heights, pv.failed, pv.frame_ok = _rim_profiles_numpy(gt, gt.poses[pv.view], pv.lines, pv.p_act,
                                                                         pv.d_act)
    return [_finish(gt, s) if isinstance(s, _PendingView) else s for s in staged]


@dataclass
class _PendingView:
    """A view scored up to its rim profiles (see :func:`_score_views`): its kept rows and
    collisions, and for the non-colliding rows (``rows``, positions among the kept ones; camera
    frame ``p_act``/``d_act``) their wrench, centres (``centers``, ``center_err`` their rounding
    bound) and lines in each object's frame (``lines``); ``heights``/``failed``/``frame_ok`` are
    filled by the rim-profile step."""

    view: int
    n_rows: int
    kept: np.ndarray
    kept_obj: np.ndarray
    collision: np.ndarray
    surv: np.ndarray
    keep_nms: bool
    T_tc: np.ndarray
    rows: np.ndarray
    p_act: np.ndarray
    d_act: np.ndarray
    wrench: np.ndarray
    centers: np.ndarray
    center_err: np.ndarray
    lines: list
    heights: np.ndarray | None = None
    failed: np.ndarray | None = None
    frame_ok: np.ndarray | None = None


def _until_rims(suctions: np.ndarray, gt: SceneGT, plan: _ScenePlan, kernel, view: int,
                keep_nms: bool) -> ViewDetail | _PendingView:
    """§4.1–§4.4 and §4.6 of one view, and the lines its seal needs (a :class:`_PendingView`), or
    its final :class:`ViewDetail` when no seal is needed (no rows, no models)."""
    arr = np.asarray(suctions)
    if arr.ndim != 2 or (arr.shape[0] > 0 and arr.shape[1] < P.MIN_COLUMNS):
        raise ValueError(f"view {view}: expected an (N, >=7) array, got shape {arr.shape}")
    n_rows = arr.shape[0]
    if n_rows == 0:
        return _empty_detail(view, 0, keep_nms)
    rows = arr[:, : P.MIN_COLUMNS].astype(np.float64)
    rows = rows[order_by_score(rows[:, P.COL_SCORE])]
    surv = rows[nms(rows)]  # §4.1

    scene = _ViewScene.of(plan, plan.poses_t3[view], kernel)
    if scene.points.shape[0] == 0:
        return _empty_detail(view, n_rows, keep_nms)
    obj_of = _associate(kernel, gt, plan, surv[:, P.COL_POINT], scene)  # §4.2
    kept_idx = cap_sorted(obj_of, plan.n_obj)  # §4.3 (survivors are in score order)
    kept = surv[kept_idx]
    kept_obj = obj_of[kept_idx]
    pts, dirs = kept[:, P.COL_POINT], kept[:, P.COL_DIR]
    T_tc = gt.table_to_camera[view]
    collision = _collide(kernel, gt, plan, pts, dirs, kept_obj, scene, T_tc, plan.camera_to_table[view])  # §4.4
    # §4.6 wrench and the lines §4.5 needs, for the rows that do not collide
    return _lines_and_wrench(gt, plan, view, n_rows, kept, kept_obj, collision, surv, keep_nms, T_tc)


def _finish(gt: SceneGT, pv: _PendingView) -> ViewDetail:
    """§4.5 seal from the view's rim profiles, the knife-edge re-check (§7) and §4.7 precision."""
    seal, wrench, rechecked = _seal_and_recheck(gt, pv)
    with np.errstate(invalid="ignore"):
        quality = seal * wrench
    precision = precision_at_k(pv.kept[:, P.COL_SCORE], quality)  # §4.7
    return ViewDetail(pv.view, pv.n_rows, pv.kept, pv.kept_obj, seal, wrench, pv.collision, precision,
                      int(pv.surv.shape[0]), pv.surv if pv.keep_nms else None, rechecked)


def _associate(kernel, gt: SceneGT, plan: _ScenePlan, points: np.ndarray, scene: _ViewScene) -> np.ndarray:
    """Nearest object of each suction point (§4.2): the compiled search over each object's cached
    model clusters, else the view's KD-tree. Same answer, ties included."""
    if kernel is not None and np.isfinite(points).all():
        clusters = plan.clusters(gt)
        return nearest_object_clustered(kernel, points, scene.points, scene.labels, *clusters,
                                        spheres=scene.spheres(kernel, clusters))
    return nearest_object(points, scene.points, scene.labels, scene.tree())


def _collide(kernel, gt: SceneGT, plan: _ScenePlan, pts: np.ndarray, dirs: np.ndarray, kept_obj: np.ndarray,
             scene: _ViewScene, T_tc: np.ndarray, T_ct: np.ndarray) -> np.ndarray:
    """Collision flag of each kept suction (§4.4) against the models (camera frame) and the table
    grid, both cropped to the assigned object's box ± margin. ``T_ct`` the inverse of ``T_tc``."""
    lo, hi = scene.box_lo - P.COLLISION_BOX_MARGIN, scene.box_hi + P.COLLISION_BOX_MARGIN
    table = table_points()
    if kernel is not None:
        window = (P.TABLE_X[3], P.TABLE_Y[3], _TABLE_STEP, P.TABLE_Z[3], P.TABLE_Z[1] + P.TABLE_Z[3])
        clusters = plan.clusters(gt)
        return collisions_compiled(kernel, pts, dirs, lo[kept_obj], hi[kept_obj], scene.points, clusters,
                                   scene.spheres(kernel, clusters), _table_axes(table), window, T_ct, T_tc)
    centers = cup_bound_centers(pts, dirs)
    m_idx, m_own = cup_candidates(scene.tree(), centers)
    t_idx, t_own = _table_candidates(centers, T_ct)
    cand = np.concatenate([scene.points[m_idx], transform_points(table[t_idx], T_tc)])
    owner = np.concatenate([m_own, t_own])
    box = kept_obj[owner]
    inbox = np.all((cand > lo[box]) & (cand < hi[box]), axis=1)
    return collision_batch(pts, dirs, cand[inbox], owner[inbox])


def _lines_and_wrench(gt: SceneGT, plan: _ScenePlan, view: int, n_rows: int, kept: np.ndarray,
                      kept_obj: np.ndarray, collision: np.ndarray, surv: np.ndarray, keep_nms: bool,
                      T_tc: np.ndarray) -> _PendingView:
    """Wrench (§4.6) of the kept rows that do not collide, and their lines in each object's frame
    for the seal (§4.5): a :class:`_PendingView`.

    The wrench centre is the official one (mean of the transformed cloud) for float32 clouds and
    the transform of the object-frame mean for float64 clouds (its rounding bound kept for the
    knife-edge re-check)."""
    pts, dirs = kept[:, P.COL_POINT], kept[:, P.COL_DIR]
    K = pts.shape[0]
    wrench = np.zeros(K)
    rows = np.flatnonzero(~collision)
    n = rows.size
    centers = np.empty((n, 3))
    center_err = np.zeros(n)
    lines: list[_ObjectLines] = []
    p_act, d_act = pts[rows], dirs[rows]
    pv = _PendingView(view, n_rows, kept, kept_obj, collision, surv, keep_nms, T_tc, rows, p_act, d_act, wrench,
                      centers, center_err, lines)
    if n == 0:
        return pv
    poses = gt.poses[view]
    invs = plan.pose_inv[view]
    ko = kept_obj[rows]
    # kept rows come object by object: one run per object, its bounds from where the label changes
    cuts = (np.flatnonzero(ko[1:] != ko[:-1]) + 1).tolist()
    u_all = np.empty((n, 3))
    for a, b in zip([0] + cuts, cuts + [n]):
        o = int(ko[a])
        r_o = rows[a:b]
        inv = invs[o]
        at_o = slice(a, b)
        if plan.float32[o]:  # float32 rounding is far above any margin: always the official centre
            centers[at_o] = official_center(gt.objects[o].stored, poses[o])
        else:
            obj = gt.objects[o]
            centers[at_o] = plan.center(gt, o, view)
            center_err[at_o] = center_rounding(_coordinate_scale(obj, poses[o]), obj.stored.shape[0])
        R_T = inv[:3, :3].T
        u_all[at_o] = dirs[r_o] @ R_T
        lines.append(_ObjectLines(o, at_o, pts[r_o] @ R_T + inv[:3, 3], u_all[at_o]))
    with np.errstate(invalid="ignore", divide="ignore"):
        u_all /= np.sqrt(np.add.reduce(u_all * u_all, axis=1, keepdims=True))  # unit, as norm(axis=1) does it
    wrench[rows] = wrench_scores(p_act, d_act, centers, plan.gravity(view))
    return pv


def _seal_and_recheck(gt: SceneGT, pv: _PendingView) -> tuple[np.ndarray, np.ndarray, int]:
    """Seal (§4.5) of the view's non-colliding rows from their rim profiles (0 elsewhere), its
    wrench, and how many rows the knife-edge re-check recomputed: rows whose quality lies within
    :func:`evaluator.exact.quality_margin` of a threshold are recomputed in the official order
    (:func:`_recheck_knife_edges`)."""
    K = pv.kept.shape[0]
    seal, wrench, rows = np.zeros(K), pv.wrench, pv.rows
    if rows.size == 0:
        return seal, wrench, 0
    heights, failed, frame_ok = pv.heights, pv.failed, pv.frame_ok
    seal_act = seal_from_heights(heights, failed, frame_ok)
    seal[rows] = seal_act
    if not recheck_enabled():
        return seal, wrench, 0
    good = frame_ok & ~failed  # a failed or degenerate suction scores 0 in both orders
    wrench_act = wrench[rows]
    centers, center_err, p_act = pv.centers, pv.center_err, pv.p_act
    with np.errstate(invalid="ignore"):
        quality = seal_act * wrench_act
        scored = np.flatnonzero(good & (quality > 0))  # complete rim profiles, finite wrench
        if scored.size == 0:
            return seal, wrench, 0
        # one bound for the whole view (≥ every row's margin) rules most views out at once; the
        # rows' own margins are computed only for the rows it cannot rule out
        gaps = np.abs(np.subtract.outer(quality[scored], _THRESHOLDS)).min(axis=1)
        rel = centers[scored] - p_act[scored]
        dist = np.sqrt((rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]) + rel[:, 2] * rel[:, 2])
        bound = margin_bound(heights[scored], dist, center_err[scored])
        keep = gaps <= bound
        if not keep.any():
            return seal, wrench, 0
        cand = scored[keep]
        margin = quality_margin(seal_act[cand], wrench_act[cand], dist[keep], center_err[cand],
                                seal_rounding(heights[cand], seal_act[cand]))
        edge = cand[near_threshold(quality[cand], margin)]
    if edge.size:
        pts, dirs = pv.kept[:, P.COL_POINT], pv.kept[:, P.COL_DIR]
        _recheck_knife_edges(gt, gt.poses[pv.view], pv.T_tc, rows[edge], pts, dirs, pv.kept_obj, seal, wrench)
    return seal, wrench, int(edge.size)


def _recheck_knife_edges(gt: SceneGT, poses: np.ndarray, T_tc: np.ndarray, rows: np.ndarray, pts: np.ndarray,
                         dirs: np.ndarray, kept_obj: np.ndarray, seal: np.ndarray, wrench: np.ndarray) -> None:
    """Recompute seal and wrench of the kept ``rows`` (knife edges) in the official order, in
    place: each object's whole stored cloud transformed as the official code does it (stored
    dtype), its centre the column mean of that cloud, gravity in the pose files' dtype, the seal
    from the official local coordinates and ``lstsq`` fit (:mod:`evaluator.exact`)."""
    gravity = official_gravity(T_tc)
    clouds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for r in rows:
        o = int(kept_obj[r])
        if o not in clouds:
            cloud = official_cloud(gt.objects[o].stored, poses[o])
            clouds[o] = (cloud, center_of(cloud))
        cloud, center = clouds[o]
        seal[r] = official_seal_at(pts[r], dirs[r], cloud)
        wrench[r] = official_wrench(pts[r], dirs[r], center, gravity)


def _coordinate_scale(obj, pose: np.ndarray) -> float:
    """Bound (m) on the camera-frame coordinates of an object's dense points: ‖t‖ + ‖R‖·(‖mean‖ +
    radius), ‖R‖ ≤ 1.001 for a float32 rotation."""
    t = pose[:3, 3].tolist()
    m = obj.dense_mean.tolist()
    return math.hypot(*t) + 1.001 * (math.hypot(*m) + obj.dense_radius)


@dataclass
class _ObjectLines:
    """The active suctions of one object: their positions ``at`` among the active rows (one
    slice: rows come object by object) and their lines in the object frame (``points`` (k,3)
    metres, ``dirs`` (k,3) unit)."""

    obj: int
    at: slice
    points: np.ndarray
    dirs: np.ndarray


#: suction points are grouped into cubes of this edge (m, object frame) before the batched rim
#: profiles, so that neighbouring suctions of different views run one after the other
_RIM_ORDER_CELL = 0.008


def _rim_profiles_batch(kernel, gt: SceneGT, plan: _ScenePlan, views: list[_PendingView]) -> None:
    """:func:`evaluator.seal.rim_heights` of the non-colliding rows of several views, with the
    compiled kernel, written into each :class:`_PendingView`: every view's rows concatenated, then
    one kernel call per object over all its suctions (each with its view's pose and pre-selection
    margins — from that pose's deviation from orthonormal, :attr:`_ScenePlan.pose_eps`), in order
    of their cube of :data:`_RIM_ORDER_CELL` in the object frame. Each suction's profile is
    independent of the others, so the values are those of one call per view and object."""
    p_cam = np.concatenate([pv.p_act for pv in views])
    d_cam = np.concatenate([pv.d_act for pv in views])
    p_obj = np.concatenate([ln.points for pv in views for ln in pv.lines])
    u_obj = np.concatenate([ln.dirs for pv in views for ln in pv.lines])
    segs = [(pv.view, ln.obj, ln.at.stop - ln.at.start) for pv in views for ln in pv.lines]
    seg_view = np.array([s[0] for s in segs])
    seg_obj = np.array([s[1] for s in segs])
    counts = np.array([s[2] for s in segs])
    starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
    indexes = {o: gt.objects[o].dense_index for o in set(seg_obj.tolist())}  # built on first use: only those needed
    margins = np.repeat(frame_margins(plan.pose_eps[seg_view, seg_obj], p_obj, starts,
                                      np.array([indexes[o].center for o in seg_obj.tolist()]),
                                      [indexes[o].radius for o in seg_obj.tolist()]), counts)
    obj = np.repeat(seg_obj, counts)
    poses = plan.poses64[np.repeat(seg_view, counts), obj]
    F = seal_frames(d_cam)
    frame_ok = np.isfinite(F).all(axis=(1, 2))
    # by object, then by cube of the suction point (non-finite points anywhere: they are skipped)
    cube = np.floor(np.nan_to_num(p_obj, nan=0.0, posinf=0.0, neginf=0.0) / _RIM_ORDER_CELL)
    cube = np.clip(cube, -(2**20), 2**20 - 1).astype(np.int64) + 2**20
    order = np.lexsort((cube[:, 2], cube[:, 1], cube[:, 0], obj))
    obj_s = obj[order]
    cuts = (np.flatnonzero(obj_s[1:] != obj_s[:-1]) + 1).tolist()
    N = p_cam.shape[0]
    heights = np.full((N, P.SEAL_BINS), -np.inf)
    failed = np.zeros(N, dtype=np.uint8)  # written through rim_heights_object's bool view
    P_s, F_s, po_s, uo_s, T_s, m_s = (a[order] for a in (p_cam, F, p_obj, u_obj, poses, margins))
    for a, b in zip([0] + cuts, cuts + [N]):
        o = int(obj_s[a])
        m = m_s[a:b]
        rim_heights_object(indexes[o], T_s[a:b], P_s[a:b], F_s[a:b], po_s[a:b], uo_s[a:b], kernel,
                           rho=P.SEAL_RING_OUTER + m, ring_min=P.SEAL_RING_INNER - m, above=P.SEAL_INSIDE_HEIGHT - m,
                           margin=m, heights=heights[a:b], failed=failed[a:b],
                           float32=gt.objects[o].float32_cloud)
    h_all, f_all = np.empty_like(heights), np.empty(N, dtype=bool)
    h_all[order], f_all[order] = heights, failed.view(bool)
    at = 0
    for pv in views:
        n = pv.rows.size
        pv.heights, pv.failed, pv.frame_ok = h_all[at:at + n], f_all[at:at + n], frame_ok[at:at + n]
        at += n


def _rim_profiles_numpy(gt: SceneGT, poses: np.ndarray, lines: list[_ObjectLines], pts: np.ndarray,
                        dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`evaluator.seal.rim_heights` of the active suctions with numpy: candidates pooled
    over the objects and tested at once. Pass 1 covers each approach line from ``-_BACK_REACH``
    behind the suction point forwards; pass 2 the rest, only for the suctions whose rim profile is
    incomplete or could be topped from further back. Points well inside the ring and not high
    inside the cup cannot affect the test and are skipped."""
    ring_min, above = P.SEAL_RING_INNER - _FRAME_MARGIN, P.SEAL_INSIDE_HEIGHT - _FRAME_MARGIN
    rho = CANDIDATE_RADIUS + _FRAME_MARGIN
    positions = np.arange(pts.shape[0])

    def gather(t_min=None, t_max=None, select=None):
        clouds, owners = [], []
        for ln in lines:
            own_rows, p_o, u_o = positions[ln.at], ln.points, ln.dirs
            if select is not None:
                keep = select[ln.at]
                own_rows, p_o, u_o = own_rows[keep], p_o[keep], u_o[keep]
                if own_rows.size == 0:
                    continue
            index = gt.objects[ln.obj].dense_index
            idx, own = index.near_lines(p_o, u_o, rho, t_min=t_min, t_max=t_max, ring_min=ring_min, above=above)
            clouds.append(index.transform(idx, poses[ln.obj], float32=gt.objects[ln.obj].float32_cloud))
            owners.append(own_rows[own])
        if not clouds:
            return np.zeros((0, 3)), np.zeros(0, np.int64)
        return np.concatenate(clouds), np.concatenate(owners)

    cloud, owner = gather(t_min=-_BACK_REACH)
    heights, failed, frame_ok = rim_heights(pts, dirs, cloud, owner)
    floor = -_BACK_REACH + _FRAME_MARGIN - P.SEAL_Z_OFFSET
    redo = frame_ok & ~failed & ~(heights.min(axis=1) >= floor)
    if redo.any():
        cloud, owner = gather(t_max=-_BACK_REACH, select=redo)
        h2, f2, _ = rim_heights(pts, dirs, cloud, owner)
        heights = np.maximum(heights, h2)
        failed |= f2
    return heights, failed, frame_ok


@dataclass
class SceneResult:
    """Scores of one scene: ``res`` (V,50,4) P@k per view, and every view's details."""

    scene_id: int
    camera: str
    obj_ids: list[int]
    res: np.ndarray
    views: list[ViewDetail] = field(default_factory=list)

    def metrics(self) -> dict[str, float]:
        return _metrics(self.res)

    def failures(self) -> dict[str, int]:
        """Outcome counts of the ranked slots among the top 50 of every view (see
        :func:`classify_outcomes`); ``missing`` counts slots with no kept suction."""
        out = {name: 0 for name in OUTCOMES}
        out[P.NO_SUCTION] = 0
        for v in self.views:
            r = v.ranked()[: P.TOP_K]
            labels, counts = np.unique(v.outcomes()[r], return_counts=True)
            for label, n in zip(labels, counts):
                out[str(label)] += int(n)
            out[P.NO_SUCTION] += P.TOP_K - len(r)
        return out

    def rechecks(self) -> dict[str, int]:
        """How often the knife-edge re-check fired (PROTOCOL §7): ``rows`` recomputed in the
        official order, ``views`` with at least one, out of ``scored`` non-colliding kept rows."""
        fired = [v.rechecked for v in self.views]
        scored = sum(int((~v.collision).sum()) for v in self.views)
        return {"rows": int(sum(fired)), "views": int(sum(1 for n in fired if n)), "scored": scored}

    def per_object(self) -> dict[str, dict[str, float]]:
        """Per-object AP: P@k (k = 1…10) on that object's own kept rows, averaged over views and
        thresholds; plus how many rows were kept for it and how many collided."""
        n_obj = len(self.obj_ids)
        cap = P.MAX_PER_OBJECT
        acc = np.zeros((n_obj, cap, len(P.THRESHOLDS)))
        kept = np.zeros(n_obj, dtype=np.int64)
        collided = np.zeros(n_obj, dtype=np.int64)
        for v in self.views:
            for o in range(n_obj):
                m = v.obj_index == o
                kept[o] += int(m.sum())
                collided[o] += int(v.collision[m].sum())
                if m.any():
                    with np.errstate(invalid="ignore"):
                        acc[o] += precision_at_k(v.rows[m, P.COL_SCORE], v.quality[m], top_k=cap)
        nv = max(len(self.views), 1)
        return {
            str(oid): {"AP": float(acc[o].mean() / nv), "kept": int(kept[o]), "collided": int(collided[o])}
            for o, oid in enumerate(self.obj_ids)
        }

    def breakdown(self) -> dict:
        """JSON-able summary for storage and plots: metrics, per-object AP, failure causes and the
        mean precision@k curve (50×4)."""
        return {
            "scene_id": self.scene_id,
            "camera": self.camera,
            "n_views": int(self.res.shape[0]),
            "metrics": self.metrics(),
            "per_object": self.per_object(),
            "failures": self.failures(),
            "exact_rechecks": self.rechecks(),
            "curve": self.res.mean(axis=0).tolist() if self.res.shape[0] else [],
        }


def score_scene(gt: SceneGT, suctions: Mapping[int, np.ndarray] | Callable[[int], np.ndarray],
                views: Sequence[int] | None = None, *, keep_nms: bool = False,
                on_view: Callable[[int], None] | None = None) -> SceneResult:
    """Score every view of a scene. ``suctions`` maps (or a function returns) a view id to its
    (N,≥7) array. Returns the (V,50,4) results in the order of ``views`` (default 0…V−1)."""
    views = list(range(gt.num_views)) if views is None else list(views)
    get = suctions.__getitem__ if isinstance(suctions, Mapping) else suctions
    details = []
    res = np.zeros((len(views), P.TOP_K, len(P.THRESHOLDS)))
    for b in range(0, len(views), VIEW_BATCH):  # batches of views share the rim-profile step
        batch = views[b:b + VIEW_BATCH]
        for i, d in enumerate(_score_views(gt, [(v, get(v)) for v in batch], keep_nms), start=b):
            details.append(d)
            res[i] = d.precision
            if on_view is not None:
                on_view(d.view)
    return SceneResult(gt.scene_id, gt.camera, list(gt.obj_ids), res, details)
