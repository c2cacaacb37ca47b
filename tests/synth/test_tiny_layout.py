"""The tiny preset (session fixture ``tiny_dataset``) against the official layout, file by file."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from evaluator import protocol as P
from evaluator.baselines.png import read_png

MANIFEST_KEYS = {"name", "version", "protocol", "seed", "preset", "cameras", "splits", "views_per_scene",
                 "image_size", "gt_sha256", "extra"}
NUM = r"-?\d+\.\d{4}"


@pytest.fixture(scope="module")
def manifest(tiny_dataset: Path) -> dict:
    return json.loads((tiny_dataset / "benchmark.json").read_text())


def _scenes(manifest: dict) -> list[int]:
    return [s for ids in manifest["splits"].values() for s in ids]


def test_manifest(manifest, tiny_dataset):
    from evaluator.dataset import Manifest, ground_truth_sha256

    assert set(manifest) >= MANIFEST_KEYS
    assert manifest["protocol"] == P.PROTOCOL_ID and manifest["preset"] == "tiny" and manifest["seed"] == 0
    assert set(manifest["cameras"]) == set(P.CAMERAS)
    assert set(manifest["splits"]) == {"train", *P.TEST_SPLITS}
    for split, ids in manifest["splits"].items():
        assert ids and all(P.split_of_scene(s) == split for s in ids)
    assert 4 <= manifest["views_per_scene"] <= 8
    assert re.fullmatch(r"[0-9a-f]{64}", manifest["gt_sha256"])
    assert ground_truth_sha256(tiny_dataset, Manifest.from_dict(manifest)) == manifest["gt_sha256"]


def test_objects_files(manifest, tiny_dataset):
    from evaluator.plyio import read_ply_points

    used = {int(x) for s in _scenes(manifest)
            for x in (tiny_dataset / "scenes" / P.scene_dir(s) / "object_id_list.txt").read_text().split()}
    on_disk = {int(p.name) for p in (tiny_dataset / "models").iterdir()}
    assert used <= on_disk and {int(k) for k in manifest["extra"]["objects"]} == on_disk
    for obj in sorted(used):
        ply = read_ply_points(tiny_dataset / "models" / f"{obj:03d}" / "nontextured.ply")
        assert (tiny_dataset / "models" / f"{obj:03d}" / "textured.obj").is_file()
        with np.load(tiny_dataset / "dense_point_clouds" / f"{obj:03d}.npz") as z:
            assert set(z.files) == {"points", "normals"}
            pts, nrm = z["points"], z["normals"]
        assert pts.dtype == np.float64 and pts.shape == nrm.shape and pts.shape[1] == 3
        assert 10_000 < len(pts) < 300_000 and 300 < len(ply) < 20_000
        assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
        extent = pts.max(axis=0) - pts.min(axis=0)
        assert 0.035 < extent.max() <= 0.2 + 1e-9
        # the ~2 mm model cloud lies on the dense surface
        assert np.abs(ply.min(axis=0) - pts.min(axis=0)).max() < 0.003


def test_scene_camera_files(manifest, tiny_dataset):
    views = manifest["views_per_scene"]
    w, h = manifest["image_size"]
    for s in _scenes(manifest):
        sdir = tiny_dataset / "scenes" / P.scene_dir(s)
        ids = [int(x) for x in (sdir / "object_id_list.txt").read_text().split()]
        assert 3 <= len(ids) <= 12 and len(set(ids)) == len(ids)
        assert np.load(sdir / "rs_wrt_kn.npy").shape == (views, 4, 4)
        for cam in manifest["cameras"]:
            d = sdir / cam
            K = np.load(d / "camK.npy")
            assert K.shape == (3, 3) and 0 < K[0, 2] < w and 0 < K[1, 2] < h
            poses = np.load(d / "camera_poses.npy")
            assert poses.shape == (views, 4, 4) and np.allclose(poses[0], np.eye(4))
            assert np.load(d / "cam0_wrt_table.npy").shape == (4, 4)
            for sub, ext in (("annotations", "xml"), ("depth", "png"), ("rgb", "png"), ("label", "png"), ("meta", "mat")):
                names = sorted(p.name for p in (d / sub).iterdir())
                assert names == [f"{v:04d}.{ext}" for v in range(views)], (d, sub)
            for v in (0, views - 1):
                root = ET.parse(d / "annotations" / f"{v:04d}.xml").getroot()
                assert [int(o[0].text) for o in root] == ids
                for o in root:
                    assert [c.tag for c in o] == ["obj_id", "obj_name", "obj_path", "pos_in_world", "ori_in_world"]
                    assert re.fullmatch(f"{NUM} {NUM} {NUM}", o[3].text)
                    assert re.fullmatch(f"{NUM} {NUM} {NUM} {NUM}", o[4].text)
                depth, rgb, label = (read_png(d / sub / f"{v:04d}.png") for sub in ("depth", "rgb", "label"))
                assert depth.dtype == np.uint16 and depth.shape == (h, w)
                assert rgb.dtype == np.uint8 and rgb.shape == (h, w, 3)
                assert label.dtype == np.uint8 and label.shape == (h, w)
                assert set(np.unique(label)) <= {0, *(i + 1 for i in ids)}
                assert len(np.unique(label)) >= 3  # objects are in view
                assert 300 < np.median(depth[depth > 0]) < 1200  # millimetres
                meta = scipy.io.loadmat(d / "meta" / f"{v:04d}.mat")
                assert np.allclose(meta["intrinsic_matrix"], K) and meta["factor_depth"][0, 0] == 1000
                assert meta["cls_indexes"].tolist() == [[i + 1 for i in ids]]
                assert meta["poses"].shape == (3, 4, len(ids))


def test_annotations_agree_with_camera_poses_and_rest_on_the_table(manifest, tiny_dataset):
    """The object->camera pose of every view equals (table->camera) @ (object->table), objects at z >= 0."""
    from evaluator.dataset import Dataset

    ds = Dataset(tiny_dataset)
    for s in _scenes(manifest):
        world = None
        for cam in manifest["cameras"]:
            gt = ds.load_scene(s, cam)
            cam_to_table = np.linalg.inv(gt.table_to_camera)  # (V,4,4)
            obj_to_table = cam_to_table[:, None] @ gt.poses.astype(np.float64)  # (V,n,4,4)
            assert np.abs(obj_to_table - obj_to_table[0]).max() < 2e-3  # static scene, 4-decimal XML
            world = obj_to_table[0] if world is None else world
            assert np.abs(obj_to_table[0] - world).max() < 2e-3  # both cameras see the same scene
            lows = []
            for obj, T in zip(gt.objects, obj_to_table[0]):
                z = (obj.dense @ T[:3, :3].T + T[:3, 3])[:, 2]
                lows.append(z.min())
                assert z.min() > -0.002, (s, obj.obj_id, z.min())  # on, not in, the table
            assert min(lows) < 0.003  # something touches the table


def test_depth_and_label_match_the_annotation(manifest, tiny_dataset):
    """Back-projected depth pixels of an object's label lie on that object's posed dense cloud."""
    from scipy.spatial import cKDTree

    from evaluator.dataset import Dataset

    ds = Dataset(tiny_dataset)
    s = manifest["splits"]["test_seen"][0]
    for cam in manifest["cameras"]:
        gt = ds.load_scene(s, cam)
        d = tiny_dataset / "scenes" / P.scene_dir(s) / cam
        K = np.load(d / "camK.npy")
        v = gt.num_views - 1
        depth = read_png(d / "depth" / f"{v:04d}.png").astype(np.float64) / 1000.0
        label = read_png(d / "label" / f"{v:04d}.png")
        for k, (obj_id, obj) in enumerate(zip(gt.obj_ids, gt.objects)):
            vv, uu = np.nonzero((label == obj_id + 1) & (depth > 0))
            if len(uu) < 50:
                continue
            z = depth[vv, uu]
            pts = np.column_stack([(uu + 0.5 - K[0, 2]) / K[0, 0] * z, (vv + 0.5 - K[1, 2]) / K[1, 1] * z, z])
            T = gt.poses[v, k].astype(np.float64)
            dist, _ = cKDTree(obj.dense @ T[:3, :3].T + T[:3, 3]).query(pts)
            assert np.median(dist) < 0.002 and np.quantile(dist, 0.95) < 0.006, (cam, obj_id)


def test_pools_follow_the_splits(manifest):
    objects = manifest["extra"]["objects"]
    pool = {"train": "seen", "test_seen": "seen", "test_similar": "similar", "test_novel": "novel"}
    for split, ids in manifest["splits"].items():
        for s in ids:
            for obj in manifest["extra"]["scene_objects"][P.scene_dir(s)]:
                assert objects[f"{obj:03d}"]["pool"] == pool[split]


def test_images_decode_to_the_arrays_the_writer_encoded(manifest, tiny_dataset):
    """Pillow on both sides: every image of the first scene's first view decodes (``read_png``) to
    the array whose encoding (``writers.encode_png``) is the file, byte for byte."""
    from evaluator.synth.writers import encode_png

    scene = _scenes(manifest)[0]
    d = tiny_dataset / "scenes" / P.scene_dir(scene) / manifest["cameras"][0]
    for sub, dtype in (("depth", np.uint16), ("rgb", np.uint8), ("label", np.uint8)):
        path = d / sub / "0000.png"
        image = read_png(path)
        assert image.dtype == dtype
        assert encode_png(image) == path.read_bytes(), sub
