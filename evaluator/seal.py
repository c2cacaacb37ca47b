"""Seal score of the suction cup rim against the object's dense cloud (PROTOCOL.md §4.5).

A 72-gon rim of radius 1 cm is projected along the approach direction onto the object; the
score combines how flat the rim's height profile is (``fit``) and how much its edges stretch
(``deform``). Everything is float64, metres, camera frame.
"""

from __future__ import annotations

import math

import numpy as np

from . import protocol as P
from .fma import fma


def _rim_geometry() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    i = np.arange(P.SEAL_BINS)
    edges = np.empty(P.SEAL_BINS + 1)
    edges[:-1] = 2 * np.pi * i / P.SEAL_BINS - np.pi
    edges[-1] = np.pi
    phi = edges[:-1] + np.pi / P.SEAL_BINS
    vx = P.SEAL_RADIUS * np.cos(phi)
    vy = P.SEAL_RADIUS * np.sin(phi)
    v = np.stack([vx, vy], axis=1)
    ideal = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)  # edge 71 = ‖v0 − v71‖
    return edges, vx, vy, ideal


BIN_EDGES, RIM_X, RIM_Y, IDEAL_EDGES = _rim_geometry()
#: the next vertex of each rim vertex (cyclic), and each rim edge's squared x/y extent
_NEXT = np.r_[1 : P.SEAL_BINS, 0]
_EDGE_XY2 = (RIM_X[_NEXT] - RIM_X) ** 2 + (RIM_Y[_NEXT] - RIM_Y) ** 2
_EYE3 = np.eye(3)
#: candidates must lie within this distance of the approach line (ring outer radius + margin)
CANDIDATE_RADIUS = P.SEAL_RING_OUTER + 2e-4


def bin_of(theta: np.ndarray) -> np.ndarray:
    """Rim bin (0…71) of each angle: bin b holds ``e_b < θ < e_{b+1}`` strictly; −1 for an angle
    exactly on an edge. Estimated arithmetically, then corrected against the exact edges."""
    b = np.clip(np.floor((theta + np.pi) * (P.SEAL_BINS / (2 * np.pi))).astype(np.int64), 0, P.SEAL_BINS - 1)
    b = np.where(theta <= BIN_EDGES[b], b - 1, b)
    b = np.clip(b, 0, P.SEAL_BINS - 1)
    b = np.where(theta >= BIN_EDGES[b + 1], b + 1, b)
    b = np.clip(b, 0, P.SEAL_BINS - 1)
    inside = (theta > BIN_EDGES[b]) & (theta < BIN_EDGES[b + 1])
    return np.where(inside, b, -1)


def seal_frame(direction: np.ndarray) -> np.ndarray:
    """The seal frame (3,3), columns ``[x y z]``: ``z = d/‖d‖``, ``y = (z1, −z0, 0)/‖·‖``,
    ``x = (y × z)/‖y × z‖``. NaN for a zero direction or one parallel to the camera z axis."""
    return seal_frames(np.asarray(direction, dtype=np.float64).reshape(1, 3))[0]


def seal_frames(directions: np.ndarray) -> np.ndarray:
    """:func:`seal_frame` of many directions at once, (K,3,3) (columns x, y, z)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = d / np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])[:, None]
        y = np.stack([z[:, 1], -z[:, 0], np.zeros(len(z))], axis=1)
        y = y / np.sqrt(y[:, 0] * y[:, 0] + y[:, 1] * y[:, 1])[:, None]
        x = np.stack([y[:, 1] * z[:, 2] - y[:, 2] * z[:, 1],
                      y[:, 2] * z[:, 0] - y[:, 0] * z[:, 2],
                      y[:, 0] * z[:, 1] - y[:, 1] * z[:, 0]], axis=1)
        x = x / np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1] + x[:, 2] * x[:, 2])[:, None]
    return np.stack([x, y, z], axis=2)


def rim_heights(points: np.ndarray, directions: np.ndarray, cloud: np.ndarray,
                owner: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rim profile of K suctions from pooled candidate points (§4.5 steps 2–5).

    ``cloud`` (M,3) candidates (camera frame, metres) and ``owner`` (M,) the suction each belongs
    to. Returns ``heights`` (K,72): highest ring point per bin, minus 10 (``-inf`` = empty bin);
    ``failed`` (K,): a point inside the cup higher than 5 mm; ``frame_ok`` (K,): finite frame.
    Profiles of disjoint candidate sets combine with ``np.maximum`` / ``|``.
    """
    K = points.shape[0]
    heights = np.full(K * P.SEAL_BINS, -np.inf)
    F = seal_frames(directions)
    frame_ok = np.isfinite(F).all(axis=(1, 2))
    if K == 0 or cloud.shape[0] == 0:
        return heights.reshape(K, P.SEAL_BINS), np.zeros(K, dtype=bool), frame_ok
    rx = cloud[:, 0] - points[:, 0][owner]
    ry = cloud[:, 1] - points[:, 1][owner]
    rz = cloud[:, 2] - points[:, 2][owner]
    Fc = [[np.ascontiguousarray(F[:, a, b])[owner] for b in range(3)] for a in range(3)]
    # local = rel @ F as PROTOCOL §4.5 step 2 rounds it: l_c = fma(rz, F2c, fma(ry, F1c, rx·F0c))
    lx, ly, lzz = (fma(rz, Fc[2][c], fma(ry, Fc[1][c], rx * Fc[0][c])) for c in range(3))
    r = np.sqrt(lx * lx + ly * ly)
    with np.errstate(invalid="ignore"):
        inner = (lzz > P.SEAL_INSIDE_HEIGHT) & (r < P.SEAL_RADIUS)
        ring = (r > P.SEAL_RING_INNER) & (r < P.SEAL_RING_OUTER)
    failed = np.bincount(owner[inner], minlength=K) > 0
    rown = owner[ring]
    lz = lzz[ring] - P.SEAL_Z_OFFSET
    theta = np.arctan2(ly[ring], lx[ring])
    b = bin_of(theta)
    valid = b >= 0
    np.maximum.at(heights, rown[valid] * P.SEAL_BINS + b[valid], lz[valid])
    return heights.reshape(K, P.SEAL_BINS), failed, frame_ok


def seal_from_heights(heights: np.ndarray, failed: np.ndarray, frame_ok: np.ndarray) -> np.ndarray:
    """Seal scores (K,) from rim profiles (§4.5 steps 6–8): 0 for any failure."""
    K = heights.shape[0]
    out = np.zeros(K)
    good = frame_ok & ~failed & ~np.logical_or.reduce(heights == -np.inf, axis=1)
    n_good = int(np.count_nonzero(good))
    if n_good == 0:
        return out
    vz = heights if n_good == K else heights[good]
    dz = np.empty_like(vz)  # dz[:, j] = vz[:, next(j)] − vz[:, j]
    np.subtract(vz[:, 1:], vz[:, :-1], out=dz[:, :-1])
    np.subtract(vz[:, :1], vz[:, -1:], out=dz[:, -1:])
    dz *= dz
    dz += _EDGE_XY2
    lengths = np.sqrt(dz)
    deform = np.minimum.reduce(IDEAL_EDGES / lengths, axis=1)
    dev = vz - np.add.reduce(vz, axis=1, keepdims=True) / P.SEAL_BINS  # minus the mean (np.mean's arithmetic)
    s = P.SEAL_FIT_SCALE * (1.0 / P.SEAL_BINS) * np.add.reduce(dev * dev, axis=1)
    res = np.exp(-s) * deform
    if n_good == K:
        return res
    out[good] = res
    return out


def seal_scores_batch(points: np.ndarray, directions: np.ndarray, cloud: np.ndarray,
                      owner: np.ndarray) -> np.ndarray:
    """Seal scores of K suctions from one pooled candidate cloud, (K,) float64.

    ``points``/``directions`` (K,3); ``cloud`` (M,3) candidate dense points and ``owner`` (M,)
    the suction each candidate belongs to (repeats are harmless). Each suction's candidates must
    include every dense point within :data:`CANDIDATE_RADIUS` of its line. Camera frame, metres.
    Vectorised over suctions.
    """
    return seal_from_heights(*rim_heights(points, directions, cloud, owner))


def seal_scores(points: np.ndarray, directions: np.ndarray, dense: np.ndarray, index=None) -> np.ndarray:
    """Seal score of each suction against one object's dense cloud, (N,) float64.

    ``points`` (N,3), ``directions`` (N,3) raw, ``dense`` (M,3) — all camera frame, metres.
    ``index``: an optional :class:`evaluator.spatial.VoxelIndex` over ``dense`` (built when omitted).
    """
    from .spatial import VoxelIndex

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    dense = np.asarray(dense, dtype=np.float64).reshape(-1, 3)
    if dense.shape[0] == 0 or points.shape[0] == 0:
        return np.zeros(points.shape[0])
    index = index if index is not None else VoxelIndex(dense)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    idx, owner = index.near_lines(points, u, CANDIDATE_RADIUS)
    return seal_scores_batch(points, directions, index.points[idx], owner)


def pose_deviation(poses: np.ndarray) -> np.ndarray:
    """``‖MᵀM − I‖_F`` of each pose's 3×3 block (n,4,4) → (n,): it bounds how far the singular
    values of a float32 pose, which is not exactly orthonormal, are from 1."""
    M = np.asarray(poses, dtype=np.float64)[..., :3, :3]
    G = np.einsum("nji,njk->nik", M, M) - _EYE3
    return np.sqrt(np.einsum("nij,nij->n", G, G))


def _margin(eps: float, reach: float) -> float:
    """:func:`frame_margin` for a pose deviation ``eps`` and a bound ``reach`` (m) on the
    distance between a suction point and the points it looks at."""
    return 1e-6 + 8 * eps * reach * max(1.0, reach / P.SEAL_RING_INNER)


def frame_margin(eps: float, points_obj: np.ndarray, index) -> float:
    """Safety margin (m) for pre-selecting seal candidates in the object frame.

    The official test runs in the camera frame through the pose; if its singular values are
    within ``eps`` of 1 (:func:`pose_deviation`), the along-line coordinate and the radius of a
    point at distance ``w`` from the suction point differ between the two frames by a few
    ``eps·w`` (``eps·w²/r`` for the radius at radius ``r``). ``points_obj`` (K,3) the suction
    points and ``index`` the object's :class:`evaluator.spatial.VoxelIndex` (its centre and radius
    bound ``w``), object frame."""
    v = points_obj - index.center
    d2 = np.einsum("ij,ij->i", v, v)
    d2 = d2[np.isfinite(d2)]
    return _margin(float(eps), (math.sqrt(float(d2.max())) if d2.size else 0.0) + index.radius)


def frame_margins(eps: np.ndarray, points_obj: np.ndarray, starts: list[int], centers: np.ndarray,
                  radii: list[float]) -> list[float]:
    """:func:`frame_margin` of several objects at once, the same values: object ``i``'s suction
    points (object frame) are ``points_obj[starts[i]:starts[i+1]]`` (each segment non-empty),
    ``eps`` (n,) its :func:`pose_deviation`, ``centers`` (n,3) / ``radii`` (n,) its index's
    centre and radius."""
    counts = np.diff(starts)
    v = points_obj - np.repeat(centers, counts, axis=0)
    d2 = np.einsum("ij,ij->i", v, v)
    d2 = np.where(np.isfinite(d2), d2, -np.inf)
    top = np.maximum.reduceat(d2, starts[:-1]).tolist()
    return [_margin(e, (math.sqrt(m) if m != -math.inf else 0.0) + r) for e, m, r in zip(eps.tolist(), top, radii)]


def rim_heights_object(index, T: np.ndarray, points: np.ndarray, frames: np.ndarray,
                       points_obj: np.ndarray, dirs_obj: np.ndarray, kernel, *, rho, ring_min, above, margin,
                       heights: np.ndarray | None = None, failed: np.ndarray | None = None,
                       float32: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The rim profile (``heights`` (K,72), ``failed`` (K,)) of K suctions on one object, with
    the compiled kernel (see :mod:`evaluator.kernels`).

    ``index`` the object's :class:`evaluator.spatial.VoxelIndex` (object frame); ``T`` (4,4), or
    (K,4,4) one per suction (suctions of several views), object → camera; ``points`` (K,3) and
    ``frames`` (K,3,3) (from :func:`seal_frames`) in the camera frame; ``points_obj``/``dirs_obj``
    (K,3) the same lines in the object frame (unit directions). ``rho``/``ring_min``/``above`` the
    object-frame pre-selection radii (m) with their safety ``margin`` built in, each a number or
    (K,) per suction. Same result as :func:`rim_heights` over every dense point.
    ``heights`` ((K,72) float64, initially ``-inf``) and ``failed`` ((K,) uint8), C-contiguous,
    are written in place when given; ``failed`` is returned as a bool view of that array.
    ``float32``: the cloud is stored as float32 and ``T`` is float32 — the camera-frame points are
    then the float32 product (PROTOCOL §2.2), as :func:`evaluator.exact.transform_f32`.
    """
    K = points.shape[0]
    heights = np.full((K, P.SEAL_BINS), -np.inf) if heights is None else heights
    failed = np.zeros(K, dtype=np.uint8) if failed is None else failed
    if K == 0 or index.xyz.shape[1] == 0:
        return heights, failed.view(bool)
    line_params = np.empty((K, 4))
    line_params[:, 0], line_params[:, 1], line_params[:, 2], line_params[:, 3] = rho, ring_min, above, margin
    params = np.array([P.SEAL_Z_OFFSET, P.SEAL_INSIDE_HEIGHT, P.SEAL_RADIUS, P.SEAL_RING_INNER, P.SEAL_RING_OUTER,
                       1.0 if float32 else 0.0])
    c = np.ascontiguousarray
    T = np.asarray(T, dtype=np.float64)
    poses = c(np.broadcast_to(T, (K, 4, 4))) if T.ndim == 2 else c(T)
    kernel.seal_profiles(index.xyz, index.offsets, index.lo, float(index.cell), index.dims, poses,
                         c(points, dtype=np.float64), c(frames, dtype=np.float64),
                         c(points_obj, dtype=np.float64), c(dirs_obj, dtype=np.float64), BIN_EDGES, line_params,
                         params, heights, failed)
    return heights, failed.view(bool)
