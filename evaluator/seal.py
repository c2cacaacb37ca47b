"""Seal score of the suction cup rim against the object's dense cloud (PROTOCOL.md §4.5).

A 72-gon rim of radius 1 cm is projected along the approach direction onto the object; the
score combines how flat the rim's height profile is (``fit``) and how much its edges stretch
(``deform``). Everything is float64, metres, camera frame.
"""

from __future__ import annotations

import itertools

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


def line_candidates(tree, center: np.ndarray, radius: float, point: np.ndarray,
                    unit_dir: np.ndarray, rho: float = CANDIDATE_RADIUS) -> np.ndarray:
    """Indices of the points of ``tree`` that may lie within ``rho`` of the line ``point + t·unit_dir``.

    ``center``/``radius``: a sphere containing all of the tree's points (same frame as the tree).
    Sphere queries are placed along the chord of the line through that sphere; the result is a
    superset (filter exactly afterwards) and may repeat an index, which is harmless to the seal
    test (it only asks "any point inside" and "highest point per bin"). Returns int64 indices.
    """
    rel = center - point
    t_c = float(rel @ unit_dir)
    h2 = float(rel @ rel) - t_c * t_c
    reach = radius + rho
    if not np.isfinite(t_c) or h2 > reach * reach:
        return np.zeros(0, dtype=np.int64)
    half = np.sqrt(max(reach * reach - h2, 0.0))
    step = 1.5 * rho
    n = int(np.ceil(2 * half / step)) + 1
    ts = np.linspace(t_c - half, t_c + half, n)
    centres = point + ts[:, None] * unit_dir
    ball = np.hypot(rho, step / 2) + 1e-6
    hits = tree.query_ball_point(centres, ball, return_sorted=False)
    parts = [h for h in hits if h]
    if not parts:
        return np.zeros(0, dtype=np.int64)
    return np.fromiter(itertools.chain.from_iterable(parts), dtype=np.int64)


def seal_scores(points: np.ndarray, directions: np.ndarray, dense: np.ndarray, tree=None) -> np.ndarray:
    """Seal score of each suction against one object's dense cloud, (N,) float64.

    ``points`` (N,3), ``directions`` (N,3) raw, ``dense`` (M,3) — all camera frame, metres.
    ``tree``: an optional ``cKDTree`` over ``dense`` (built when omitted).
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    dense = np.asarray(dense, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(points.shape[0])
    if dense.shape[0] == 0:
        return out
    tree = tree if tree is not None else cKDTree(dense)
    center = dense.mean(axis=0)
    radius = float(np.sqrt(((dense - center) ** 2).sum(1).max()))
    for n in range(points.shape[0]):
        with np.errstate(invalid="ignore", divide="ignore"):
            u = directions[n] / np.linalg.norm(directions[n])
        if not np.all(np.isfinite(u)):
            continue
        idx = line_candidates(tree, center, radius, points[n], u)
        out[n] = seal_score(points[n], directions[n], dense[idx])
    return out
