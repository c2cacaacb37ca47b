"""The 3-D view data of one view: a down-sampled back-projected point cloud and top suctions.

All coordinates are in the camera frame of the view, metres. The images are read with the
evaluator's own readers (``evaluator.baselines.views``), suction outcomes are computed with the
scoring core (``evaluator.scene.score_view``) when the scene's ground truth is on disk, and
scenes without a submission file get the Normal-STD baseline's suctions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.protocol import COL_DIR, COL_POINT, COL_SCORE, THRESHOLDS, view_name
from web.pointcloud import sample_point_map

#: outcome names, as in ``evaluator.scene.SceneResult.failures``
OUTCOMES: tuple[str, ...] = ("success", "below_threshold", "wrench_failed", "seal_failed", "collided")
DATASET_CACHE_BYTES = 512 << 20


class ViewDataMissing(LookupError):
    """The dataset has no depth image / intrinsics for the requested view."""


@dataclass(frozen=True)
class ViewRequest:
    root: Path
    scene_id: int
    camera: str
    view: int
    max_points: int = 20_000
    top: int = 50


def load_cloud(req: ViewRequest) -> tuple[np.ndarray, np.ndarray]:
    """``(points (N,3) float64 camera frame m, colors (N,3) uint8)`` with N <= ``req.max_points``."""
    from evaluator.baselines.depth_geometry import backproject
    from evaluator.baselines.png import read_png
    from evaluator.baselines.views import camera_folder, load_view_images

    folder = camera_folder(req.root, req.scene_id, req.camera)
    stem = view_name(req.view)
    if not (folder / "depth" / f"{stem}.png").is_file() or not (folder / "camK.npy").is_file():
        raise ViewDataMissing(f"no depth image for scene {req.scene_id} {req.camera} view {req.view}")
    images = load_view_images(req.root, req.scene_id, req.camera, req.view)
    points, pixels = sample_point_map(backproject(images.depth, images.intrinsics), images.depth > 0, req.max_points)
    rgb_path = folder / "rgb" / f"{stem}.png"
    if rgb_path.is_file():
        rgb = read_png(rgb_path)
        rgb = np.repeat(rgb[..., None], 3, axis=2) if rgb.ndim == 2 else rgb
        colors = rgb[pixels[:, 0], pixels[:, 1], :3].astype(np.uint8)
    else:
        colors = np.full((len(points), 3), 170, dtype=np.uint8)
    return points, colors


def baseline_rows(root: Path, scene_id: int, camera: str, view: int) -> np.ndarray:
    """Normal-STD baseline suctions (N, 7) of one view (camera frame, metres)."""
    from evaluator.baselines.normal_std import normal_std_view
    from evaluator.baselines.views import load_view_images

    return np.asarray(normal_std_view(load_view_images(root, scene_id, camera, view)), dtype=np.float64)


def classify_outcomes(seal: np.ndarray, wrench: np.ndarray, collision: np.ndarray, threshold: float = THRESHOLDS[0]) -> list[str]:
    """Outcome of each scored suction — the evaluator's own rule (``evaluator.scene.classify_outcomes``,
    the one ``SceneResult.failures`` counts with)."""
    from evaluator.scene import classify_outcomes as _classify

    return [str(x) for x in _classify(seal, wrench, collision, threshold)]


@functools.lru_cache(maxsize=4)
def _dataset(root: str):  # type: ignore[no-untyped-def]
    from evaluator.dataset import Dataset

    return Dataset(root, cache_bytes=DATASET_CACHE_BYTES)


def score_rows(root: Path, scene_id: int, camera: str, view: int, rows: np.ndarray) -> dict[str, np.ndarray]:
    """Scored (kept) suctions of one view via the evaluator: rows (K,7), seal, wrench, collision (K,).

    Raises ``FileNotFoundError``/``evaluator.dataset.DatasetError`` when the ground truth is absent.
    """
    from evaluator.scene import score_view

    gt = _dataset(str(root)).load_scene(scene_id, camera, views=view + 1)
    detail = score_view(rows, gt, view)
    return {
        "rows": np.asarray(detail.rows, dtype=np.float64),
        "seal": np.asarray(detail.seal, dtype=np.float64),
        "wrench": np.asarray(detail.wrench, dtype=np.float64),
        "collision": np.asarray(detail.collision, dtype=bool),
    }


def _round(a: np.ndarray, digits: int = 4) -> list[float]:
    return [float(x) for x in np.round(np.asarray(a, dtype=np.float64).reshape(-1), digits)]


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def suction_entries(rows: np.ndarray, top: int, scored: dict[str, np.ndarray] | None) -> list[dict[str, Any]]:
    """Top ``top`` suctions by score, descending (stable), with outcomes when ``scored`` is given.

    Without ``scored``: the raw rows. With it: the kept rows the protocol scored (<= 10 per object).
    Directions are normalised for display.
    """
    if scored is not None:
        rows = scored["rows"]
    rows = np.asarray(rows, dtype=np.float64)
    if rows.size == 0:
        return []
    order = np.argsort(-rows[:, COL_SCORE], kind="stable")[:top]
    outcomes = classify_outcomes(scored["seal"], scored["wrench"], scored["collision"]) if scored is not None else None
    entries = []
    for rank, i in enumerate(order, start=1):
        d = rows[i, COL_DIR]
        n = float(np.linalg.norm(d))
        entry: dict[str, Any] = {
            "rank": rank,
            "score": float(rows[i, COL_SCORE]),
            "point": _round(rows[i, COL_POINT], 5),
            "direction": _round(d / n if n > 0 else d, 5),
        }
        if scored is not None and outcomes is not None:
            entry.update(
                seal=_finite_or_none(scored["seal"][i]),
                wrench=_finite_or_none(scored["wrench"][i]),
                collided=bool(scored["collision"][i]),
                outcome=outcomes[i],
            )
        entries.append(entry)
    return entries


Scorer = Callable[[Path, int, str, int, np.ndarray], dict[str, np.ndarray]]


def build_view_payload(req: ViewRequest, rows: np.ndarray | None, *, with_outcomes: bool, scorer: Scorer = score_rows) -> dict[str, Any]:
    """JSON-able 3-D view: ``points``/``colors`` flat lists, ``suctions`` list, ``outcomes`` flag.

    ``rows``: the (N, >=7) suction rows of the view (camera frame, metres), or ``None`` for a bare
    point cloud. Outcomes are computed only when ``with_outcomes`` (the caller checked access) and
    the ground truth is readable; otherwise ``note`` says why not.
    """
    points, colors = load_cloud(req)
    scored = None
    note = None
    if rows is not None and with_outcomes and len(rows):
        try:
            scored = scorer(req.root, req.scene_id, req.camera, req.view, rows)
        except (OSError, LookupError, RuntimeError, ValueError) as exc:
            note = f"outcomes unavailable: {exc}"
    return {
        "scene_id": req.scene_id,
        "camera": req.camera,
        "view": req.view,
        "n_points": int(len(points)),
        "points": _round(points, 4),
        "colors": [int(c) for c in colors.reshape(-1)],
        "suctions": suction_entries(rows, req.top, scored) if rows is not None else [],
        "outcomes": scored is not None,
        "note": note,
    }
