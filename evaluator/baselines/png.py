"""Read PNG images into numpy arrays (greyscale 8/16-bit depth and label maps, 8-bit RGB), with Pillow."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError


def read_png(path: str | Path) -> np.ndarray:
    """Pixel array of a PNG: (H, W) for greyscale, (H, W, C) otherwise; dtype uint8 or uint16
    (16-bit greyscale, which older Pillow opens as 32-bit "I", comes back as uint16). A file that
    is not a PNG raises ``ValueError``."""
    try:
        with Image.open(path) as image:
            if image.format != "PNG":
                raise ValueError(f"{path}: not a PNG file ({image.format})")
            array = np.array(image)
    except UnidentifiedImageError as exc:
        raise ValueError(f"{path}: not a PNG file") from exc
    if array.dtype in (np.int32, np.uint32):
        array = array.astype(np.uint16)
    return array
