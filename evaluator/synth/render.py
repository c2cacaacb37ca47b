"""CPU ray casting of a settled scene (open3d ``RaycastingScene``, headless): depth, label and rgb.

The scene is built once in the table frame (z up, metres); each view casts one ray per pixel from a
camera->table pose. Depth is the camera-frame z (metres), 0 where nothing is hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from evaluator.synth.mesh import Mesh

#: table top (m, square, centred at the origin) and the floor the table stands over
TABLE_HALF = 1.0
MAX_DEPTH = 3.0  # m, no return beyond


@dataclass
class Frame:
    """One rendered view: ``depth`` (H,W) float64 m, ``label`` (H,W) uint8 (0 background, else obj_id+1),
    ``rgb`` (H,W,3) uint8."""

    depth: np.ndarray
    label: np.ndarray
    rgb: np.ndarray


def object_colour(obj_id: int) -> np.ndarray:
    """A stable, saturated RGB colour in [0,1] for an object id."""
    h = (obj_id * 0.61803398875) % 1.0
    k = (np.array([5.0, 3.0, 1.0]) + h * 6) % 6
    return 0.85 - 0.6 * np.clip(np.minimum(k, 4 - k), 0, 1)


class SceneRenderer:
    """Ray caster over the table and the posed object meshes (table frame)."""

    def __init__(self, meshes: list[Mesh], poses: np.ndarray, obj_ids: list[int]):
        import open3d as o3d

        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        t = TABLE_HALF
        table_v = np.array([[-t, -t, 0], [t, -t, 0], [t, t, 0], [-t, t, 0]], dtype=np.float32)
        table_f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
        self.scene.add_triangles(o3d.core.Tensor(table_v), o3d.core.Tensor(table_f))  # geometry id 0
        self.labels = [0]
        self.colours = [np.array([0.55, 0.47, 0.38])]
        for mesh, pose, obj_id in zip(meshes, poses, obj_ids):
            posed = mesh.transformed(pose)
            self.scene.add_triangles(o3d.core.Tensor(posed.vertices.astype(np.float32)),
                                     o3d.core.Tensor(posed.triangles.astype(np.uint32)))
            self.labels.append(obj_id + 1)
            self.colours.append(object_colour(obj_id))
        self.labels_arr = np.asarray(self.labels + [0], dtype=np.uint8)  # last: miss
        self.colours_arr = np.asarray(self.colours + [np.zeros(3)])

    def _pixel_rays(self, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """(H*W,3) float32 camera-frame ray directions with z = 1 (pixel centres), cached."""
        key = (tuple(np.round(K.ravel(), 9)), size)
        if getattr(self, "_rays_key", None) != key:
            w, h = size
            u, v = np.meshgrid(np.arange(w, dtype=np.float64) + 0.5, np.arange(h, dtype=np.float64) + 0.5)
            d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
            self._rays_key, self._rays = key, d.reshape(-1, 3).astype(np.float32)
        return self._rays

    def render(self, cam_to_table: np.ndarray, K: np.ndarray, size: tuple[int, int],
               rng: np.random.Generator | None = None) -> Frame:
        """Render one view of ``size`` = (width, height); ``rng`` enables the sensor-noise model."""
        o3d = self._o3d
        w, h = size
        cam_dirs = self._pixel_rays(K, size)
        R = cam_to_table[:3, :3].astype(np.float32)
        origin = cam_to_table[:3, 3].astype(np.float32)
        # camera z component 1 => t_hit is the depth (explicit sum: BLAS is slow for K=3 on a busy box)
        dirs = cam_dirs[:, 0:1] * R[:, 0] + cam_dirs[:, 1:2] * R[:, 1] + cam_dirs[:, 2:3] * R[:, 2]
        rays = np.empty((len(dirs), 6), dtype=np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        geom = ans["geometry_ids"].numpy().astype(np.int64)
        normals = ans["primitive_normals"].numpy()
        hit = np.isfinite(t_hit) & (t_hit < MAX_DEPTH)
        geom[~hit] = len(self.labels)
        depth = np.where(hit, t_hit, 0.0).astype(np.float64)
        # Lambert shading with a head light, plus ambient; a faint checker on the table
        inv_len = 1.0 / np.sqrt(np.einsum("ij,ij->i", cam_dirs, cam_dirs))
        cos = np.abs(np.einsum("ij,ij->i", normals, dirs)) * inv_len
        shade = np.where(hit, 0.35 + 0.65 * cos, 0.0).astype(np.float32)
        base = self.colours_arr.astype(np.float32)[geom]
        table = np.flatnonzero(geom == 0)
        if len(table):
            pts = origin + dirs[table] * t_hit[table, None]
            checker = ((np.floor(pts[:, 0] / 0.05) + np.floor(pts[:, 1] / 0.05)) % 2) * 0.06
            base[table] += checker[:, None].astype(np.float32)
        rgb = base * shade[:, None]
        if rng is not None:
            # depth noise grows with distance; grazing rays drop out; pixel noise on rgb
            sigma = 0.0008 + 0.0015 * depth**2
            depth = np.where(hit, depth + rng.standard_normal(depth.shape) * sigma, 0.0)
            depth[hit & (cos < 0.12) & (rng.random(depth.shape) < 0.7)] = 0.0
            rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(0.015)
        rgb8 = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
        return Frame(depth.reshape(h, w), self.labels_arr[geom].reshape(h, w), rgb8.reshape(h, w, 3))
