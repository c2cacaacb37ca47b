"""Public export: what participants get, without the hidden test ground truth.

Kept: images (rgb, depth, label), intrinsics (``camK.npy``, meta ``intrinsic_matrix``/``factor_depth``/
``cls_indexes``), ``object_id_list.txt``, the train scenes complete, and the models and dense clouds of
the *seen* objects. Left out for test scenes: ``annotations/``, ``camera_poses.npy``,
``cam0_wrt_table.npy``, ``rs_wrt_kn.npy`` and the ``poses`` of ``meta/*.mat``; and every non-seen
object's model. The manifest is copied (same ``gt_sha256``, naming the hidden test set) and marked public.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from evaluator import protocol as P

HIDDEN_SCENE_FILES = ("camera_poses.npy", "cam0_wrt_table.npy")


def public_objects(root: Path, manifest: dict) -> list[int]:
    """Object ids that may be published: the seen pool (or, without pools, the train scenes' objects)."""
    objects = manifest.get("extra", {}).get("objects")
    if objects:
        return sorted(int(k) for k, v in objects.items() if v.get("pool") == "seen")
    ids: set[int] = set()
    for s in manifest.get("splits", {}).get("train", []):
        f = root / "scenes" / P.scene_dir(s) / "object_id_list.txt"
        if f.is_file():
            ids.update(int(x) for x in f.read_text().split())
    return sorted(ids)


def _copy_tree(src: Path, dst: Path) -> None:
    shutil.copytree(src, dst, dirs_exist_ok=True, copy_function=shutil.copyfile)


def _strip_meta(src: Path, dst: Path) -> None:
    import scipy.io

    from evaluator.synth.writers import write_mat

    data = {k: v for k, v in scipy.io.loadmat(src).items() if not k.startswith("__") and k != "poses"}
    write_mat(dst, data)


def export_public(data: str | Path, out: str | Path, progress: bool = True) -> Path:
    """Write the public part of the benchmark at ``data`` into ``out`` (a new or empty folder)."""
    from tqdm import tqdm

    from evaluator.dataset import MANIFEST_NAME

    root, dst = Path(data), Path(out)
    if dst.exists() and any(dst.iterdir()):
        raise FileExistsError(f"{dst} exists and is not empty")
    if dst.resolve() == root.resolve():
        raise ValueError("the public export must not overwrite the full dataset")
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    if manifest.get("extra", {}).get("eval_only"):
        raise ValueError(f"{root} was generated with --eval-only: it has no images to export")
    test_scenes = {s for split in P.TEST_SPLITS for s in manifest["splits"].get(split, [])}
    dst.mkdir(parents=True, exist_ok=True)
    for obj_id in public_objects(root, manifest):
        _copy_tree(root / "models" / f"{obj_id:03d}", dst / "models" / f"{obj_id:03d}")
        (dst / "dense_point_clouds").mkdir(exist_ok=True)
        shutil.copyfile(root / "dense_point_clouds" / f"{obj_id:03d}.npz", dst / "dense_point_clouds" / f"{obj_id:03d}.npz")
    scenes = [s for ids in manifest["splits"].values() for s in ids]
    for scene_id in tqdm(scenes, desc="export", unit="scene", disable=not progress):
        src_s, dst_s = root / "scenes" / P.scene_dir(scene_id), dst / "scenes" / P.scene_dir(scene_id)
        if scene_id not in test_scenes:
            _copy_tree(src_s, dst_s)
            continue
        dst_s.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src_s / "object_id_list.txt", dst_s / "object_id_list.txt")
        for cam in manifest["cameras"]:
            sc, dc = src_s / cam, dst_s / cam
            dc.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(sc / "camK.npy", dc / "camK.npy")
            for sub in ("rgb", "depth", "label"):
                _copy_tree(sc / sub, dc / sub)
            (dc / "meta").mkdir(exist_ok=True)
            for mat in sorted((sc / "meta").glob("*.mat")):
                _strip_meta(mat, dc / "meta" / mat.name)
    public = dict(manifest)
    public["extra"] = {**manifest.get("extra", {}), "public": True}
    public["extra"].pop("scene_objects", None)
    public["extra"]["objects"] = {k: v for k, v in manifest.get("extra", {}).get("objects", {}).items()
                                  if v.get("pool") == "seen"}
    (dst / MANIFEST_NAME).write_text(json.dumps(public, indent=2) + "\n")
    return dst
