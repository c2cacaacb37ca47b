"""PNG test images (grey uint8/uint16, RGB uint8), written with Pillow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image


def write_png(path: Path, array: np.ndarray) -> None:
    """(H, W) uint8/uint16 greyscale or (H, W, 3) uint8 RGB."""
    a = np.asarray(array)
    if not ((a.ndim == 2 and a.dtype in (np.uint8, np.uint16)) or (a.ndim == 3 and a.shape[2] == 3 and a.dtype == np.uint8)):
        raise ValueError(f"unsupported image {a.shape} {a.dtype}")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(a)).save(path, format="PNG")
