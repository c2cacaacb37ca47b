"""Build a synthetic benchmark in the official SuctionNet layout (PROTOCOL.md §2).

Output tree (``out``)::

    benchmark.json
    models/NNN/nontextured.ply, textured.obj
    dense_point_clouds/NNN.npz                    points, normals (object frame, m)
    scenes/scene_XXXX/object_id_list.txt, rs_wrt_kn.npy
    scenes/scene_XXXX/<camera>/camK.npy, camera_poses.npy, cam0_wrt_table.npy
    scenes/scene_XXXX/<camera>/{annotations/XXXX.xml, depth/, rgb/, label/ XXXX.png, meta/XXXX.mat}

Everything is a function of (preset, seed): random streams are keyed by (seed, scene, purpose), so a
scene is the same in every preset that contains it, and the catalogue objects never depend on the seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from evaluator import protocol as P
from evaluator.synth import cameras, catalogue, physics, writers
from evaluator.synth.mesh import Mesh
from evaluator.synth.presets import Preset, benchmark_name, get_preset, pool_of_split
from evaluator.synth.render import SceneRenderer
from evaluator.synth.sampling import dense_cloud, drop_points_inside_other_hulls, model_cloud

GENERATOR_VERSION = "2"  # 2: trimesh geometry (areas, sampling, winding, primitives)
MIN_OBJECTS_KEPT = 3


@dataclass(frozen=True)
class ObjectAssets:
    """One catalogue object ready to write: mesh, dense cloud (points, normals) and model cloud (m)."""

    obj_id: int
    mesh: Mesh
    dense_points: np.ndarray
    dense_normals: np.ndarray
    model_points: np.ndarray


@cache
def object_mesh(obj_id: int) -> Mesh:
    """The catalogue mesh of one object (deterministic; cached per process, meshes are small)."""
    return catalogue.build_mesh(obj_id)


def object_assets(obj_id: int) -> ObjectAssets:
    """Mesh and clouds of one catalogue object (deterministic; the clouds are not cached)."""
    mesh = object_mesh(obj_id)
    rng = np.random.default_rng([catalogue.CATALOGUE_VERSION, obj_id, 7])
    points, normals = dense_cloud(mesh, rng)
    if catalogue.catalogue()[obj_id].convex_parts:
        keep = drop_points_inside_other_hulls(mesh, points)
        points, normals = points[keep], normals[keep]
    return ObjectAssets(obj_id, mesh, points, normals, model_cloud(points))


@dataclass(frozen=True)
class SceneLayout:
    """A settled scene: object ids (XML order) and their (n,4,4) object->table poses (m)."""

    scene_id: int
    obj_ids: list[int]
    poses: np.ndarray


def layout_scene(scene_id: int, split: str, preset: Preset, seed: int) -> SceneLayout:
    """Pick objects from the split's pool and settle them on the table (pybullet)."""
    rng = np.random.default_rng([seed, scene_id, 0])
    pool = catalogue.pool_ids(pool_of_split(split))
    lo, hi = preset.objects_per_scene
    for _attempt in range(5):
        n = int(min(rng.integers(lo, hi + 1), len(pool)))
        ids = [int(i) for i in rng.choice(pool, size=n, replace=False)]
        kept, poses = physics.settle([object_mesh(i) for i in ids], rng)
        if len(kept) >= min(MIN_OBJECTS_KEPT, n):
            return SceneLayout(scene_id, [ids[k] for k in kept], poses)
    raise RuntimeError(f"scene {scene_id}: objects kept falling off the table")


def write_object(out: Path, assets: ObjectAssets) -> None:
    d = out / "models" / f"{assets.obj_id:03d}"
    d.mkdir(parents=True, exist_ok=True)
    writers.write_point_ply(d / "nontextured.ply", assets.model_points)
    writers.write_obj(d / "textured.obj", assets.mesh)
    (out / "dense_point_clouds").mkdir(exist_ok=True)
    writers.write_dense_npz(out / "dense_point_clouds" / f"{assets.obj_id:03d}.npz",
                            assets.dense_points, assets.dense_normals)


def camera_trajectory(scene_id: int, camera: str, preset: Preset, seed: int) -> np.ndarray:
    """(V,4,4) camera->table poses of one scene and camera."""
    rng = np.random.default_rng([seed, scene_id, 1 + P.CAMERAS.index(camera)])
    return cameras.trajectory(camera, preset.views, rng)


def write_camera(out: Path, layout: SceneLayout, camera: str, cam_to_table: np.ndarray,
                 preset: Preset, seed: int, renderer: SceneRenderer | None) -> None:
    """Write one scene's camera folder: poses, intrinsics, annotations, images and meta
    (``renderer=None``: no images and no meta, only what the evaluator reads)."""
    d = out / "scenes" / P.scene_dir(layout.scene_id) / camera
    for sub in ("annotations",) + (("depth", "rgb", "label", "meta") if renderer is not None else ()):
        (d / sub).mkdir(parents=True, exist_ok=True)
    K = cameras.intrinsics(camera, preset.image_size)
    writers.write_npy(d / "camK.npy", K)
    writers.write_npy(d / "camera_poses.npy", cameras.relative_to_first(cam_to_table))
    writers.write_npy(d / "cam0_wrt_table.npy", cam_to_table[0])
    cls = np.asarray(layout.obj_ids, dtype=np.int64)[None, :] + 1
    for v in range(preset.views):
        obj_to_cam = np.linalg.inv(cam_to_table[v])[None] @ layout.poses  # (n,4,4)
        name = P.view_name(v)
        (d / "annotations" / f"{name}.xml").write_text(writers.annotation_xml(layout.obj_ids, obj_to_cam))
        if renderer is None:
            continue
        noise = np.random.default_rng([seed, layout.scene_id, 10 + P.CAMERAS.index(camera), v]) if preset.noise else None
        frame = renderer.render(cam_to_table[v], K, preset.image_size, noise)
        depth_mm = np.clip(np.round(frame.depth * 1000.0), 0, 65535).astype(np.uint16)
        writers.write_png(d / "depth" / f"{name}.png", depth_mm)
        writers.write_png(d / "rgb" / f"{name}.png", frame.rgb)
        writers.write_png(d / "label" / f"{name}.png", frame.label)
        writers.write_mat(d / "meta" / f"{name}.mat", {
            "intrinsic_matrix": K,
            "factor_depth": np.array([[1000.0]]),
            "cls_indexes": cls,
            "poses": np.transpose(obj_to_cam[:, :3, :], (1, 2, 0)),
        })


def write_scene(out: Path, lay: SceneLayout, cfg: Preset, seed: int, eval_only: bool = False) -> None:
    """Write one scene folder: object list, both cameras' folders and ``rs_wrt_kn.npy``
    (``eval_only``: no images, see :func:`generate`)."""
    renderer = None if eval_only else SceneRenderer([object_mesh(i) for i in lay.obj_ids], lay.poses, lay.obj_ids)
    sdir = out / "scenes" / P.scene_dir(lay.scene_id)
    sdir.mkdir(parents=True, exist_ok=True)
    (sdir / "object_id_list.txt").write_text("".join(f"{i}\n" for i in lay.obj_ids))
    trajs = {}
    for cam in cfg.cameras:
        trajs[cam] = camera_trajectory(lay.scene_id, cam, cfg, seed)
        write_camera(out, lay, cam, trajs[cam], cfg, seed, renderer)
    if "realsense" in trajs and "kinect" in trajs:
        # realsense camera i -> kinect camera i, per view
        writers.write_npy(sdir / "rs_wrt_kn.npy", np.linalg.inv(trajs["kinect"]) @ trajs["realsense"])


def build_manifest(preset: Preset, seed: int, objects: list[int], layouts: dict[int, SceneLayout]) -> dict:
    """The ``benchmark.json`` content (without ``gt_sha256``)."""
    cat = catalogue.catalogue()
    return {
        "name": benchmark_name(preset),
        "version": f"synth-{GENERATOR_VERSION}.{catalogue.CATALOGUE_VERSION}",
        "protocol": P.PROTOCOL_ID,
        "seed": seed,
        "preset": preset.name,
        "cameras": list(preset.cameras),
        "splits": {k: list(v) for k, v in preset.splits.items()},
        "views_per_scene": preset.views,
        "image_size": list(preset.image_size),
        "gt_sha256": None,
        "extra": {
            "generator": "suctionboard synth",
            "generator_version": GENERATOR_VERSION,
            "catalogue_version": catalogue.CATALOGUE_VERSION,
            "noise": preset.noise,
            "objects": {f"{i:03d}": {"name": cat[i].name, "pool": cat[i].pool, "source": cat[i].kind}
                        for i in objects},
            "scene_objects": {P.scene_dir(s): lay.obj_ids for s, lay in sorted(layouts.items())},
        },
    }


def write_manifest(out: Path, manifest: dict) -> str:
    """Compute the GT hash over the written files, store it, write ``benchmark.json``; return the hash."""
    from evaluator.dataset import MANIFEST_NAME, Manifest, ground_truth_sha256

    manifest = dict(manifest)
    manifest["gt_sha256"] = ground_truth_sha256(out, Manifest.from_dict(manifest))
    (out / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    return manifest["gt_sha256"]


def generate(out_dir: str | Path, preset: str | Preset = "tiny", seed: int = 0, progress: bool = True,
             on_step: Callable[[str, int, int], None] | None = None, eval_only: bool = False) -> Path:
    """Generate a synthetic benchmark into ``out_dir`` and return its path.

    ``eval_only`` writes only what the evaluator reads — models, dense clouds, annotations, camera
    poses (and ``camK.npy``) — and no depth/RGB/label images or meta files: the ground truth (and
    its ``gt_sha256``) is the same as without it, at a fraction of the time and disk. Image-based
    baselines (normal-std, random) and ``export-public`` need the images; ``surface-noise`` and
    ``oracle`` do not.

    ``on_step(stage, done, total)`` (optional) is called as work completes, stage one of
    ``"settle"`` (scenes), ``"objects"``, ``"render"`` (scenes), e.g. to show progress elsewhere.

    ``preset`` is a name in :data:`~evaluator.synth.presets.PRESETS` or a :class:`Preset`. The
    manifest is written last, so a folder with ``benchmark.json`` is complete. An existing
    ``benchmark.json``, ``models/``, ``dense_point_clouds/`` and ``scenes/`` in ``out_dir`` are replaced
    (nothing else there is touched), so stale files never enter the ground-truth hash.
    """
    import shutil

    from tqdm import tqdm

    cfg = get_preset(preset) if isinstance(preset, str) else preset
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmark.json").unlink(missing_ok=True)
    for sub in ("models", "dense_point_clouds", "scenes"):
        if (out / sub).is_dir():
            shutil.rmtree(out / sub)
    t0 = time.perf_counter()
    scenes = [(split, s) for split, ids in cfg.splits.items() for s in ids]
    step = on_step or (lambda _stage, _done, _total: None)
    layouts = {}
    for i, (split, scene_id) in enumerate(tqdm(scenes, desc="settle", unit="scene", disable=not progress)):
        step("settle", i, len(scenes))
        layouts[scene_id] = layout_scene(scene_id, split, cfg, seed)
    used = sorted({i for lay in layouts.values() for i in lay.obj_ids})
    objects = list(range(len(catalogue.catalogue()))) if cfg.all_objects else used
    for i, obj_id in enumerate(tqdm(objects, desc="objects", unit="obj", disable=not progress)):
        step("objects", i, len(objects))
        write_object(out, object_assets(obj_id))
    for i, (_split, scene_id) in enumerate(tqdm(scenes, desc="render", unit="scene", disable=not progress)):
        step("render", i, len(scenes))
        write_scene(out, layouts[scene_id], cfg, seed, eval_only=eval_only)
    step("render", len(scenes), len(scenes))
    manifest = build_manifest(cfg, seed, objects, layouts)
    if eval_only:  # (absent otherwise: manifests of full benchmarks are unchanged)
        manifest["extra"]["eval_only"] = True
    gt = write_manifest(out, manifest)
    if progress:
        print(f"synth {cfg.name}: {len(scenes)} scenes, {len(objects)} objects, "
              f"{cfg.views} views x {len(cfg.cameras)} cameras in {time.perf_counter() - t0:.1f} s; gt_sha256 {gt[:12]}")
    return out
