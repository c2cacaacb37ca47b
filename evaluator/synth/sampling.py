"""Surface sampling of object meshes: the dense clouds (seal scoring) and the ~2 mm model clouds.

Dense clouds are blue-noise-like: a heavy uniform over-sampling thinned to one point per small voxel,
so a flat face gets an even spread of >= 6 points/mm^2 and every seal-ring bin is populated.
All arrays are float64, metres, object frame.
"""

from __future__ import annotations

import numpy as np

from evaluator.synth.mesh import Mesh, as_trimesh, surface_area, triangle_normals

#: minimum dense-cloud density on any face, points per square millimetre (PROTOCOL seal ring needs ~6)
DENSE_MIN_DENSITY = 6.0
#: voxel edge of the blue-noise thinning (m): at most one point per voxel, ~1/cell^2 points per area
DENSE_CELL = 0.00038
#: uniform over-sampling before thinning, points per square millimetre
OVERSAMPLE_DENSITY = 45.0
#: spacing of the ``nontextured.ply`` model cloud (m), like the official models
MODEL_SPACING = 0.002


def orient_outward(mesh: Mesh) -> Mesh:
    """Wind every triangle outward: trimesh's ``repair.fix_normals`` (consistent winding per
    connected body, each closed body inverted if its signed volume is negative) on a vertex-welded
    copy; the whole mesh is inverted if its signed volume is still negative (open surfaces).

    Only the winding changes: vertices and triangle order stay as given.
    """
    import trimesh

    t = as_trimesh(mesh)
    t.merge_vertices()
    trimesh.repair.fix_normals(t, multibody=True)
    if t.volume < 0:
        t.invert()
    flip = (np.asarray(t.face_normals) * triangle_normals(mesh)).sum(axis=1) < 0
    tri = mesh.triangles.copy()
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return Mesh(mesh.vertices, tri)


def sample_uniform(mesh: Mesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniform over the surface area, with their triangle's unit normal.

    trimesh's ``sample.sample_surface``, seeded by one integer drawn from ``rng``.
    Returns ``(points (count,3), normals (count,3))``, metres, object frame.
    """
    import trimesh

    t = as_trimesh(mesh)
    points, tri = trimesh.sample.sample_surface(t, count, seed=int(rng.integers(0, 2**63 - 1)))
    return np.asarray(points, dtype=np.float64), np.asarray(t.face_normals, dtype=np.float64)[tri]


def thin_to_voxels(points: np.ndarray, cell: float) -> np.ndarray:
    """Indices of the first point in each occupied voxel of edge ``cell`` (m), in input order."""
    keys = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def dense_cloud(mesh: Mesh, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Blue-noise-like dense cloud of the surface: ``(points (M,3), normals (M,3))``, object frame.

    Uniform over-sampling at :data:`OVERSAMPLE_DENSITY`, then one random point per
    :data:`DENSE_CELL` voxel (the points are in random order, so "first" is a random pick).
    """
    area_mm2 = surface_area(mesh) * 1e6
    points, normals = sample_uniform(mesh, int(np.ceil(area_mm2 * OVERSAMPLE_DENSITY)), rng)
    keep = thin_to_voxels(points, DENSE_CELL)
    return points[keep], normals[keep]


def model_cloud(dense_points: np.ndarray) -> np.ndarray:
    """The ``nontextured.ply`` point cloud: the dense cloud thinned to ~:data:`MODEL_SPACING` (m)."""
    return dense_points[thin_to_voxels(dense_points, MODEL_SPACING)]


def component_labels(mesh: Mesh) -> np.ndarray:
    """Connected-component label of every triangle (triangles sharing a vertex are connected), (F,)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = len(mesh.triangles)
    rows = np.repeat(np.arange(f), 3)
    graph = coo_matrix((np.ones(3 * f), (rows, mesh.triangles.ravel())), shape=(f, len(mesh.vertices))).tocsr()
    _, vert_label = connected_components(graph.T @ graph, directed=False)
    return vert_label[mesh.triangles[:, 0]]


def drop_points_inside_other_hulls(mesh: Mesh, points: np.ndarray, tol: float = 2e-4) -> np.ndarray:
    """Mask (M,) of surface points NOT strictly inside another component's convex hull.

    For meshes made of overlapping convex pieces (a V-HACD decomposition such as pybullet's teddy),
    the sampled surface of one piece runs through the inside of the others; those points are not on
    the object's outer surface. ``tol`` (m) keeps points on or near a hull face.
    """
    from scipy.spatial import ConvexHull

    labels = component_labels(mesh)
    keep = np.ones(len(points), dtype=bool)
    for lab in np.unique(labels):
        verts = mesh.vertices[np.unique(mesh.triangles[labels == lab])]
        if len(verts) < 4:
            continue
        try:
            eq = ConvexHull(verts).equations  # (K,4): n.x + d <= 0 inside
        except Exception:  # noqa: BLE001 -- Qhull raises its own error (or ValueError) on a degenerate (flat) piece
            continue
        lo, hi = verts.min(axis=0) - tol, verts.max(axis=0) + tol
        cand = np.flatnonzero(keep & np.all((points > lo) & (points < hi), axis=1))
        if len(cand) == 0:
            continue
        inside = np.all(points[cand] @ eq[:, :3].T + eq[:, 3] < -tol, axis=1)
        keep[cand[inside]] = False
    return keep
