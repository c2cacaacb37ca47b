"""Triangle meshes as plain numpy arrays, and the small operations the generator needs on them.

A :class:`Mesh` holds ``vertices`` (V,3) float64 in metres, object frame, and ``triangles`` (F,3)
int64 vertex indices. OBJ files are read and watertightness is judged by trimesh
(:func:`read_obj`, :func:`is_watertight`). The per-triangle areas and normals that drive the
surface sampling stay the small numpy formulas below: trimesh's differ by an ulp, which would
move samples and so change the generated ground truth (``gt_sha256``) of every object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: ``vertices`` (V,3) float64 metres, ``triangles`` (F,3) int64."""

    vertices: np.ndarray
    triangles: np.ndarray

    def transformed(self, matrix: np.ndarray) -> "Mesh":
        """The mesh with vertices mapped by the 4x4 homogeneous ``matrix``."""
        v = self.vertices @ matrix[:3, :3].T + matrix[:3, 3]
        return Mesh(v, self.triangles)

    def scaled(self, factors: np.ndarray | float) -> "Mesh":
        return Mesh(self.vertices * np.asarray(factors, dtype=np.float64), self.triangles)

    @property
    def extent(self) -> np.ndarray:
        """Axis-aligned bounding-box size (3,), metres."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)


def triangle_areas(mesh: Mesh) -> np.ndarray:
    """Area of every triangle (F,), square metres."""
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def triangle_normals(mesh: Mesh) -> np.ndarray:
    """Unit normal of every triangle (F,3) from the winding (v1-v0) x (v2-v0); zero for degenerate ones."""
    v = mesh.vertices[mesh.triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def surface_area(mesh: Mesh) -> float:
    """Total surface area, square metres."""
    return float(triangle_areas(mesh).sum())


def clean(mesh: Mesh, min_area: float = 1e-12) -> Mesh:
    """Drop degenerate triangles and unreferenced vertices (keeps vertex order otherwise)."""
    tri = mesh.triangles[triangle_areas(mesh) > min_area]
    used = np.unique(tri)
    remap = np.full(len(mesh.vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Mesh(mesh.vertices[used].copy(), remap[tri])


def merge(meshes: list[Mesh]) -> Mesh:
    """Concatenate meshes into one."""
    verts, tris, offset = [], [], 0
    for m in meshes:
        verts.append(m.vertices)
        tris.append(m.triangles + offset)
        offset += len(m.vertices)
    return Mesh(np.concatenate(verts), np.concatenate(tris).astype(np.int64))


def centered(mesh: Mesh) -> Mesh:
    """The mesh translated so its bounding-box centre is the origin (the object frame origin)."""
    c = 0.5 * (mesh.vertices.max(axis=0) + mesh.vertices.min(axis=0))
    return Mesh(mesh.vertices - c, mesh.triangles)


def grid_mesh(points: np.ndarray, wrap_cols: bool = True, wrap_rows: bool = False) -> Mesh:
    """Triangulate a (R, C, 3) grid of vertices (rows x columns) into a mesh.

    Columns wrap around (surfaces of revolution) when ``wrap_cols``; rows too when ``wrap_rows``
    (a torus). Winding is (row, col) -> (row+1, col) -> (row, col+1), so a grid whose rows go up in z
    and columns go counter-clockwise seen from above has outward normals.
    """
    rows, cols, _ = points.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    r_end = rows if wrap_rows else rows - 1
    c_end = cols if wrap_cols else cols - 1
    r = np.arange(r_end)[:, None]
    c = np.arange(c_end)[None, :]
    a = idx[r, c]
    b = idx[(r + 1) % rows, c]
    d = idx[r, (c + 1) % cols]
    e = idx[(r + 1) % rows, (c + 1) % cols]
    t1 = np.stack([a, d, b], axis=-1).reshape(-1, 3)
    t2 = np.stack([d, e, b], axis=-1).reshape(-1, 3)
    return Mesh(points.reshape(-1, 3).astype(np.float64), np.concatenate([t1, t2]).astype(np.int64))


def read_obj(path: str) -> Mesh:
    """The triangles of a Wavefront OBJ file (all groups; polygons triangulated), read by trimesh
    without processing: vertices in file order, none merged or dropped."""
    import trimesh

    loaded = trimesh.load(path, file_type="obj", force="mesh", process=False, maintain_order=True)
    return Mesh(np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3),
                np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3))


def is_watertight(mesh: Mesh) -> bool:
    """Whether the surface is closed (every edge shared by exactly two triangles, consistently
    wound) once coincident vertices are welded (trimesh's ``merge_vertices`` tolerance)."""
    import trimesh

    t = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=True)
    return bool(t.is_watertight and t.is_winding_consistent)
