"""Determinism, public export, realism stats, CLI, and scoring a synthetic benchmark end to end."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from evaluator import protocol as P
from evaluator.synth.presets import Preset

pytestmark = pytest.mark.slow  # bin/run-tests --fast leaves it out: it renders and generates scenes

MICRO = Preset(name="micro", splits={"test_seen": [104]}, views=2, image_size=(96, 54),
               objects_per_scene=(3, 3), all_objects=False)


def _tree_digest(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_files(tmp_path):
    from evaluator.synth import generate
    from evaluator.synth.builder import object_mesh

    a = generate(tmp_path / "a", preset=MICRO, seed=5, progress=False)
    da = _tree_digest(a)
    ma = json.loads((a / "benchmark.json").read_text())
    c = generate(tmp_path / "c", preset=MICRO, seed=6, progress=False)
    mc = json.loads((c / "benchmark.json").read_text())
    assert ma["gt_sha256"] != mc["gt_sha256"]
    # a second run from scratch (catalogue meshes rebuilt) into the used folder: identical bytes,
    # and no stale file of the seed-6 run survives
    object_mesh.cache_clear()
    generate(c, preset=MICRO, seed=5, progress=False)
    assert len(da) > 20 and _tree_digest(c) == da


def test_public_export_hides_the_test_ground_truth(tiny_dataset, tmp_path):
    from suctionboard.cli import main

    out = tmp_path / "public"
    assert main(["synth", "export-public", "--data", str(tiny_dataset), "--out", str(out), "--no-progress"]) == 0
    full = json.loads((tiny_dataset / "benchmark.json").read_text())
    pub = json.loads((out / "benchmark.json").read_text())
    assert pub["gt_sha256"] == full["gt_sha256"] and pub["extra"]["public"] is True
    for split, ids in full["splits"].items():
        for s in ids:
            for cam in full["cameras"]:
                d = out / "scenes" / P.scene_dir(s) / cam
                assert (d / "camK.npy").is_file() and len(list((d / "depth").glob("*.png"))) == full["views_per_scene"]
                meta = scipy.io.loadmat(sorted((d / "meta").glob("*.mat"))[0])
                hidden = split != "train"
                assert (d / "annotations").exists() != hidden
                assert (d / "camera_poses.npy").exists() != hidden
                assert (d / "cam0_wrt_table.npy").exists() != hidden
                assert ("poses" in meta) != hidden and "intrinsic_matrix" in meta
    pools = {int(k): v["pool"] for k, v in full["extra"]["objects"].items()}
    published = {int(p.name) for p in (out / "models").iterdir()}
    assert published == {i for i, pool in pools.items() if pool == "seen"}
    assert main(["synth", "export-public", "--data", str(tiny_dataset), "--out", str(out), "--no-progress"]) == 1


def test_realism_novel_is_harder(tiny_dataset):
    from evaluator.synth.stats import histogram, scene_scores

    m = json.loads((tiny_dataset / "benchmark.json").read_text())
    rng = np.random.default_rng(0)
    seen = scene_scores(tiny_dataset, m["splits"]["test_seen"][0], "realsense", 30, rng)
    novel = scene_scores(tiny_dataset, m["splits"]["test_novel"][0], "realsense", 30, rng)
    for scores in (seen, novel):
        for name in ("S_seal", "S_wrench", "S"):
            h = histogram(scores[name])
            assert h.shape == (5,) and abs(h.sum() - 1) < 1e-12
        assert np.all(scores["S"] <= scores["S_seal"] + 1e-12)
    assert histogram(novel["S_seal"])[0] > histogram(seen["S_seal"])[0] + 0.15
    assert histogram(seen["S_seal"])[4] > 0.15  # seen objects have plenty of good seals


def test_histogram_bins():
    from evaluator.synth.stats import format_table, histogram

    h = histogram(np.array([0.0, 0.1999, 0.2, 0.5, 0.79, 0.8, 1.0, np.nan]))
    assert h.tolist() == [3 / 8, 1 / 8, 1 / 8, 1 / 8, 2 / 8]
    table = format_table({"test_seen": {"S_seal": h.tolist(), "S_wrench": h.tolist(), "S": h.tolist(), "n": [8.0]}})
    assert "| test_seen | S_seal | 37.5% | 12.5% | 12.5% | 12.5% | 25.0% | 8 |" in table


def test_cli_arguments():
    from suctionboard.cli import build_parser

    parser = build_parser()
    a = parser.parse_args(["synth", "--out", "D", "--preset", "tiny", "--seed", "3"])
    assert (a.action, a.out, a.preset, a.seed) == ("generate", "D", "tiny", 3) and callable(a.func)
    b = parser.parse_args(["synth", "stats", "--data", "D"])
    assert (b.action, b.data) == ("stats", "D")
    with pytest.raises(SystemExit):
        parser.parse_args(["synth", "--preset", "huge"])
    assert a.func(parser.parse_args(["synth", "export-public", "--out", "X"])) == 2  # needs --data


def _oracle_submission(root: Path, out: Path, camera: str, per_object: int = 8) -> None:
    """Test helper: suctions at 5 mm surface voxels of the true objects, outward normals, distinct scores."""
    from evaluator.dataset import Dataset
    from evaluator.submission import view_member
    from evaluator.synth.stats import voxel_candidates

    ds = Dataset(root)
    rng = np.random.default_rng(1)
    for s in ds.manifest.test_scenes():
        gt = ds.load_scene(s, camera)
        cands = []
        for obj_id in gt.obj_ids:
            with np.load(root / "dense_point_clouds" / f"{obj_id:03d}.npz") as z:
                p, n = voxel_candidates(z["points"], z["normals"])
            pick = rng.choice(len(p), size=min(per_object, len(p)), replace=False)
            cands.append((p[pick], n[pick]))
        for v in range(gt.num_views):
            rows = []
            for (p, n), T in zip(cands, gt.poses[v].astype(np.float64)):
                rows.append(np.column_stack([np.zeros(len(p)), n @ T[:3, :3].T, p @ T[:3, :3].T + T[:3, 3]]))
            arr = np.concatenate(rows)
            arr[:, 0] = rng.permutation(len(arr)) / len(arr)
            path = out / view_member(s, camera, v)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(path, arr)


def test_evaluator_scores_the_tiny_benchmark(tiny_dataset, tmp_path):
    from evaluator.evaluate import evaluate

    dump = tmp_path / "oracle"
    _oracle_submission(tiny_dataset, dump, "realsense")
    ev = evaluate(tiny_dataset, dump, "realsense", n_boot=20)
    m = json.loads((tiny_dataset / "benchmark.json").read_text())
    assert ev.res.shape == (3, m["views_per_scene"], P.TOP_K, len(P.THRESHOLDS))
    assert ev.results.gt_sha256 == m["gt_sha256"]
    per = {k: v.metrics["AP"] for k, v in ev.results.splits.items() if k != "all"}
    assert set(per) == set(P.TEST_SPLITS)
    assert 0.05 < ev.results.splits["all"].metrics["AP"] < 1.0
    assert per["test_novel"] < per["test_seen"]


def test_eval_only_writes_the_same_ground_truth_without_images(tmp_path):
    """``--eval-only``: the files the evaluator reads are byte-identical to a full generation's
    (same ``gt_sha256``), and there are no images or meta files; ``export-public`` refuses it."""
    from evaluator.synth import generate
    from evaluator.synth.export import export_public

    full = generate(tmp_path / "full", preset=MICRO, seed=5, progress=False)
    lean = generate(tmp_path / "lean", preset=MICRO, seed=5, progress=False, eval_only=True)
    mf, ml = (json.loads((d / "benchmark.json").read_text()) for d in (full, lean))
    assert ml["gt_sha256"] == mf["gt_sha256"] and ml["extra"]["eval_only"] is True
    assert "eval_only" not in mf["extra"]
    df, dl = _tree_digest(full), _tree_digest(lean)
    assert set(dl) < set(df)
    assert all(df[k] == v for k, v in dl.items() if k != "benchmark.json")
    missing = {k.split("/")[-2] for k in set(df) - set(dl)}
    assert missing == {"depth", "rgb", "label", "meta"}
    with pytest.raises(ValueError, match="eval-only"):
        export_public(lean, tmp_path / "public", progress=False)
