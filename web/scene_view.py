"""The 3-D view data of one view: a down-sampled back-projected point cloud and top suctions.

All coordinates are in the camera frame of the view, metres. The images are read with the
evaluator's own readers (``evaluator.baselines.views``). Suction outcomes are computed with the
scoring core (``evaluator.scene.score_view``) BY THE WORKER, never inside a web request: the
worker's ``suctionboard.view_outcomes`` task (``worker/view3d.py``) runs :func:`compute_outcomes`
and stores the result with :func:`write_cached` under ``<data_dir>/view3d``; the request only
reads that cache (:func:`read_cached`) and asks for it when it is missing. Views without a
submission show the Normal-STD baseline's suctions, computed the same way.
"""

from __future__ import annotations

import functools
import json
import os
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluator.protocol import COL_DIR, COL_POINT, COL_SCORE, THRESHOLDS, view_name
from evaluator.jsonsafe import json_safe
from web.pointcloud import sample_point_map

#: bump when the cached JSON changes shape
CACHE_VERSION = 1
#: seconds before a missing cache entry may be requested from the worker again
PENDING_RETRY_S = 60.0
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
    from evaluator.baselines.views import camera_folder, load_view_images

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
    return json_safe(float(x))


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


@dataclass(frozen=True)
class OutcomeKey:
    """Identifies one cached outcome computation: a submission run's view, or the baseline's (``submission_id=None``)."""

    benchmark: str
    scene_id: int
    camera: str
    view: int
    submission_id: int | None = None
    run: int = 0

    def file_name(self) -> str:
        who = "baseline" if self.submission_id is None else f"s{self.submission_id}-r{self.run}"
        safe_bench = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.benchmark)[:64]
        return f"v{CACHE_VERSION}-{safe_bench}-{who}-{self.scene_id}-{self.camera}-{self.view}.json"

    def to_dict(self) -> dict[str, Any]:
        return {"benchmark": self.benchmark, "scene_id": self.scene_id, "camera": self.camera, "view": self.view,
                "submission_id": self.submission_id, "run": self.run}


def compute_outcomes(root: Path, scene_id: int, camera: str, view: int, rows: np.ndarray | None,
                     scorer: Scorer = score_rows) -> dict[str, Any]:
    """What the worker caches for a view: the kept suctions with seal/wrench/collision, or the reason
    outcomes are unavailable. ``rows`` None: the Normal-STD baseline's rows (computed here)."""
    if rows is None:
        rows = baseline_rows(root, scene_id, camera, view)
    rows = np.asarray(rows, dtype=np.float64)
    out: dict[str, Any] = {"version": CACHE_VERSION, "n_rows": int(len(rows)), "scored": None, "note": None}
    if len(rows) == 0:
        out["rows"] = []
        return out
    out["rows"] = json_safe(rows[:, :7].tolist())
    try:
        scored = scorer(root, scene_id, camera, view, rows)
    except (OSError, LookupError, RuntimeError, ValueError) as exc:
        out["note"] = f"outcomes unavailable: {exc}"[:500]
        return out
    out["scored"] = {"rows": json_safe(scored["rows"][:, :7].tolist()), "seal": json_safe(scored["seal"].tolist()),
                     "wrench": json_safe(scored["wrench"].tolist()),
                     "collision": [bool(x) for x in scored["collision"]]}
    return out


def scored_from_cache(entry: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """The ``scorer`` result stored by :func:`compute_outcomes` (None when outcomes were unavailable)."""
    sc = entry.get("scored")
    if not sc:
        return None
    nan = float("nan")
    return {
        "rows": np.asarray(sc["rows"], dtype=np.float64).reshape(-1, 7),
        "seal": np.asarray([nan if v is None else v for v in sc["seal"]], dtype=np.float64),
        "wrench": np.asarray([nan if v is None else v for v in sc["wrench"]], dtype=np.float64),
        "collision": np.asarray(sc["collision"], dtype=bool),
    }


def write_cached(cache_dir: Path, key: OutcomeKey, entry: dict[str, Any]) -> Path:
    """Store ``entry`` atomically (temp file + rename) and clear the pending marker."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    final = cache_dir / key.file_name()
    tmp = cache_dir / f".{uuid.uuid4().hex}.tmp"
    tmp.write_text(json.dumps(entry, allow_nan=False))
    os.replace(tmp, final)
    (cache_dir / (key.file_name() + ".pending")).unlink(missing_ok=True)
    return final


def read_cached(cache_dir: Path, key: OutcomeKey) -> dict[str, Any] | None:
    """The cached entry of ``key``, or None (missing, unreadable or of another version)."""
    try:
        entry = json.loads((cache_dir / key.file_name()).read_text())
    except (OSError, ValueError):
        return None
    return entry if isinstance(entry, dict) and entry.get("version") == CACHE_VERSION else None


def claim_pending(cache_dir: Path, key: OutcomeKey, now: float | None = None) -> bool:
    """True if the caller should ask the worker for ``key`` (no request in the last :data:`PENDING_RETRY_S`)."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    marker = cache_dir / (key.file_name() + ".pending")
    now = time.time() if now is None else now
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        os.close(fd)
        return True
    except FileExistsError:
        try:
            if now - marker.stat().st_mtime > PENDING_RETRY_S:
                os.utime(marker, (now, now))
                return True
        except OSError:
            return True
        return False
