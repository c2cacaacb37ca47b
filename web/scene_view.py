"""The 3-D view data of one view: a down-sampled back-projected point cloud and top suctions.

All coordinates are in the camera frame of the view, metres. The images are read with the
evaluator's image readers (``evaluator.baselines.views``/``png``/``depth_geometry.backproject``:
reading and back-projection only). Nothing here scores or proposes a suction: the outcomes (and
the Normal-STD baseline's suctions of a view without a submission) are computed BY THE WORKER
(``worker/view3d.py``) and read from its cache (:mod:`server.view_cache`); the import-graph test
(``tests/ship/test_import_graph.py``) keeps scoring modules out of ``web/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.jsonsafe import finite_or_none, json_safe
from evaluator.protocol import COL_DIR, COL_POINT, COL_SCORE, view_name
from web.pointcloud import sample_point_map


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


def require_view_images(req: ViewRequest) -> Path:
    """The view's camera folder; ``ViewDataMissing`` when its depth image or intrinsics are absent."""
    from evaluator.baselines.views import camera_folder

    folder = camera_folder(req.root, req.scene_id, req.camera)
    if not (folder / "depth" / f"{view_name(req.view)}.png").is_file() or not (folder / "camK.npy").is_file():
        raise ViewDataMissing(f"no depth image for scene {req.scene_id} {req.camera} view {req.view}")
    return folder


def load_cloud(req: ViewRequest) -> tuple[np.ndarray, np.ndarray]:
    """``(points (N,3) float64 camera frame m, colors (N,3) uint8)`` with N <= ``req.max_points``."""
    from evaluator.baselines.depth_geometry import backproject
    from evaluator.baselines.png import read_png
    from evaluator.baselines.views import load_view_images

    folder = require_view_images(req)
    stem = view_name(req.view)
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


def _round(a: np.ndarray, digits: int = 4) -> list[float]:
    return [float(x) for x in np.round(np.asarray(a, dtype=np.float64).reshape(-1), digits)]


def suction_entries(rows: np.ndarray, top: int, scored: dict[str, np.ndarray] | None) -> list[dict[str, Any]]:
    """Top ``top`` suctions by score, descending (stable), with outcomes when ``scored`` is given.

    Without ``scored``: the raw rows. With it (:func:`server.view_cache.scored_from_cache`): the
    kept rows the protocol scored (<= 10 per object) with the worker's outcomes. Directions are
    normalised for display.
    """
    if scored is not None:
        rows = scored["rows"]
    rows = np.asarray(rows, dtype=np.float64)
    if rows.size == 0:
        return []
    order = np.argsort(-rows[:, COL_SCORE], kind="stable")[:top]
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
        if scored is not None:
            entry.update(
                seal=finite_or_none(scored["seal"][i]),
                wrench=finite_or_none(scored["wrench"][i]),
                collided=bool(scored["collision"][i]),
                outcome=str(scored["outcome"][i]),
            )
        entries.append(entry)
    return entries


def build_view_payload(req: ViewRequest, rows: np.ndarray | None, *, scored: dict[str, np.ndarray] | None = None,
                       note: str | None = None) -> dict[str, Any]:
    """JSON-able 3-D view: ``points``/``colors`` flat lists, ``suctions`` list, ``outcomes`` flag.

    ``rows``: the (N, >=7) suction rows of the view (camera frame, metres), or ``None`` for a bare
    point cloud. ``scored``: outcomes the WORKER computed (:func:`scored_from_cache`), never
    computed here; ``note`` says why they are absent. Non-finite numbers become null.
    """
    points, colors = load_cloud(req)
    return json_safe({
        "scene_id": req.scene_id,
        "camera": req.camera,
        "view": req.view,
        "n_points": int(len(points)),
        "points": _round(points, 4),
        "colors": [int(c) for c in colors.reshape(-1)],
        "suctions": suction_entries(rows, req.top, scored) if rows is not None else [],
        "outcomes": scored is not None,
        "note": note,
    })
