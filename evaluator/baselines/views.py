"""The public inputs of one RGB-D view: depth, object mask and intrinsics.

Layout (the synthetic benchmark and GraspNet-1Billion): ``scenes/scene_XXXX/<camera>/`` holds
``camK.npy`` (3,3), ``depth/XXXX.png`` (uint16, depth units, 0 = no return), ``label/XXXX.png``
(uint8, 0 = background, else obj_id + 1) and ``meta/XXXX.mat`` (``factor_depth``, depth units per metre).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from evaluator.baselines.png import read_png
from evaluator.protocol import scene_dir, view_name

#: depth units per metre when a view has no ``meta/XXXX.mat`` (millimetres)
DEFAULT_FACTOR_DEPTH = 1000.0


@dataclass(frozen=True)
class ViewImages:
    """One view's public inputs.

    depth: (H, W) float64 metres along the camera z axis, 0 where the sensor gave no return.
    label: (H, W) int32, 0 = background, else obj_id + 1.
    intrinsics: (3, 3) float64 pinhole matrix (pixels).
    """

    depth: np.ndarray
    label: np.ndarray
    intrinsics: np.ndarray


def camera_folder(root: str | Path, scene_id: int, camera: str) -> Path:
    return Path(root) / "scenes" / scene_dir(scene_id) / camera


def load_view_images(root: str | Path, scene_id: int, camera: str, view: int) -> ViewImages:
    """Read depth (converted to metres with the view's ``factor_depth``), label and ``camK``."""
    folder = camera_folder(root, scene_id, camera)
    stem = view_name(view)
    intrinsics = np.load(folder / "camK.npy").astype(np.float64)
    factor = _factor_depth(folder / "meta" / f"{stem}.mat")
    depth = read_png(folder / "depth" / f"{stem}.png").astype(np.float64) / factor
    label_path = folder / "label" / f"{stem}.png"
    label = read_png(label_path).astype(np.int32) if label_path.is_file() else np.zeros(depth.shape, np.int32)
    if label.ndim == 3:
        label = label[..., 0]
    return ViewImages(depth=depth, label=label, intrinsics=intrinsics)


def _factor_depth(meta_path: Path) -> float:
    if not meta_path.is_file():
        return DEFAULT_FACTOR_DEPTH
    from scipy.io import loadmat

    meta = loadmat(meta_path, variable_names=["factor_depth"])
    if "factor_depth" not in meta:
        return DEFAULT_FACTOR_DEPTH
    return float(np.asarray(meta["factor_depth"]).reshape(-1)[0])
