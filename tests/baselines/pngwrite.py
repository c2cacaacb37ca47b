"""A test-only PNG encoder that applies a chosen row filter (0–4), to exercise every decoder path."""

from __future__ import annotations

import struct
import zlib

import numpy as np


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)


def _paeth(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    p = a + b - c
    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
    return np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))


def encode_png(image: np.ndarray, filter_type: int | list[int] = 0) -> bytes:
    """PNG bytes of a (H,W) or (H,W,C) uint8/uint16 array, every row filtered with ``filter_type``
    (or row y with ``filter_type[y % len(filter_type)]`` for a list)."""
    kinds = filter_type if isinstance(filter_type, list) else [filter_type]
    image = np.asarray(image)
    channels = 1 if image.ndim == 2 else image.shape[2]
    colour = {1: 0, 2: 4, 3: 2, 4: 6}[channels]
    depth = 16 if image.dtype == np.uint16 else 8
    height, width = image.shape[:2]
    if depth == 16:
        raw = image.astype(">u2").tobytes()
    else:
        raw = image.astype(np.uint8).tobytes()
    bpp = channels * depth // 8
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, width * bpp).astype(np.int32)
    out = bytearray()
    prior = np.zeros(width * bpp, dtype=np.int32)
    for y in range(height):
        cur = rows[y]
        left = np.concatenate([np.zeros(bpp, np.int32), cur[:-bpp]])
        upleft = np.concatenate([np.zeros(bpp, np.int32), prior[:-bpp]])
        kind = kinds[y % len(kinds)]
        pred = {0: 0, 1: left, 2: prior, 3: (left + prior) // 2, 4: _paeth(left, prior, upleft)}[kind]
        out.append(kind)
        out += ((cur - pred) & 0xFF).astype(np.uint8).tobytes()
        prior = cur
    header = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", header) + _chunk(b"IDAT", zlib.compress(bytes(out))) + _chunk(b"IEND", b"")
