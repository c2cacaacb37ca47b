"""Reading a benchmark in the official SuctionNet layout (PROTOCOL.md §2), plus its manifest.

Layout (``root`` = dataset folder)::

    benchmark.json                                  optional SuctionBoard manifest
    models/NNN/nontextured.ply                      object model, vertex positions (object frame)
    dense_point_clouds/NNN.npz                      key ``points`` (M,3), object frame
    scenes/scene_XXXX/<camera>/annotations/XXXX.xml object→camera poses of that view
    scenes/scene_XXXX/<camera>/camera_poses.npy     (V,4,4) camera i → camera 0
    scenes/scene_XXXX/<camera>/cam0_wrt_table.npy   (4,4) camera 0 → table

Without a manifest the official benchmark is assumed (scenes 100–189, 256 views).
"""

from __future__ import annotations

import hashlib
import json
import threading
import xml.etree.ElementTree as ET
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import protocol as P
from .fma import matmul
from .geometry import pose_from_annotation, table_grid, voxel_down_sample
from .plyio import read_ply_points

MANIFEST_NAME = "benchmark.json"


class DatasetError(RuntimeError):
    """A dataset file is missing or malformed; the message names the file."""


# --------------------------------------------------------------------------- manifest
@dataclass
class Manifest:
    """What a benchmark declares: cameras, splits → scene ids, views per scene, GT hash."""

    name: str = "suctionnet-1billion"
    version: str = "official"
    protocol: str = P.PROTOCOL_ID
    seed: int | None = None
    preset: str | None = None
    cameras: tuple[str, ...] = P.CAMERAS
    splits: dict[str, list[int]] = field(default_factory=lambda: {k: list(v) for k, v in P.OFFICIAL_SPLITS.items()})
    views_per_scene: int = P.OFFICIAL_VIEWS
    image_size: tuple[int, int] | None = (1280, 720)
    gt_sha256: str | None = None
    extra: dict = field(default_factory=dict)

    @classmethod
    def official(cls) -> Manifest:
        return cls()

    @classmethod
    def from_dict(cls, d: dict) -> Manifest:
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in known}
        extra = dict(d.get("extra", {}))
        extra.update({k: v for k, v in d.items() if k not in known})
        kw["extra"] = extra
        if "cameras" in kw:
            kw["cameras"] = tuple(kw["cameras"])
        if "splits" in kw:
            kw["splits"] = {str(k): [int(s) for s in v] for k, v in kw["splits"].items()}
        if kw.get("image_size") is not None:
            kw["image_size"] = tuple(int(v) for v in kw["image_size"])
        return cls(**kw)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        if self.image_size is not None:
            d["image_size"] = list(self.image_size)
        return d

    def test_scenes(self) -> list[int]:
        """All test scene ids, split by split in protocol order (seen, similar, novel)."""
        out: list[int] = []
        for split in P.TEST_SPLITS:
            out.extend(self.splits.get(split, []))
        return out

    def split_of(self, scene_id: int) -> str:
        for split, ids in self.splits.items():
            if scene_id in ids:
                return split
        return P.split_of_scene(scene_id)


def load_manifest(root: str | Path) -> Manifest:
    """The manifest of a dataset folder (the official benchmark if it has no ``benchmark.json``)."""
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        return Manifest.official()
    try:
        return Manifest.from_dict(json.loads(path.read_text()))
    except (ValueError, TypeError) as exc:
        raise DatasetError(f"{path}: invalid manifest: {exc}") from exc


def ground_truth_files(root: str | Path, manifest: Manifest) -> list[Path]:
    """The hidden ground-truth files of a benchmark, sorted: every test scene's annotations and
    camera poses for each camera, and every object model / dense cloud."""
    root = Path(root)
    files: list[Path] = []
    for scene in sorted(manifest.test_scenes()):
        for cam in manifest.cameras:
            d = root / "scenes" / P.scene_dir(scene) / cam
            files.extend(sorted((d / "annotations").glob("*.xml")))
            files.extend(p for p in (d / "camera_poses.npy", d / "cam0_wrt_table.npy") if p.is_file())
    files.extend(sorted((root / "models").glob("*/nontextured.ply")))
    files.extend(sorted((root / "dense_point_clouds").glob("*.npz")))
    return files


def ground_truth_sha256(root: str | Path, manifest: Manifest) -> str:
    """SHA-256 over the ground-truth files (relative path and content of each, in sorted order)."""
    root = Path(root)
    h = hashlib.sha256()
    for f in ground_truth_files(root, manifest):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


# --------------------------------------------------------------------------- annotations
def read_annotation_xml(path: str | Path) -> tuple[list[int], np.ndarray]:
    """Object ids (XML order) and float32 (n,4,4) object→camera poses of one view's XML.

    Each ``<obj>`` child's fields are read by position: [0] obj_id, [3] position, [4] quaternion wxyz.
    """
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DatasetError(f"{path}: cannot read annotation: {exc}") from exc
    ids: list[int] = []
    poses: list[np.ndarray] = []
    for obj in root:
        fields = list(obj)
        try:
            ids.append(int(fields[0].text))
            pos = np.array([float(v) for v in fields[3].text.split()])
            quat = np.array([float(v) for v in fields[4].text.split()])
        except (IndexError, ValueError, AttributeError) as exc:
            raise DatasetError(f"{path}: malformed <obj> entry: {exc}") from exc
        poses.append(pose_from_annotation(pos, quat))
    return ids, (np.stack(poses) if poses else np.zeros((0, 4, 4), np.float32))


# --------------------------------------------------------------------------- objects
#: edge (m) of the cells that group an object's model points for the nearest-point search
MODEL_CLUSTER_CELL = 0.02
#: voxel edge (m) of an object's dense index (:class:`evaluator.spatial.VoxelIndex`)
DENSE_INDEX_CELL = 0.004

@dataclass
class ObjectGT:
    """Per-object ground truth in the OBJECT frame (metres), shared by every scene it appears in.

    ``model`` voxelised ``nontextured.ply`` (M,3); ``dense`` (D,3) float64 values of the dense
    cloud (any order: it becomes the index's voxel order); ``stored`` (D,3) the dense cloud exactly
    as stored — its dtype and its order, which the official arithmetic depends on (PROTOCOL §2,
    §4.5, §4.6; defaults to ``dense``); ``dense_mean`` (3,) float64 mean of the dense cloud (pairwise
    per column); ``dense_index`` a :class:`evaluator.spatial.VoxelIndex` over ``dense`` (built
    lazily); ``dense_radius`` max distance of a dense point from ``dense_mean``.
    """

    obj_id: int
    model: np.ndarray
    dense: np.ndarray
    dense_mean: np.ndarray
    dense_radius: float
    stored: np.ndarray | None = None
    _index: object = None
    _clusters: tuple | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def __post_init__(self) -> None:
        if self.stored is None:
            self.stored = self.dense

    @property
    def float32_cloud(self) -> bool:
        """Whether the dense cloud is stored as float32 (transformed and averaged in float32)."""
        return self.stored.dtype == np.float32

    @property
    def dense_index(self):
        if self._index is None:
            from .spatial import VoxelIndex

            with self._lock:
                if self._index is None:
                    index = VoxelIndex(self.dense, DENSE_INDEX_CELL)
                    # the index holds the same points in voxel order; keep one copy only
                    # (the order of a dense cloud carries no meaning in the protocol)
                    self.dense = index.points
                    self._index = index
        return self._index

    @property
    def model_clusters(self) -> tuple[np.ndarray, np.ndarray]:
        """``model`` grouped into cells of :data:`MODEL_CLUSTER_CELL` m (object frame), for the
        compiled nearest-point search: ``order`` (M,) point indices cell by cell (increasing
        within a cell) and ``offsets`` (C+1,) into it. Built on first use."""
        if self._clusters is None:
            m = self.model
            if m.shape[0] == 0:
                self._clusters = (np.zeros(0, np.int64), np.zeros(1, np.int64))
            else:
                k = np.floor((m - m.min(axis=0)) / MODEL_CLUSTER_CELL).astype(np.int64)
                key = (k[:, 0] * (k[:, 1].max() + 1) + k[:, 1]) * (k[:, 2].max() + 1) + k[:, 2]
                order = np.argsort(key, kind="stable")
                sk = key[order]
                starts = np.flatnonzero(np.concatenate([[True], sk[1:] != sk[:-1]]))
                self._clusters = (order.astype(np.int64), np.append(starts, m.shape[0]).astype(np.int64))
        return self._clusters

    @property
    def nbytes(self) -> int:
        extra = self.stored.nbytes if self.stored is not self.dense else 0
        return self.model.nbytes + self.dense.nbytes + extra + 64 * 1024


def load_object(root: str | Path, obj_id: int) -> ObjectGT:
    """Read and voxelise one object (PROTOCOL §2, §3)."""
    root = Path(root)
    ply = root / "models" / f"{obj_id:03d}" / "nontextured.ply"
    npz = root / "dense_point_clouds" / f"{obj_id:03d}.npz"
    if not ply.is_file():
        raise DatasetError(f"missing object model {ply}")
    if not npz.is_file():
        raise DatasetError(f"missing dense point cloud {npz}")
    model = voxel_down_sample(read_ply_points(ply), P.VOXEL_SIZE)
    try:
        with np.load(npz) as z:
            stored = np.asarray(z["points"])
    except (OSError, KeyError, ValueError) as exc:
        raise DatasetError(f"{npz}: cannot read key 'points': {exc}") from exc
    if stored.dtype not in (np.float32, np.float64) or stored.ndim != 2 or stored.shape[1] != 3:
        raise DatasetError(f"{npz}: key 'points' must be (M, 3) float32 or float64, got {stored.dtype} {stored.shape}")
    return object_gt(obj_id, model, stored)


def object_gt(obj_id: int, model: np.ndarray, stored: np.ndarray) -> ObjectGT:
    """An :class:`ObjectGT` from a voxelised model and the dense cloud as stored (float32 or
    float64, object frame, metres): its float64 values, pairwise column mean and radius."""
    stored = np.ascontiguousarray(stored)
    dense = stored.astype(np.float64)  # exact widening (a new array even for float64: the index reorders it)
    mean = np.array([np.add.reduce(np.ascontiguousarray(dense[:, i])) for i in range(3)]) / len(dense) \
        if len(dense) else np.zeros(3)
    radius = float(np.sqrt(((dense - mean) ** 2).sum(axis=1).max())) if len(dense) else 0.0
    return ObjectGT(obj_id=obj_id, model=model, dense=dense, dense_mean=mean, dense_radius=radius, stored=stored)


# --------------------------------------------------------------------------- scenes
@dataclass
class SceneGT:
    """Ground truth of one scene and camera.

    ``obj_ids`` XML order of view 0000; ``objects`` the matching :class:`ObjectGT`;
    ``poses`` (V,n,4,4) float32 object→camera per view; ``table_to_camera`` (V,4,4) in the pose
    files' dtype (float32 files give a float32 product and inverse, PROTOCOL §2.2).
    """

    scene_id: int
    camera: str
    obj_ids: list[int]
    objects: list[ObjectGT]
    poses: np.ndarray
    table_to_camera: np.ndarray

    @property
    def num_views(self) -> int:
        return int(self.poses.shape[0])

    @property
    def models(self) -> list[np.ndarray]:
        return [o.model for o in self.objects]

    @property
    def dense(self) -> list[np.ndarray]:
        return [o.dense for o in self.objects]


_TABLE = None


def table_points() -> np.ndarray:
    """The table grid (table frame), computed once per process."""
    global _TABLE
    if _TABLE is None:
        _TABLE = table_grid()
        _TABLE.setflags(write=False)
    return _TABLE


class Dataset:
    """A benchmark folder. Per-object data is cached (bounded by ``cache_bytes``) across scenes."""

    def __init__(self, root: str | Path, *, cache_bytes: int = 4 << 30,
                 index_cache: str | Path | bool | None = None) -> None:
        """``index_cache``: where the derived per-object and per-scene data are cached on disk
        (:func:`evaluator.index_cache.cache_dir`: ``False`` off, a folder, or ``None`` for the
        default); the results are the same either way."""
        from . import index_cache as _ic

        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"dataset folder not found: {self.root}")
        self.manifest = load_manifest(self.root)
        self.cache_bytes = cache_bytes
        self.index_cache_dir = _ic.cache_dir(self.root, index_cache)
        self._objects: OrderedDict[int, ObjectGT] = OrderedDict()
        self._lock = threading.Lock()

    def scene_path(self, scene_id: int, camera: str) -> Path:
        return self.root / "scenes" / P.scene_dir(scene_id) / camera

    def num_views(self, scene_id: int, camera: str) -> int:
        """Views of a scene: the manifest's count (the official 256 without a manifest)."""
        return int(self.manifest.views_per_scene)

    def get_object(self, obj_id: int) -> ObjectGT:
        with self._lock:
            obj = self._objects.get(obj_id)
            if obj is not None:
                self._objects.move_to_end(obj_id)
                return obj
        obj = cached_object(self.root, obj_id, self.index_cache_dir)
        with self._lock:
            self._objects[obj_id] = obj
            total = sum(o.nbytes for o in self._objects.values())
            while total > self.cache_bytes and len(self._objects) > 1:
                _, old = self._objects.popitem(last=False)
                total -= old.nbytes
        return obj

    def load_scene(self, scene_id: int, camera: str, views: int | None = None) -> SceneGT:
        """Poses of every view and the scene's objects (PROTOCOL §2, §2.2)."""
        if camera not in P.CAMERAS:
            raise DatasetError(f"unknown camera {camera!r} (expected one of {', '.join(P.CAMERAS)})")
        d = self.scene_path(scene_id, camera)
        if not d.is_dir():
            raise DatasetError(f"missing scene folder {d}")
        n_views = self.num_views(scene_id, camera) if views is None else views
        for f in (d / "camera_poses.npy", d / "cam0_wrt_table.npy"):
            if not f.is_file():
                raise DatasetError(f"missing {f}")
        obj_ids, poses, table_to_camera = cached_scene_poses(d, n_views, self.index_cache_dir)
        objects = [self.get_object(i) for i in obj_ids]
        return SceneGT(scene_id, camera, obj_ids, objects, poses, table_to_camera)


def read_scene_poses(d: Path, n_views: int) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Object ids (XML order of view 0000), (V,n,4,4) float32 object→camera poses and (V,4,4)
    table→camera transforms of one scene's camera folder ``d`` (PROTOCOL §2, §2.2)."""
    cam_poses_f = d / "camera_poses.npy"
    table_f = d / "cam0_wrt_table.npy"
    camera_poses = np.load(cam_poses_f)
    cam0_wrt_table = np.load(table_f)
    if camera_poses.shape[0] < n_views:
        raise DatasetError(f"{cam_poses_f}: {camera_poses.shape[0]} poses for {n_views} views")
    obj_ids, pose0 = read_annotation_xml(d / "annotations" / "0000.xml")
    poses = np.empty((n_views, len(obj_ids), 4, 4), dtype=np.float32)
    poses[0] = pose0
    for v in range(1, n_views):
        ids_v, poses_v = read_annotation_xml(d / "annotations" / f"{P.view_name(v)}.xml")
        if len(ids_v) != len(obj_ids):
            raise DatasetError(
                f"{d / 'annotations' / P.view_name(v)}.xml: {len(ids_v)} objects, view 0000 has {len(obj_ids)}"
            )
        poses[v] = poses_v
    # the product as the reference machine's BLAS rounds it (explicit FMA chains, any host); the
    # 4×4 inverse is LAPACK's (see docs/EXACTNESS.md: the one call left to the host's numpy)
    table_to_camera = np.stack(
        [np.linalg.inv(matmul(cam0_wrt_table, camera_poses[v])) for v in range(n_views)]
    )
    return obj_ids, poses, table_to_camera


def cached_scene_poses(d: Path, n_views: int, cache: Path | None) -> tuple[list[int], np.ndarray, np.ndarray]:
    """:func:`read_scene_poses` through the on-disk cache ``cache`` (``None``: read directly);
    keyed by the pose files and the first ``n_views`` annotation files."""
    from . import index_cache as _ic

    if cache is None:
        return read_scene_poses(d, n_views)
    base = str(d)  # plain strings: hundreds of paths, pathlib costs more than the stat calls
    files = [f"{base}/camera_poses.npy", f"{base}/cam0_wrt_table.npy"]
    files += [f"{base}/annotations/{P.view_name(v)}.xml" for v in range(n_views)]
    key = _ic.source_key(files, "scene", n_views)

    def build() -> tuple[dict[str, np.ndarray], dict]:
        ids, poses, t2c = read_scene_poses(d, n_views)
        return {"obj_ids": np.asarray(ids, dtype=np.int64).reshape(-1), "poses": poses, "table_to_camera": t2c}, {}

    name = f"{d.parent.name}-{d.name}-{n_views}"
    arrays, _meta = _ic.load_or_build(cache, "scene", name, key, build)
    return [int(i) for i in arrays["obj_ids"]], arrays["poses"], arrays["table_to_camera"]


def cached_object(root: str | Path, obj_id: int, cache: Path | None) -> ObjectGT:
    """:func:`load_object` with its dense index and model clusters built, through the on-disk
    cache ``cache`` (``None``: built in memory, lazily as before); keyed by the model and dense
    files. The cached object's arrays are read-only memory maps."""
    from . import index_cache as _ic
    from .spatial import MAX_CELLS, VoxelIndex

    if cache is None:
        return load_object(root, obj_id)
    root = Path(root)
    files = [root / "models" / f"{obj_id:03d}" / "nontextured.ply", root / "dense_point_clouds" / f"{obj_id:03d}.npz"]
    key = _ic.source_key(files, "object", obj_id, P.VOXEL_SIZE, MODEL_CLUSTER_CELL, MAX_CELLS, DENSE_INDEX_CELL)

    def build() -> tuple[dict[str, np.ndarray], dict]:
        obj = load_object(root, obj_id)
        index_arrays, scalars = obj.dense_index.to_arrays()
        order, offsets = obj.model_clusters
        arrays = {f"index_{k}": v for k, v in index_arrays.items()}
        arrays.update(model=obj.model, stored=obj.stored, dense_mean=obj.dense_mean,
                      clusters_order=order, clusters_offsets=offsets)
        return arrays, {"index": scalars, "dense_radius": obj.dense_radius}

    arrays, meta = _ic.load_or_build(cache, "object", f"{obj_id:03d}", key, build)
    index = VoxelIndex.from_arrays({k[6:]: v for k, v in arrays.items() if k.startswith("index_")}, meta["index"])
    obj = ObjectGT(obj_id=obj_id, model=arrays["model"], dense=index.points,
                   dense_mean=np.array(arrays["dense_mean"], dtype=np.float64), dense_radius=float(meta["dense_radius"]),
                   stored=arrays["stored"])
    obj._index = index
    obj._clusters = (arrays["clusters_order"], arrays["clusters_offsets"])
    return obj
