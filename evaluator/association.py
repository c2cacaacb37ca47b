"""Closest-object association and the per-object cap (PROTOCOL.md §4.2–4.3)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from . import protocol as P


def nearest_object(points: np.ndarray, scene_points: np.ndarray, labels: np.ndarray,
                   tree: cKDTree | None = None) -> np.ndarray:
    """Label of the nearest scene point for each query point (first index on exact distance ties).

    ``points`` (N,3) and ``scene_points`` (M,3), camera frame, metres; ``labels`` (M,) object
    positions in the XML. No distance limit. Returns (N,) int64.
    """
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    tree = tree if tree is not None else cKDTree(scene_points)
    k = min(2, scene_points.shape[0])
    dist, idx = tree.query(points, k=k)
    if k == 1:
        return labels[idx].astype(np.int64)
    best = idx[:, 0].copy()
    tie = dist[:, 0] == dist[:, 1]
    if np.any(tie):  # exact ties (rare): the lowest scene index wins, as a linear scan's would
        for r in np.flatnonzero(tie):
            d = np.sqrt(((scene_points - points[r]) ** 2).sum(axis=1))
            best[r] = int(np.flatnonzero(d == d.min())[0])
    return labels[best].astype(np.int64)


def nearest_object_clustered(kernel, points: np.ndarray, scene_points: np.ndarray, labels: np.ndarray,
                             order: np.ndarray, clusters: np.ndarray, groups: np.ndarray | None = None,
                             spheres: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """:func:`nearest_object` with the compiled search over clusters of scene points
    (:mod:`evaluator.kernels`): cluster ``c`` is ``scene_points[order[clusters[c]:clusters[c+1]]]``
    (any grouping gives the same answer; compact groups make it fast), and group ``g`` (e.g. an
    object) the clusters ``groups[g]:groups[g+1]`` (default: one group). ``spheres``: the clusters'
    and groups' bounding spheres from :func:`cluster_spheres` when the caller has them. Same
    result, including the first-index rule on exact ties. Inputs must be finite."""
    if points.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    c = np.ascontiguousarray
    scene_points, order, clusters = c(scene_points, dtype=np.float64), c(order, dtype=np.int64), c(clusters, dtype=np.int64)
    groups = np.array([0, clusters.shape[0] - 1], dtype=np.int64) if groups is None else c(groups, dtype=np.int64)
    if spheres is None:
        spheres = cluster_spheres(kernel, scene_points, order, clusters, groups)
    idx = np.empty(points.shape[0], dtype=np.int64)
    kernel.nearest_points(scene_points, order, clusters, groups, spheres[0], spheres[1],
                          c(points, dtype=np.float64), idx)
    return np.asarray(labels)[idx].astype(np.int64)


def cluster_spheres(kernel, scene_points: np.ndarray, order: np.ndarray, clusters: np.ndarray,
                    groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding spheres (centre, radius; metres) of the clusters (C,4) and of the groups of
    clusters (G,4) that :func:`nearest_object_clustered` and
    :func:`evaluator.collision.collisions_compiled` prune with (arguments as theirs, C-contiguous
    float64 / int64)."""
    cs = np.empty((clusters.shape[0] - 1, 4))
    gs = np.empty((groups.shape[0] - 1, 4))
    kernel.cluster_spheres(scene_points, order, clusters, groups, cs, gs)
    return cs, gs


def cap_per_object(obj_of_row: np.ndarray, scores: np.ndarray, n_objects: int,
                   cap: int = P.MAX_PER_OBJECT) -> list[np.ndarray]:
    """For each object (XML order), the indices of its first ``cap`` rows by score (stable).

    ``obj_of_row`` (N,) object position of each NMS survivor, ``scores`` (N,), rows in NMS order.
    Returns a list of index arrays (into the survivors), one per object.
    """
    out = []
    for o in range(n_objects):
        idx = np.flatnonzero(obj_of_row == o)
        idx = idx[np.argsort(-scores[idx], kind="stable")]
        out.append(idx[:cap])
    return out


def cap_sorted(obj_of_row: np.ndarray, n_objects: int, cap: int = P.MAX_PER_OBJECT) -> np.ndarray:
    """:func:`cap_per_object` for rows ALREADY in score order (descending, stable: the NMS
    survivors), its lists concatenated: (K,) int64 indices, object by object (XML order), each
    object's first ``cap`` rows in row order. Within an object the stable sort by score is then
    the identity, so one stable sort by object does every object at once. ``obj_of_row`` (N,)
    values in ``0…n_objects-1``."""
    obj = np.asarray(obj_of_row, dtype=np.int64)
    order = np.argsort(obj, kind="stable")
    counts = np.bincount(obj, minlength=n_objects)
    first = np.cumsum(counts) - counts  # where each object's run starts in ``order``
    rank = np.arange(obj.shape[0]) - np.repeat(first, counts)
    return order[rank < cap]
