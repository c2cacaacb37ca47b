"""Triangle meshes as plain numpy arrays, and the small operations the generator needs on them.

A :class:`Mesh` holds ``vertices`` (V,3) float64 in metres, object frame, and ``triangles`` (F,3)
int64 vertex indices. The geometry is trimesh's, on an unprocessed ``trimesh.Trimesh`` view of the
arrays (:func:`as_trimesh`: no vertex merged, dropped or reordered): per-triangle areas and normals,
surface area, cleaning, merging, OBJ loading and watertightness. (Moving the areas/normals from
numpy formulas to trimesh changed values by an ulp and so the generated ``gt_sha256``; recorded in
the synth README.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import trimesh


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: ``vertices`` (V,3) float64 metres, ``triangles`` (F,3) int64."""

    vertices: np.ndarray
    triangles: np.ndarray

    def transformed(self, matrix: np.ndarray) -> Mesh:
        """The mesh with vertices mapped by the 4x4 homogeneous ``matrix``."""
        v = self.vertices @ matrix[:3, :3].T + matrix[:3, 3]
        return Mesh(v, self.triangles)

    def scaled(self, factors: np.ndarray | float) -> Mesh:
        return Mesh(self.vertices * np.asarray(factors, dtype=np.float64), self.triangles)

    @property
    def extent(self) -> np.ndarray:
        """Axis-aligned bounding-box size (3,), metres."""
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)


def as_trimesh(mesh: Mesh) -> trimesh.Trimesh:
    """The mesh as an unprocessed ``trimesh.Trimesh`` (same vertices and triangles, same order)."""
    import trimesh

    return trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False)


def _from_trimesh(t: trimesh.Trimesh) -> Mesh:
    return Mesh(np.asarray(t.vertices, dtype=np.float64).reshape(-1, 3),
                np.asarray(t.faces, dtype=np.int64).reshape(-1, 3))


def triangle_areas(mesh: Mesh) -> np.ndarray:
    """Area of every triangle (F,), square metres (trimesh ``area_faces``)."""
    return np.asarray(as_trimesh(mesh).area_faces, dtype=np.float64)


def triangle_normals(mesh: Mesh) -> np.ndarray:
    """Unit normal of every triangle (F,3) from the winding (v1-v0) x (v2-v0); zero for degenerate
    ones (trimesh ``face_normals``)."""
    return np.asarray(as_trimesh(mesh).face_normals, dtype=np.float64)


def surface_area(mesh: Mesh) -> float:
    """Total surface area, square metres (trimesh ``area``)."""
    return float(as_trimesh(mesh).area)


def clean(mesh: Mesh, min_area: float = 1e-12) -> Mesh:
    """Drop triangles of area <= ``min_area`` (m^2) and unreferenced vertices (keeps vertex order)."""
    t = as_trimesh(mesh)
    t.update_faces(t.area_faces > min_area)
    t.remove_unreferenced_vertices()
    return _from_trimesh(t)


def merge(meshes: list[Mesh]) -> Mesh:
    """Concatenate meshes into one (trimesh ``util.concatenate``)."""
    import trimesh

    return _from_trimesh(trimesh.util.concatenate([as_trimesh(m) for m in meshes]))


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

    return _from_trimesh(trimesh.load(path, file_type="obj", force="mesh", process=False,
                                      maintain_order=True))


def is_watertight(mesh: Mesh) -> bool:
    """Whether the surface is closed (every edge shared by exactly two triangles, consistently
    wound) once coincident vertices are welded (trimesh's ``merge_vertices`` tolerance)."""
    import trimesh

    t = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=True)
    return bool(t.is_watertight and t.is_winding_consistent)
