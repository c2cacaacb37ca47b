"""Hand-made ground truth and submissions for the evaluator's unit and property tests.

Frames and units (metres throughout):

- **table frame**: z up, table top at z = 0 (the protocol's table grid spans x, y ∈ [−0.5, 0.5],
  z ∈ [−0.05, 0]).
- **object frame** of a box/plate: origin at the centre of its BOTTOM face, z up, so an identity
  object→table transform puts it standing on the table at the origin. A sphere's object frame has
  its origin at the centre (lift it by the radius to put it on the table).
- **camera frame**: the usual optical frame, x right, y down in the image, z along the viewing ray.

The cameras built here:

- :func:`straight_down_camera` — camera ``h`` metres above the table origin looking straight down.
  Its axes in table coordinates are x_c = +x, y_c = −y, z_c = −z, so table z-up maps to camera −z::

      table_to_camera = [[1,  0,  0, 0],
                         [0, −1,  0, 0],
                         [0,  0, −1, h],
                         [0,  0,  0, 1]]      (p_cam = (x, −y, h − z))

  With this camera an upward surface normal is exactly the camera −z axis, which the protocol's
  seal frame cannot handle (NaN → seal 0) and for which the gravity quirk is invisible.
- :func:`tilted_camera` — :func:`look_at` from ``eye = (0, −0.3, 0.5)`` towards the table origin:
  upward normals are no longer parallel to the camera z axis and the camera has a translation
  off the vertical through the table point (0, 0, −1), so the official "gravity is a point" quirk
  changes the gravity direction (by about 11°).

Object surfaces are sampled on jittered regular grids with a stated density (points per mm²);
every sampler returns ``(points, normals)`` (outward unit normals), object frame.
"""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluator import protocol as P
from evaluator.dataset import MANIFEST_NAME, ObjectGT, SceneGT, object_gt
from evaluator.geometry import voxel_down_sample

# --------------------------------------------------------------------------- shapes


@dataclass
class Shape:
    """An object's point data in its own frame: ``model`` (raw ``nontextured.ply`` vertices,
    voxelised by the evaluator), ``dense`` (dense cloud as stored) and ``normals`` (outward unit
    normals of the dense points)."""

    model: np.ndarray
    dense: np.ndarray
    normals: np.ndarray


def _face_grid(a: float, b: float, density: float, rng: np.random.Generator | None,
               jitter: float) -> np.ndarray:
    """Points on the rectangle [−a/2, a/2] × [−b/2, b/2] (metres), at least ``density`` per mm².

    A regular grid of cells, one point per cell, each moved by up to ``jitter`` × half a cell
    (uniformly, staying inside its cell) when ``rng`` is given.
    """
    h = 1e-3 / np.sqrt(density)  # cell side (m) for `density` points per mm²
    na, nb = max(int(np.ceil(a / h)), 1), max(int(np.ceil(b / h)), 1)
    ca, cb = a / na, b / nb
    u = (np.arange(na) + 0.5) * ca - a / 2
    v = (np.arange(nb) + 0.5) * cb - b / 2
    uu, vv = np.meshgrid(u, v, indexing="ij")
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1)
    if rng is not None and jitter > 0:
        pts += rng.uniform(-0.5, 0.5, size=pts.shape) * jitter * np.array([ca, cb])
    return pts


def box_surface(size: Sequence[float], *, top_density: float, side_density: float | None = None,
                rng: np.random.Generator | None = None, jitter: float = 0.5,
                faces: Sequence[str] = ("top", "bottom", "+x", "-x", "+y", "-y")) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples of an axis-aligned box ``size = (sx, sy, sz)`` (m), bottom face centred at
    the origin (z from 0 to sz). ``top_density`` points/mm² on the top face, ``side_density``
    (default: the same) on the other faces listed in ``faces``. Returns (points, normals)."""
    sx, sy, sz = (float(s) for s in size)
    side_density = top_density if side_density is None else side_density
    out_p, out_n = [], []
    for face in faces:
        dens = top_density if face == "top" else side_density
        if face in ("top", "bottom"):
            uv = _face_grid(sx, sy, dens, rng, jitter)
            z = sz if face == "top" else 0.0
            p = np.column_stack([uv[:, 0], uv[:, 1], np.full(len(uv), z)])
            n = np.array([0.0, 0.0, 1.0 if face == "top" else -1.0])
        elif face in ("+x", "-x"):
            uv = _face_grid(sy, sz, dens, rng, jitter)
            x = sx / 2 if face == "+x" else -sx / 2
            p = np.column_stack([np.full(len(uv), x), uv[:, 0], uv[:, 1] + sz / 2])
            n = np.array([1.0 if face == "+x" else -1.0, 0.0, 0.0])
        elif face in ("+y", "-y"):
            uv = _face_grid(sx, sz, dens, rng, jitter)
            y = sy / 2 if face == "+y" else -sy / 2
            p = np.column_stack([uv[:, 0], np.full(len(uv), y), uv[:, 1] + sz / 2])
            n = np.array([0.0, 1.0 if face == "+y" else -1.0, 0.0])
        else:
            raise ValueError(f"unknown face {face!r}")
        out_p.append(p)
        out_n.append(np.broadcast_to(n, p.shape))
    return np.concatenate(out_p), np.concatenate(out_n).copy()


def sphere_surface(radius: float, density: float, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fibonacci-spiral samples of a sphere centred at the origin, ``density`` points per mm²
    on average (optionally rotated randomly by ``rng``). Returns (points, normals)."""
    n = int(np.ceil(4 * np.pi * (radius * 1e3) ** 2 * density))
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5 ** 0.5) * i
    normals = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    if rng is not None:
        q = rng.normal(size=(3, 3))
        Q, _ = np.linalg.qr(q)
        normals = normals @ Q.T
    return normals * radius, normals


def plate_shape(size: float = 0.06, thickness: float = 0.02, *, top_density: float = 8.0,
                side_density: float = 2.0, model_density: float = 1.0, seed: int = 0) -> Shape:
    """A square plate ``size`` × ``size`` × ``thickness`` (m) sitting on its bottom face: the dense
    cloud is ``top_density`` points/mm² on the top face (jittered grid) and ``side_density`` on
    the others; the model is a regular grid of ``model_density`` points/mm² over all faces."""
    rng = np.random.default_rng(seed)
    dense, normals = box_surface((size, size, thickness), top_density=top_density,
                                 side_density=side_density, rng=rng)
    model, _ = box_surface((size, size, thickness), top_density=model_density)
    return Shape(model, dense, normals)


def box_shape(size: Sequence[float], *, top_density: float = 8.0, side_density: float = 2.0,
              model_density: float = 1.0, seed: int = 0) -> Shape:
    """A box (m) standing on its bottom face; densities as in :func:`plate_shape`."""
    rng = np.random.default_rng(seed)
    dense, normals = box_surface(size, top_density=top_density, side_density=side_density, rng=rng)
    model, _ = box_surface(size, top_density=model_density)
    return Shape(model, dense, normals)


def sphere_shape(radius: float, *, density: float = 4.0, model_density: float = 1.0, seed: int = 0) -> Shape:
    """A sphere centred at its object-frame origin."""
    rng = np.random.default_rng(seed)
    dense, normals = sphere_surface(radius, density, rng)
    model, _ = sphere_surface(radius, model_density)
    return Shape(model, dense, normals)


# --------------------------------------------------------------------------- frames


def rigid(R: np.ndarray | None = None, t: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """4×4 float64 rigid transform from a rotation (default identity) and translation (m)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def straight_down_camera(height: float = 0.5) -> np.ndarray:
    """table→camera (4,4) of a camera ``height`` m above the table origin looking straight down
    (camera x = table x, camera y = table −y, camera z = table −z; see the module docstring)."""
    return np.array([[1.0, 0.0, 0.0, 0.0],
                     [0.0, -1.0, 0.0, 0.0],
                     [0.0, 0.0, -1.0, height],
                     [0.0, 0.0, 0.0, 1.0]])


def look_at(eye: Sequence[float], target: Sequence[float] = (0.0, 0.0, 0.0),
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """table→camera (4,4) float64 of a camera at ``eye`` (table frame, m) looking at ``target``:
    camera z = viewing direction, x = z × up (image right), y = z × x (image down)."""
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    f /= np.linalg.norm(f)
    right = np.cross(f, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(right) < 1e-12:  # looking along `up`: use table +y as the hint
        right = np.cross(f, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    R_ct = np.stack([right, down, f], axis=1)  # camera → table rotation (columns = camera axes)
    T = np.eye(4)
    T[:3, :3] = R_ct.T
    T[:3, 3] = -R_ct.T @ eye
    return T


def tilted_camera() -> np.ndarray:
    """table→camera of the default test camera: eye (0, −0.3, 0.5) looking at the table origin."""
    return look_at((0.0, -0.3, 0.5))


def to_camera(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N,3) points through a 4×4 transform, ``[P,1] @ T.T`` (float64 result), with explicit
    float64 FMA chains (:func:`evaluator.exact.transform_f64`): the test data must not depend on
    the host's BLAS kernel."""
    from evaluator.exact import transform_f64

    return np.ascontiguousarray(transform_f64(points, T))


# --------------------------------------------------------------------------- ground truth in memory


def make_object(obj_id: int, shape: Shape, dense_dtype=np.float64) -> ObjectGT:
    """The evaluator's per-object record: the model voxelised at 5 mm, dense cloud as given,
    stored as ``dense_dtype`` (float32 rounds it, as a float32 ``.npz`` would)."""
    return object_gt(obj_id, voxel_down_sample(shape.model, P.VOXEL_SIZE), np.asarray(shape.dense, dtype=dense_dtype))


def make_scene(shapes: Sequence[Shape], object_to_table: Sequence[np.ndarray],
               table_to_camera: np.ndarray | Sequence[np.ndarray], *, obj_ids: Sequence[int] | None = None,
               scene_id: int = 100, camera: str = "realsense", float32: bool = False) -> SceneGT:
    """A :class:`SceneGT` from shapes placed on the table.

    ``object_to_table`` one 4×4 per shape; ``table_to_camera`` one 4×4 (one view) or a sequence
    (one per view). Object→camera poses are ``table_to_camera @ object_to_table`` cast to float32,
    like the dataset's decoded XML poses. ``float32``: dense clouds and ``table_to_camera`` stored
    as float32 (as float32 ``.npz``/pose files give them).
    """
    T_tc = np.asarray(table_to_camera, dtype=np.float64)
    if T_tc.ndim == 2:
        T_tc = T_tc[None]
    obj_ids = list(obj_ids) if obj_ids is not None else list(range(len(shapes)))
    objects = [make_object(i, s, np.float32 if float32 else np.float64) for i, s in zip(obj_ids, shapes)]
    poses = np.stack([np.stack([(T @ np.asarray(o2t)).astype(np.float32) for o2t in object_to_table])
                      for T in T_tc]) if shapes else np.zeros((len(T_tc), 0, 4, 4), np.float32)
    return SceneGT(scene_id, camera, obj_ids, objects, poses, T_tc.astype(np.float32) if float32 else T_tc.copy())


def surface_suction(gt: SceneGT, obj: int, point_obj: Sequence[float], normal_obj: Sequence[float],
                    view: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame (point, unit direction) of a suction on object ``obj`` at the object-frame
    point ``point_obj`` approaching along the outward object-frame normal ``normal_obj``."""
    pose = gt.poses[view, obj].astype(np.float64)
    p = to_camera(np.asarray(point_obj, dtype=np.float64)[None], pose)[0]
    d = pose[:3, :3] @ np.asarray(normal_obj, dtype=np.float64)
    return p, d / np.linalg.norm(d)


def rows(scores: Sequence[float], directions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N,7) submission rows: score, direction (camera frame), point (camera frame, m)."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1, 1)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.hstack([s, d, p])


# --------------------------------------------------------------------------- dataset on disk


def write_ply(path: Path, points: np.ndarray) -> None:
    """Binary little-endian PLY with double x, y, z vertex properties."""
    pts = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    header = ("ply\nformat binary_little_endian 1.0\ncomment suctionboard test model\n"
              f"element vertex {len(pts)}\nproperty double x\nproperty double y\nproperty double z\n"
              "end_header\n").encode("ascii")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(header + pts.tobytes())


def write_object(root: Path, obj_id: int, shape: Shape) -> None:
    """``models/NNN/nontextured.ply`` and ``dense_point_clouds/NNN.npz`` (key ``points``)."""
    write_ply(root / "models" / f"{obj_id:03d}" / "nontextured.ply", shape.model)
    d = root / "dense_point_clouds"
    d.mkdir(parents=True, exist_ok=True)
    np.savez(d / f"{obj_id:03d}.npz", points=np.asarray(shape.dense, dtype=np.float64))


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w ≥ 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


def annotation_xml(obj_ids: Sequence[int], poses: np.ndarray, decimals: int = 4) -> str:
    """The text of one view's ``XXXX.xml``: a ``<scene>`` of ``<obj>`` entries whose fields are, by
    position, obj_id, obj_name, obj_path, pos_in_world "x y z", ori_in_world "w x y z"
    (quaternion written with ``decimals`` digits, as the official files have 4)."""
    parts = ["<scene>"]
    for oid, T in zip(obj_ids, poses):
        T = np.asarray(T, dtype=np.float64)
        q = matrix_to_quaternion(T[:3, :3])
        pos = " ".join(f"{v:.8f}" for v in T[:3, 3])
        ori = " ".join(f"{v:.{decimals}f}" for v in q)
        parts.append(
            f"  <obj>\n    <obj_id>{oid}</obj_id>\n    <obj_name>{oid:03d}.ply</obj_name>\n"
            f"    <obj_path>models/{oid:03d}/nontextured.ply</obj_path>\n"
            f"    <pos_in_world>{pos}</pos_in_world>\n    <ori_in_world>{ori}</ori_in_world>\n  </obj>")
    parts.append("</scene>\n")
    return "\n".join(parts)


def write_scene(root: Path, scene_id: int, obj_ids: Sequence[int], object_to_table: Sequence[np.ndarray],
                cam0_wrt_table: np.ndarray, camera_poses: np.ndarray, camera: str = "realsense",
                decimals: int = 4) -> Path:
    """One scene and camera in the official layout: ``annotations/XXXX.xml`` per view
    (object→camera_v = inv(cam0_wrt_table @ camera_poses[v]) @ object_to_table),
    ``camera_poses.npy`` (V,4,4) camera v → camera 0 and ``cam0_wrt_table.npy`` (4,4)."""
    d = root / "scenes" / P.scene_dir(scene_id) / camera
    (d / "annotations").mkdir(parents=True, exist_ok=True)
    np.save(d / "camera_poses.npy", np.asarray(camera_poses))
    np.save(d / "cam0_wrt_table.npy", np.asarray(cam0_wrt_table))
    for v in range(len(camera_poses)):
        T_tc = np.linalg.inv(np.asarray(cam0_wrt_table) @ np.asarray(camera_poses[v]))
        poses = [T_tc @ np.asarray(o2t) for o2t in object_to_table]
        (d / "annotations" / f"{P.view_name(v)}.xml").write_text(annotation_xml(obj_ids, poses, decimals))
    return d


def write_manifest(root: Path, splits: Mapping[str, Sequence[int]], views_per_scene: int,
                   cameras: Sequence[str] = ("realsense",), **extra) -> None:
    """``benchmark.json`` declaring the splits (split → scene ids) and views per scene."""
    d = {"name": "unit-test-benchmark", "version": "test", "protocol": P.PROTOCOL_ID, "cameras": list(cameras),
         "splits": {k: list(v) for k, v in splits.items()}, "views_per_scene": int(views_per_scene),
         "image_size": None, **extra}
    root.mkdir(parents=True, exist_ok=True)
    (root / MANIFEST_NAME).write_text(json.dumps(d, indent=1))


def write_tiny_dataset(root: Path, *, views: int = 2, scenes: Sequence[int] = (100,),
                       camera: str = "realsense", manifest: bool = True) -> dict:
    """A two-object dataset (plate id 0, box id 1) in the official layout.

    Camera 0 is :func:`tilted_camera`; camera v is camera 0 rotated by 0.05·v rad about its own
    optical axis. Returns ``{"shapes", "obj_ids", "object_to_table", "cam0_wrt_table", "camera_poses"}``.
    """
    root = Path(root)
    shapes = {0: plate_shape(0.06, 0.02, top_density=4.0, side_density=1.0),
              1: box_shape((0.04, 0.04, 0.05), top_density=4.0, side_density=1.0, seed=1)}
    for oid, s in shapes.items():
        write_object(root, oid, s)
    o2t = [rigid(rot_z(0.3), (-0.05, 0.02, 0.0)), rigid(rot_z(-0.7), (0.06, -0.03, 0.0))]
    cam0_wrt_table = np.linalg.inv(tilted_camera())
    camera_poses = np.stack([rigid(rot_z(0.05 * v)) for v in range(views)])
    for s in scenes:
        write_scene(root, s, list(shapes), o2t, cam0_wrt_table, camera_poses, camera)
    if manifest:
        splits = {"train": [], "test_seen": [], "test_similar": [], "test_novel": []}
        for s in scenes:
            splits[P.split_of_scene(s)].append(int(s))
        write_manifest(root, splits, views, cameras=(camera,))
    return {"shapes": shapes, "obj_ids": list(shapes), "object_to_table": o2t,
            "cam0_wrt_table": cam0_wrt_table, "camera_poses": camera_poses}


# --------------------------------------------------------------------------- submissions on disk


def save_member(root: Path, member: str, arr: np.ndarray | None = None, **named: np.ndarray) -> Path:
    """Write ``root/member`` with ``np.savez(path, arr)`` (key ``arr_0``) or with named arrays."""
    path = Path(root) / member
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:  # a file handle: np.savez would append ".npz" to other names
        if arr is not None:
            np.savez(fh, arr)
        else:
            np.savez(fh, **named)
    return path


def write_submission(root: Path, views: Mapping[tuple[int, int], np.ndarray], camera: str = "realsense",
                     split: str | None = None) -> Path:
    """A dump folder: ``<split>/scene_XXXX/<camera>/suction/XXXX.npz`` for each (scene, view)."""
    from evaluator.submission import view_member

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for (scene, view), arr in views.items():
        save_member(root, view_member(scene, camera, view, split), arr)
    return root


def valid_rows(n: int = 5, seed: int = 0) -> np.ndarray:
    """(n,7) valid, tie-free rows: unit directions, points 0.4–0.6 m in front of the camera."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p = rng.uniform(-0.1, 0.1, size=(n, 3)) + np.array([0.0, 0.0, 0.5])
    return rows(rng.permutation(n) / max(n, 1) + 0.01, d, p)


def _files(src: Path) -> list[Path]:
    return sorted(p for p in Path(src).rglob("*") if p.is_file())


def make_zip(src: Path, dst: Path, top: str | None = None,
             compression: int = zipfile.ZIP_DEFLATED) -> Path:
    """Zip the tree under ``src`` (member names relative to it, optionally inside ``top/``)."""
    with zipfile.ZipFile(dst, "w", compression=compression) as z:
        for f in _files(src):
            rel = f.relative_to(src).as_posix()
            z.write(f, f"{top}/{rel}" if top else rel)
    return dst


def make_tar(src: Path, dst: Path, top: str | None = None, gz: bool = False) -> Path:
    """Tar (optionally gzip) the tree under ``src``."""
    with tarfile.open(dst, "w:gz" if gz else "w") as t:
        for f in _files(src):
            rel = f.relative_to(src).as_posix()
            t.add(f, f"{top}/{rel}" if top else rel)
    return dst


def npz_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, arr)
    return buf.getvalue()
