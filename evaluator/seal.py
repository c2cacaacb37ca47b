"""Seal score of the suction cup rim against the object's dense cloud (PROTOCOL.md §4.5).

A 72-gon rim of radius 1 cm is projected along the approach direction onto the object; the
score combines how flat the rim's height profile is (``fit``) and how much its edges stretch
(``deform``). Everything is float64, metres, camera frame.
"""

from __future__ import annotations

import numpy as np

from . import protocol as P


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
#: candidates must lie within this distance of the approach line (ring outer radius + margin)
CANDIDATE_RADIUS = P.SEAL_RING_OUTER + 2e-4


def seal_frame(direction: np.ndarray) -> np.ndarray:
    """The seal frame (3,3), columns ``[x y z]``: ``z = d/‖d‖``, ``y = (z1, −z0, 0)/‖·‖``,
    ``x = (y × z)/‖y × z‖``. NaN for a zero direction or one parallel to the camera z axis."""
    d = np.asarray(direction, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = d / np.linalg.norm(d)
        y = np.array([z[1], -z[0], 0.0])
        y = y / np.linalg.norm(y)
        x = np.cross(y, z)
        x = x / np.linalg.norm(x)
    return np.stack([x, y, z], axis=1)


def seal_score(point: np.ndarray, direction: np.ndarray, cloud: np.ndarray) -> float:
    """Seal score of one suction; ``cloud`` (K,3) must contain every dense point of the object
    within :data:`CANDIDATE_RADIUS` of the approach line (more points are harmless)."""
    F = seal_frame(direction)
    if not np.all(np.isfinite(F)) or cloud.shape[0] == 0:
        return 0.0
    local = (cloud - point) @ F
    r = np.linalg.norm(local[:, :2], axis=1)
    if np.any((local[:, 2] > P.SEAL_INSIDE_HEIGHT) & (r < P.SEAL_RADIUS)):
        return 0.0
    ring = (r > P.SEAL_RING_INNER) & (r < P.SEAL_RING_OUTER)
    if not ring.any():
        return 0.0
    lz = local[ring, 2] - P.SEAL_Z_OFFSET
    theta = np.arctan2(local[ring, 1], local[ring, 0])
    j = np.searchsorted(BIN_EDGES, theta, side="left")  # number of edges strictly below theta
    valid = (j >= 1) & (j <= P.SEAL_BINS)
    valid[valid] = theta[valid] < BIN_EDGES[j[valid]]  # strictly below the upper edge
    if not valid.any():
        return 0.0
    vz = np.full(P.SEAL_BINS, -np.inf)
    np.maximum.at(vz, j[valid] - 1, lz[valid])
    if np.isneginf(vz).any():
        return 0.0
    V = np.stack([RIM_X, RIM_Y, vz], axis=1)
    lengths = np.linalg.norm(np.roll(V, -1, axis=0) - V, axis=1)
    deform = float(np.min(IDEAL_EDGES / lengths))
    s = P.SEAL_FIT_SCALE * (1.0 / P.SEAL_BINS) * float(np.sum((vz - np.mean(vz)) ** 2))
    return float(np.exp(-s) * deform)


def seal_frames(directions: np.ndarray) -> np.ndarray:
    """:func:`seal_frame` of many directions at once, (K,3,3)."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = d / np.linalg.norm(d, axis=1, keepdims=True)
        y = np.stack([z[:, 1], -z[:, 0], np.zeros(len(z))], axis=1)
        y = y / np.linalg.norm(y, axis=1, keepdims=True)
        x = np.cross(y, z)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, y, z], axis=2)


def seal_scores_batch(points: np.ndarray, directions: np.ndarray, cloud: np.ndarray,
                      owner: np.ndarray, z_floor: float | None = None):
    """Seal scores of K suctions from one pooled candidate cloud, (K,) float64.

    ``points``/``directions`` (K,3); ``cloud`` (M,3) candidate dense points and ``owner`` (M,)
    the suction each candidate belongs to (a point may appear once per suction). Each suction's
    candidates must include every dense point within :data:`CANDIDATE_RADIUS` of its line.
    All camera frame, metres. Same arithmetic as :func:`seal_score`, vectorised.

    With ``z_floor`` the candidates are only guaranteed complete for local heights
    ``z ≥ z_floor``; the function then returns ``(seal, incomplete)`` where ``incomplete`` marks
    the suctions whose result could depend on points below the floor (some rim bin empty or
    topped by a point under the floor) and must be recomputed with complete candidates.
    """
    K = points.shape[0]
    out = np.zeros(K)
    incomplete = np.zeros(K, dtype=bool)
    if K == 0 or cloud.shape[0] == 0:
        if z_floor is not None:
            incomplete[:] = True
            return out, incomplete
        return out
    F = seal_frames(directions)
    frame_ok = np.all(np.isfinite(F.reshape(K, 9)), axis=1)
    rx = cloud[:, 0] - points[:, 0][owner]
    ry = cloud[:, 1] - points[:, 1][owner]
    rz = cloud[:, 2] - points[:, 2][owner]
    Fc = [[np.ascontiguousarray(F[:, a, b])[owner] for b in range(3)] for a in range(3)]
    # local = rel @ F, one column at a time: l_c = (rx·F0c + ry·F1c) + rz·F2c
    lx = (rx * Fc[0][0] + ry * Fc[1][0]) + rz * Fc[2][0]
    ly = (rx * Fc[0][1] + ry * Fc[1][1]) + rz * Fc[2][1]
    lzz = (rx * Fc[0][2] + ry * Fc[1][2]) + rz * Fc[2][2]
    r = np.sqrt(lx * lx + ly * ly)
    inner = (lzz > P.SEAL_INSIDE_HEIGHT) & (r < P.SEAL_RADIUS)
    failed = np.bincount(owner[inner], minlength=K) > 0
    ring = (r > P.SEAL_RING_INNER) & (r < P.SEAL_RING_OUTER)
    rown = owner[ring]
    lz = lzz[ring] - P.SEAL_Z_OFFSET
    theta = np.arctan2(ly[ring], lx[ring])
    j = np.searchsorted(BIN_EDGES, theta, side="left")
    valid = (j >= 1) & (j <= P.SEAL_BINS)
    valid[valid] = theta[valid] < BIN_EDGES[j[valid]]
    vz = np.full(K * P.SEAL_BINS, -np.inf)
    np.maximum.at(vz, rown[valid] * P.SEAL_BINS + (j[valid] - 1), lz[valid])
    vz = vz.reshape(K, P.SEAL_BINS)
    good = frame_ok & ~failed & ~np.isneginf(vz).any(axis=1)
    if z_floor is not None:
        # a fail found among the covered points is final; otherwise every bin's top must be
        # above the floor, or unseen points below it could change the result
        incomplete = frame_ok & ~failed & ~(vz.min(axis=1) >= z_floor - P.SEAL_Z_OFFSET)
        good &= ~incomplete
    if not good.any():
        return (out, incomplete) if z_floor is not None else out
    vz = vz[good]
    dz = np.roll(vz, -1, axis=1) - vz
    dx = np.roll(RIM_X, -1) - RIM_X
    dy = np.roll(RIM_Y, -1) - RIM_Y
    lengths = np.sqrt((dx * dx + dy * dy) + dz * dz)
    deform = np.min(IDEAL_EDGES / lengths, axis=1)
    s = P.SEAL_FIT_SCALE * (1.0 / P.SEAL_BINS) * np.sum((vz - np.mean(vz, axis=1, keepdims=True)) ** 2, axis=1)
    out[good] = np.exp(-s) * deform
    return (out, incomplete) if z_floor is not None else out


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
