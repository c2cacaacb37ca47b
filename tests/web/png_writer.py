"""A minimal PNG encoder for test images (grey uint8/uint16, RGB uint8), no filters, zlib only."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_png(path: Path, array: np.ndarray) -> None:
    """(H, W) uint8/uint16 greyscale or (H, W, 3) uint8 RGB."""
    a = np.asarray(array)
    if a.ndim == 2 and a.dtype in (np.uint8, np.uint16):
        color, depth = 0, 8 * a.dtype.itemsize
    elif a.ndim == 3 and a.shape[2] == 3 and a.dtype == np.uint8:
        color, depth = 2, 8
    else:
        raise ValueError(f"unsupported image {a.shape} {a.dtype}")
    h, w = a.shape[:2]
    rows = a.astype(a.dtype.newbyteorder(">")).reshape(h, -1).view(np.uint8).reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", w, h, depth, color, 0, 0, 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(raw, 6)) + _chunk(b"IEND", b""))
