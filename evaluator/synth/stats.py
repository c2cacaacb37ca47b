"""Realism report: the distribution of annotation scores per split, like Table I of the SuctionNet paper.

Suction candidates are sampled on every object as the paper does: the dense cloud voxelised at 5 mm,
one candidate per voxel (mean point, mean outward normal as the direction). Each is scored in its scene
(camera frame of view 0) with the evaluator's own functions: seal against the object's dense cloud,
wrench against gravity, collision against all objects' voxelised models and the table grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from evaluator import protocol as P

BIN_EDGES = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
CANDIDATE_VOXEL = 0.005  # m, as the paper
METRICS = ("S_seal", "S_wrench", "S")


def voxel_candidates(points: np.ndarray, normals: np.ndarray, voxel: float = CANDIDATE_VOXEL) -> tuple[np.ndarray, np.ndarray]:
    """One suction candidate per ``voxel`` (m): mean point and normalised mean normal, object frame.

    Voxels whose normals cancel out (thin parts seen from both sides) are dropped.
    """
    keys = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, inv, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    k = len(counts)
    p = np.zeros((k, 3))
    n = np.zeros((k, 3))
    np.add.at(p, inv, points)
    np.add.at(n, inv, normals)
    p /= counts[:, None]
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 0.5 * counts
    return p[ok], n[ok] / norm[ok, None]


def histogram(values: np.ndarray) -> np.ndarray:
    """Share of ``values`` in [0,.2), [.2,.4), [.4,.6), [.6,.8), [.8,1.0] (NaN counts as 0), (5,)."""
    v = np.nan_to_num(np.asarray(values, dtype=np.float64), nan=0.0)
    counts = np.histogram(np.clip(v, 0.0, 1.0), bins=BIN_EDGES)[0]
    return counts / max(len(v), 1)


def scene_scores(root: Path, scene_id: int, camera: str, max_per_object: int, rng: np.random.Generator,
                 dataset=None) -> dict[str, np.ndarray]:
    """Seal, wrench and combined scores (each (K,) float64) of the sampled candidates of one scene.

    Scored in the camera frame of view 0; at most ``max_per_object`` random candidates per object.
    ``dataset``: an open :class:`evaluator.dataset.Dataset` of ``root`` (opened when omitted).
    """
    from evaluator.collision import collision_mask
    from evaluator.dataset import Dataset, table_points
    from evaluator.geometry import transform_points
    from evaluator.seal import seal_scores
    from evaluator.wrench import gravity_in_camera, wrench_scores

    root = Path(root)
    ds = dataset if dataset is not None else Dataset(root)
    gt = ds.load_scene(scene_id, camera, views=1)
    T_tc = gt.table_to_camera[0]
    pose = [np.asarray(p, dtype=np.float64) for p in gt.poses[0]]
    obstacles = np.concatenate([transform_points(m, T) for m, T in zip(gt.models, pose)]
                               + [transform_points(table_points(), T_tc)])
    gravity = gravity_in_camera(T_tc)
    out: dict[str, list[np.ndarray]] = {m: [] for m in METRICS}
    for obj_id, T in zip(gt.obj_ids, pose):
        with np.load(root / "dense_point_clouds" / f"{obj_id:03d}.npz") as z:
            dense, normals = z["points"], z["normals"]
        cand, dirs = voxel_candidates(dense, normals)
        if len(cand) > max_per_object:
            pick = np.sort(rng.choice(len(cand), size=max_per_object, replace=False))
            cand, dirs = cand[pick], dirs[pick]
        dense_c = transform_points(dense, T)
        pts = transform_points(cand, T)
        d = dirs @ T[:3, :3].T
        seal = seal_scores(pts, d, dense_c)
        wrench = np.nan_to_num(wrench_scores(pts, d, dense_c.mean(axis=0), gravity), nan=0.0)
        free = ~collision_mask(pts, d, obstacles)
        out["S_seal"].append(seal)
        out["S_wrench"].append(wrench)
        out["S"].append(seal * wrench * free)
    return {m: np.concatenate(v) if v else np.zeros(0) for m, v in out.items()}


def realism_stats(root: str | Path, camera: str = "realsense", max_per_object: int = 400,
                  progress: bool = True) -> dict[str, dict[str, list[float]]]:
    """``{split: {metric: [5 shares]}}`` over every scene of the dataset, plus ``"n"`` candidates."""
    from tqdm import tqdm

    from evaluator.dataset import Dataset

    root = Path(root)
    dataset = Dataset(root)
    manifest = dataset.manifest
    rng = np.random.default_rng(0)
    result: dict[str, dict[str, list[float]]] = {}
    jobs = [(split, s) for split in ("train", *P.TEST_SPLITS) for s in manifest.splits.get(split, [])]
    per_split: dict[str, dict[str, list[np.ndarray]]] = {}
    for split, scene_id in tqdm(jobs, desc="stats", unit="scene", disable=not progress):
        scores = scene_scores(root, scene_id, camera, max_per_object, rng, dataset)
        acc = per_split.setdefault(split, {m: [] for m in METRICS})
        for m in METRICS:
            acc[m].append(scores[m])
    for split, acc in per_split.items():
        vals = {m: np.concatenate(v) for m, v in acc.items()}
        result[split] = {m: histogram(vals[m]).round(4).tolist() for m in METRICS}
        result[split]["n"] = [float(len(vals["S"]))]
    return result


def format_table(stats: dict[str, dict[str, list[float]]]) -> str:
    """Markdown table in the layout of the paper's Table I (percent of candidates per score bin)."""
    head = "| split | score | [0,0.2) | [0.2,0.4) | [0.4,0.6) | [0.6,0.8) | [0.8,1.0] | candidates |"
    lines = [head, "|" + "---|" * 8]
    for split, row in stats.items():
        for m in METRICS:
            cells = " | ".join(f"{100 * v:.1f}%" for v in row[m])
            lines.append(f"| {split} | {m} | {cells} | {int(row['n'][0])} |")
    return "\n".join(lines)
