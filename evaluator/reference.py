"""A literal, deliberately simple reference implementation of PROTOCOL.md §4 for one view.

Plain per-suction loops and brute-force searches over whole point clouds, no KD-trees, no
candidate pruning, and none of the fast pipeline's helpers: it exists to cross-check
:mod:`evaluator.scene` (tests) and as the speed baseline of ``bench/eval_speed.py``.

It follows the official operation order wherever rounding could differ (PROTOCOL §2.2, §4.5,
§4.6, §7): each dense cloud is transformed whole, in its stored dtype and order, ``T @ [P, 1]ᵀ``
rounded as the reference machine's product (explicit FMA chains, never the host's BLAS); the wrench centre is the column-wise mean of that transformed cloud, summed as
numpy 1.23 does (pairwise within blocks of 8192, blocks in order); gravity goes through the pose
files' dtype; the seal's flatness comes from ``np.linalg.lstsq``. So its seal, wrench and quality
are the official values, bit for bit, also at knife edges.
"""

from __future__ import annotations

import math

import numpy as np

from .dataset import SceneGT
from .exact import fma_f32
from .fma import fma


def _dot3(a0, a1, a2, b0, b1, b2):
    """``a·b`` of 3-vectors (or columns) as the reference machine's matrix product rounds it:
    ``fma(a2, b2, fma(a1, b1, a0·b0))`` (PROTOCOL "Machine independence"; never the host's BLAS)."""
    return fma(a2, b2, fma(a1, b1, np.multiply(a0, b0)))


def _to_camera(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``[P, 1] @ T.T`` in float64: per coordinate the FMA chain over x, y, z, then ``+ t_i3``."""
    P = np.asarray(points, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    return np.stack([_dot3(P[:, 0], P[:, 1], P[:, 2], T[i, 0], T[i, 1], T[i, 2]) + T[i, 3] for i in range(3)], axis=1)


def _fmaf(a, b, c):
    """fmaf: ``a·b + c`` rounded once to float32 (elementwise; exact, checked against rational
    arithmetic in tests/evaluator/test_exact.py)."""
    return fma_f32(np.float32(a), np.asarray(b, np.float32), np.asarray(c, np.float32))


def _to_camera_stored(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The official ``transform_points`` (``T @ [P, 1]ᵀ``) as the reference machine rounds it:
    float32 points and pose → float32, each coordinate ``t0·x → fmaf(t1, y) → fmaf(t2, z) → + t3``
    (PROTOCOL §2.2; each step exactly rounded, :func:`_fmaf`); otherwise the
    float64 chain of :func:`_to_camera`."""
    if points.dtype == np.float32 and np.asarray(T).dtype == np.float32:
        out = np.empty(points.shape, np.float32)
        for i in range(3):
            acc = points[:, 0] * T[i, 0]
            acc = _fmaf(T[i, 1], points[:, 1], acc)
            acc = _fmaf(T[i, 2], points[:, 2], acc)
            out[:, i] = acc + T[i, 3]
        return out
    return _to_camera(points, T)


def _column_mean_numpy123(cloud: np.ndarray) -> np.ndarray:
    """``cloud.mean(axis=0)`` as numpy 1.23 computes it for a column-contiguous cloud: each
    column summed pairwise within blocks of 8192 elements, the block sums added in order, in the
    cloud's dtype, divided by the count."""
    n = cloud.shape[0]
    out = []
    for i in range(3):
        col = np.ascontiguousarray(cloud[:, i])
        total = None
        for start in range(0, n, 8192):
            part = np.add.reduce(col[start : start + 8192])
            total = part if total is None else col.dtype.type(total + part)
        out.append(total / col.dtype.type(n))
    return np.array(out, dtype=cloud.dtype)


def reference_quality(p: np.ndarray, d: np.ndarray, gt: SceneGT, view: int, obj: int) -> tuple[float, float]:
    """(seal, wrench) of one suction (camera frame, not colliding) against object ``obj`` (XML
    position) in ``view``, the official way (no collision test, no NMS)."""
    stored = gt.objects[obj].stored
    dense = _to_camera_stored(stored, gt.poses[view, obj])
    g = _gravity(gt.table_to_camera[view])
    return _seal_literal(p, d, dense), _wrench_literal(p, d, _column_mean_numpy123(dense), g)


def _gravity(T_tc: np.ndarray) -> np.ndarray:
    g = np.array([[0.0, 0.0, -1.0]], dtype=np.float32)
    g = _to_camera_stored(g, T_tc)[0]
    # ‖g‖ as the official run's dot: float32 squares summed in float64 (float32 files), or
    # float64 squares summed in order
    if g.dtype == np.float32:
        n = np.sqrt(np.float32(sum(float(np.float32(x * x)) for x in g.tolist())))
    else:
        n = math.sqrt(sum(float(x) * float(x) for x in g.tolist()))
    g = g / n
    return g * 9.8


def _table() -> np.ndarray:
    xs = np.linspace(0, 1, 100) - 0.5
    ys = np.linspace(0, 1, 100) - 0.5
    zs = np.linspace(0, 0.05, 5) - 0.05
    return np.array([[x, y, z] for x in xs for y in ys for z in zs])


def reference_view(suctions: np.ndarray, gt: SceneGT, view: int) -> dict:
    """Score one view literally. Returns dict(nms, rows, obj_index, seal, wrench, collision, precision)."""
    rows = np.asarray(suctions)[:, :7].astype(np.float64)
    n = rows.shape[0]
    out_prec = np.zeros((50, 4))
    if n == 0:
        return dict(nms=np.zeros((0, 7)), rows=np.zeros((0, 7)), obj_index=np.zeros(0, int), seal=np.zeros(0),
                    wrench=np.zeros(0), collision=np.zeros(0, bool), precision=out_prec)
    # sort (stable descending) — a simple insertion of indices by score
    order = sorted(range(n), key=lambda i: -rows[i, 0])
    rows = rows[order]
    # NMS
    removed = [False] * n
    keep = []
    for i in range(n):
        if removed[i]:
            continue
        keep.append(i)
        for j in range(i + 1, n):
            if removed[j]:
                continue
            t = math.sqrt(((0.0 + (rows[i, 4] - rows[j, 4]) ** 2) + (rows[i, 5] - rows[j, 5]) ** 2)
                          + (rows[i, 6] - rows[j, 6]) ** 2)
            dot = ((0.0 + rows[i, 1] * rows[j, 1]) + rows[i, 2] * rows[j, 2]) + rows[i, 3] * rows[j, 3]
            if t < 0.02 and -1.0 <= dot <= 1.0:
                removed[j] = True
    surv = rows[keep]
    # scene
    poses = gt.poses[view]
    models = [_to_camera(o.model, poses[i]) for i, o in enumerate(gt.objects)]
    scene = np.concatenate(models)
    labels = np.concatenate([np.full(len(m), i) for i, m in enumerate(models)])
    obj_of = []
    for s in surv:
        d2 = ((scene - s[4:7]) ** 2).sum(axis=1)
        obj_of.append(int(labels[int(np.argmin(d2))]))
    obj_of = np.array(obj_of)
    kept_rows, kept_obj = [], []
    for o in range(len(models)):
        mine = [k for k in range(len(surv)) if obj_of[k] == o]
        mine = sorted(mine, key=lambda k: -surv[k, 0])[:10]
        kept_rows.extend(surv[mine])
        kept_obj.extend([o] * len(mine))
    kept = np.array(kept_rows).reshape(-1, 7)
    T_tc = gt.table_to_camera[view]
    obstacles = np.concatenate(models + [_to_camera(_table(), T_tc)])
    g = _gravity(T_tc)
    dense_cam = {}
    seal, wrench, coll = [], [], []
    for k in range(len(kept)):
        o = kept_obj[k]
        p, d = kept[k, 4:7], kept[k, 1:4]
        lo, hi = models[o].min(0) - 0.05, models[o].max(0) + 0.05
        crop = obstacles[np.all((obstacles > lo) & (obstacles < hi), axis=1)]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = d / np.linalg.norm(d)
            y = np.array([-d[1], d[0], 0.0])
            y = np.array([0.0, 1.0, 0.0]) if np.linalg.norm(y) == 0 else y / np.linalg.norm(y)
            R = np.stack([x, y, np.cross(x, y)], axis=1).astype(np.float32)
            # §4.4 names no FMA: the products summed in order (R widened to float64), as
            # evaluator.collision and the kernel do, never the host's BLAS
            R64 = R.astype(np.float64)
            q = crop - p
            loc = np.stack([(q[:, 0] * R64[0, c] + q[:, 1] * R64[1, c]) + q[:, 2] * R64[2, c] for c in range(3)], axis=1)
            hit = bool(np.any((np.linalg.norm(loc[:, 1:3], axis=1) < 0.01) & (loc[:, 0] > 0.01) & (loc[:, 0] < 0.1)))
        coll.append(hit)
        if hit:
            seal.append(0.0)
            wrench.append(0.0)
            continue
        if o not in dense_cam:
            dense = _to_camera_stored(gt.objects[o].stored, poses[o])
            dense_cam[o] = (dense, _column_mean_numpy123(dense))
        dense, center = dense_cam[o]
        seal.append(_seal_literal(p, d, dense))
        wrench.append(_wrench_literal(p, d, center, g))
    seal_a, wrench_a = np.array(seal), np.array(wrench)
    with np.errstate(invalid="ignore"):
        q = seal_a * wrench_a
    rank = sorted(range(len(kept)), key=lambda k: -kept[k, 0])
    for ti, t in enumerate((0.2, 0.4, 0.6, 0.8)):
        for k in range(1, 51):
            top = rank[: min(k, len(rank))]
            out_prec[k - 1, ti] = sum(1 for r in top if q[r] >= t) / k
    return dict(nms=surv, rows=kept, obj_index=np.array(kept_obj, dtype=int), seal=seal_a, wrench=wrench_a,
                collision=np.array(coll, dtype=bool), precision=out_prec)


def _seal_literal(p: np.ndarray, d: np.ndarray, dense: np.ndarray) -> float:
    with np.errstate(invalid="ignore", divide="ignore"):
        z = d / np.linalg.norm(d)
        y = np.array([z[1], -z[0], 0.0])
        y = y / np.linalg.norm(y)
        x = np.cross(y, z)
        x = x / np.linalg.norm(x)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.isfinite(z))):
        return 0.0
    F = np.stack([x, y, z], axis=1)
    r = dense - p
    loc = np.stack([_dot3(r[:, 0], r[:, 1], r[:, 2], *F[:, c]) for c in range(3)], axis=1)  # §4.5 step 2
    r = np.linalg.norm(loc[:, :2], axis=1)
    if np.any((loc[:, 2] > 0.005) & (r < 0.01)):
        return 0.0
    ring = loc[(r > 0.009) & (r < 0.011)]
    if len(ring) == 0:
        return 0.0
    ring = ring.copy()
    ring[:, 2] -= 10
    edges = [2 * np.pi * i / 72 - np.pi for i in range(72)] + [np.pi]
    xs = [0.01 * np.cos(edges[i] + np.pi / 72) for i in range(72)]
    ys = [0.01 * np.sin(edges[i] + np.pi / 72) for i in range(72)]
    theta = np.arctan2(ring[:, 1], ring[:, 0])
    verts = []
    for j in range(1, 73):
        sel = (theta > edges[j - 1]) & (theta < edges[j])
        if not sel.any():
            return 0.0
        verts.append(np.array([xs[j - 1], ys[j - 1], ring[sel, 2].max()]))
    ideal_v = [np.array([xs[j], ys[j], 0]) for j in range(72)]
    ideal = [np.linalg.norm(ideal_v[j] - ideal_v[j - 1]) for j in range(1, 72)] + [np.linalg.norm(ideal_v[0] - ideal_v[-1])]
    real = [np.linalg.norm(verts[j] - verts[j - 1]) for j in range(1, 72)] + [np.linalg.norm(verts[0] - verts[-1])]
    deform = min(ideal[j] / real[j] for j in range(72))
    V = np.vstack(verts)
    A = np.hstack((np.zeros((72, 2), dtype=np.float32), np.ones((72, 1))))  # a plane fit with zero x/y columns
    w = np.linalg.lstsq(A, V[:, 2], rcond=-1)[0]
    s = (1.0 / 72) * np.square(np.linalg.norm(np.dot(A, w) - V[:, 2])) * 100000
    return float(np.exp(-s) * deform)


def _wrench_literal(p: np.ndarray, d: np.ndarray, center: np.ndarray, g: np.ndarray) -> float:
    with np.errstate(invalid="ignore", divide="ignore"):
        x = d / np.linalg.norm(d)
        y = np.array([-d[1], d[0], 0.0])
        y = y / np.linalg.norm(y)
        z = np.cross(x, y)
        M = np.c_[x, np.c_[y, z]]
        v = center - p
        c = np.array([_dot3(*v, *M[:, k]) for k in range(3)])
        G = np.array([_dot3(*g.astype(np.float64), *M[:, k]) for k in range(3)])
        ty = G[0] * c[2] - G[2] * c[0]
        tz = -G[0] * c[1] + G[1] * c[0]
        tau = max(abs(tz), abs(ty)) if not (math.isnan(ty) or math.isnan(tz)) else float("nan")
    return float(1 - min(tau / (15.6 * 0.01 * math.pi), 1)) if not math.isnan(tau) else float("nan")
