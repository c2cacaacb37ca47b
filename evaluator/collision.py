"""Scene collision of the suction cup (PROTOCOL.md §4.4).

The cup is a cylinder of radius 1 cm from 1 cm to 10 cm along the approach axis ``d`` (which
points out of the object): a suction collides when any obstacle point lies strictly inside it.
"""

from __future__ import annotations

import numpy as np

from . import protocol as P

#: radius of a sphere that contains the cup cylinder, centred halfway along it (+ safety margin)
CUP_BOUND_RADIUS = float(np.hypot((P.CUP_MAX_DEPTH - P.CUP_MIN_DEPTH) / 2, P.CUP_RADIUS)) + 1e-4
CUP_BOUND_OFFSET = (P.CUP_MAX_DEPTH + P.CUP_MIN_DEPTH) / 2


def cup_frame(direction: np.ndarray) -> np.ndarray:
    """The cup frame of §4.4 as a float32 (3,3) matrix with columns ``[x y z]``.

    ``x = d/‖d‖``; ``y = (−d_y, d_x, 0)`` from the raw ``d`` (``(0,1,0)`` if that is zero), normalised;
    ``z = x × y``. A zero ``d`` gives NaN entries (such a suction never collides).
    """
    return cup_frames(np.asarray(direction, dtype=np.float64).reshape(1, 3))[0]


def cup_frames(directions: np.ndarray) -> np.ndarray:
    """:func:`cup_frame` of many directions, (K,3,3) float32."""
    return _cup_frames_and_axes(directions)[0]


def _cup_frames_and_axes(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cup_frames` and the float64 unit axes ``x = d/‖d‖`` (K,3) it starts from (the ones
    :func:`cup_bound_centers` uses). Norms as ``np.linalg.norm(axis=1)`` computes them, ``z`` as
    ``np.cross`` does, written straight into the frame array."""
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    K = d.shape[0]
    F = np.empty((K, 3, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        x = d / np.sqrt(np.add.reduce(d * d, axis=1, keepdims=True))
        y = np.zeros((K, 3))
        y[:, 0] = -d[:, 1]
        y[:, 1] = d[:, 0]
        ny = np.sqrt(np.add.reduce(y * y, axis=1, keepdims=True))
        zero = ny == 0
        y = np.where(zero, np.array([[0.0, 1.0, 0.0]]), y / np.where(zero, 1.0, ny))
        F[:, :, 0] = x
        F[:, :, 1] = y
        F[:, 0, 2] = x[:, 1] * y[:, 2] - x[:, 2] * y[:, 1]
        F[:, 1, 2] = x[:, 2] * y[:, 0] - x[:, 0] * y[:, 2]
        F[:, 2, 2] = x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]
    return F.astype(np.float32), x


def collision_batch(points: np.ndarray, directions: np.ndarray, obstacles: np.ndarray,
                    owner: np.ndarray) -> np.ndarray:
    """Collision flags of K suctions from pooled obstacle candidates, (K,) bool.

    ``obstacles`` (M,3) with ``owner`` (M,) the suction each candidate is tested against (already
    cropped). ``local = (q − p) @ R`` with the float32 frame of :func:`cup_frames`, column by column.
    """
    K = points.shape[0]
    if K == 0 or obstacles.shape[0] == 0:
        return np.zeros(K, dtype=bool)
    R = cup_frames(directions).astype(np.float64)
    rx = obstacles[:, 0] - points[:, 0][owner]
    ry = obstacles[:, 1] - points[:, 1][owner]
    rz = obstacles[:, 2] - points[:, 2][owner]
    Rc = [[np.ascontiguousarray(R[:, a, b])[owner] for b in range(3)] for a in range(3)]
    with np.errstate(invalid="ignore"):
        l0 = (rx * Rc[0][0] + ry * Rc[1][0]) + rz * Rc[2][0]
        l1 = (rx * Rc[0][1] + ry * Rc[1][1]) + rz * Rc[2][1]
        l2 = (rx * Rc[0][2] + ry * Rc[1][2]) + rz * Rc[2][2]
        inside = (np.sqrt(l1 * l1 + l2 * l2) < P.CUP_RADIUS) & (l0 > P.CUP_MIN_DEPTH) & (l0 < P.CUP_MAX_DEPTH)
    return np.bincount(owner[inside], minlength=K) > 0


def cup_bound_centers(points: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Centres of the spheres (radius :data:`CUP_BOUND_RADIUS`) that bound each cup, (N,3)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        u = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    return points + CUP_BOUND_OFFSET * u


def collision_mask(points: np.ndarray, directions: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """Collision flag of each suction against one obstacle cloud (no cropping; caller crops).

    ``points`` (N,3), ``directions`` (N,3), ``obstacles`` (M,3), all camera frame, metres.
    Returns (N,) bool. Candidate obstacles come from a KD-tree; the test itself is exact.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(points.shape[0], dtype=bool)
    if obstacles.shape[0] == 0 or points.shape[0] == 0:
        return out
    idx, owner = cup_candidates(cKDTree(obstacles), cup_bound_centers(points, directions))
    return collision_batch(points, directions, obstacles[idx], owner)


def cup_candidates(tree, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points of ``tree`` inside each cup's bounding sphere (centres from :func:`cup_bound_centers`;
    non-finite centres get none). Returns ``(idx, owner)``: point indices and the cup of each."""
    finite = np.all(np.isfinite(centers), axis=1)
    near = tree.query_ball_point(np.where(finite[:, None], centers, 0.0), CUP_BOUND_RADIUS, return_sorted=False)
    lens = np.fromiter((len(h) if finite[k] else 0 for k, h in enumerate(near)), dtype=np.int64, count=len(near))
    idx = np.fromiter((i for k, h in enumerate(near) if finite[k] for i in h), dtype=np.int64, count=int(lens.sum()))
    return idx, np.repeat(np.arange(len(near)), lens)


def collisions_compiled(kernel, points: np.ndarray, directions: np.ndarray, box_lo: np.ndarray,
                        box_hi: np.ndarray, scene: np.ndarray, clusters: tuple[np.ndarray, np.ndarray, np.ndarray],
                        spheres: tuple[np.ndarray, np.ndarray], table_axes: tuple[np.ndarray, np.ndarray, np.ndarray],
                        table_window: tuple[float, float, float, float, float],
                        camera_to_table: np.ndarray, table_to_camera: np.ndarray) -> np.ndarray:
    """Collision flags (K,) bool with the compiled loop (see :mod:`evaluator.kernels`).

    ``points``/``directions`` (K,3) and ``box_lo``/``box_hi`` (K,3) the assigned object's model
    box ± margin, camera frame; ``scene`` (N,3) every model point (camera frame), grouped as
    ``clusters`` = (``order`` (N,), cluster offsets (C+1,), group offsets (G+1,)) with their
    bounding ``spheres`` ((C,4), (G,4)) from :func:`evaluator.association.cluster_spheres`;
    ``table_axes`` the table grid's coordinates along x, y and z (table frame, (nx,), (ny,), (nz,):
    :func:`table_axes`); ``table_window`` = (x0, y0, step, z_lo, z_hi) of that grid (m). Same flags as
    :func:`collision_batch` over the cropped scene and table points.
    """
    K = points.shape[0]
    out = np.zeros(K, dtype=np.uint8)
    if K == 0:
        return out.astype(bool)
    c = np.ascontiguousarray
    params = np.array([CUP_BOUND_RADIUS, *table_window, P.CUP_RADIUS, P.CUP_MIN_DEPTH, P.CUP_MAX_DEPTH])
    frames, u = _cup_frames_and_axes(directions)
    centers = points + CUP_BOUND_OFFSET * u  # cup_bound_centers (its unit axes are the frames' x)
    order, offsets, groups = clusters
    kernel.cup_collisions(c(points, dtype=np.float64), c(frames, dtype=np.float64),
                          c(centers), c(box_lo, dtype=np.float64),
                          c(box_hi, dtype=np.float64), c(scene, dtype=np.float64), order, offsets, groups,
                          spheres[0], spheres[1], *table_axes, c(camera_to_table, dtype=np.float64),
                          c(table_to_camera, dtype=np.float64), params, out)
    return out.view(bool)


def table_axes(table: np.ndarray, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The axes (nx,), (ny,), (nz,) of a table grid (nx·ny·nz,3) in :func:`geometry.table_grid`
    order (index (ix·ny + iy)·nz + iz): point (ix, iy, iz) is (x[ix], y[iy], z[iz]) exactly (checked;
    ``ValueError`` otherwise). C-contiguous float64, for :func:`collisions_compiled`."""
    nx, ny, nz = shape
    g = np.asarray(table, dtype=np.float64).reshape(nx, ny, nz, 3)
    axes = tuple(np.ascontiguousarray(a) for a in (g[:, 0, 0, 0], g[0, :, 0, 1], g[0, 0, :, 2]))
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    if not np.array_equal(grid, g):
        raise ValueError("table: not a regular grid in table_grid order")
    return axes
