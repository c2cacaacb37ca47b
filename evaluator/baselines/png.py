"""Read PNG images into numpy arrays (greyscale 8/16-bit depth and label maps, 8-bit RGB).

Uses Pillow when it is installed; otherwise a small decoder built on :mod:`zlib` that handles
non-interlaced PNGs of colour type 0 (grey), 2 (RGB), 4 (grey+alpha) and 6 (RGBA) at bit depth 8 or 16
with all five row filters. 16-bit samples are big-endian in the file and come back as ``uint16``.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}


def read_png(path: str | Path) -> np.ndarray:
    """Pixel array of a PNG: (H, W) for greyscale, (H, W, C) otherwise; dtype uint8 or uint16."""
    try:
        from PIL import Image  # type: ignore[import-not-found]
    except ModuleNotFoundError:
        return decode_png(Path(path).read_bytes())
    with Image.open(path) as image:
        array = np.array(image)
    if array.dtype == np.int32 or array.dtype == np.uint32:  # Pillow's "I" mode for 16-bit files
        array = array.astype(np.uint16)
    return array


def decode_png(data: bytes) -> np.ndarray:
    """Decode PNG bytes (see module docstring for what is supported)."""
    if data[:8] != _SIGNATURE:
        raise ValueError("not a PNG file")
    pos = 8
    header: tuple[int, ...] | None = None
    idat = bytearray()
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos:pos + 4])
        kind = data[pos + 4:pos + 8]
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError("PNG without IHDR")
    width, height, bit_depth, colour, _comp, _filt, interlace = header
    if colour not in _CHANNELS or bit_depth not in (8, 16) or interlace != 0:
        raise ValueError(f"unsupported PNG (colour type {colour}, bit depth {bit_depth}, interlace {interlace})")
    channels = _CHANNELS[colour]
    bpp = channels * bit_depth // 8
    stride = width * bpp
    raw = np.frombuffer(zlib.decompress(bytes(idat)), dtype=np.uint8)
    if raw.size != height * (stride + 1):
        raise ValueError("PNG data has the wrong size")
    rows = raw.reshape(height, stride + 1)
    out = _unfilter(rows[:, 0], rows[:, 1:], bpp)
    if bit_depth == 16:
        pixels = out.reshape(height, width * channels, 2)
        values = (pixels[..., 0].astype(np.uint16) << 8) | pixels[..., 1].astype(np.uint16)
    else:
        values = out
    values = values.reshape(height, width, channels)
    return values[..., 0] if channels == 1 else values


def _unfilter(filters: np.ndarray, rows: np.ndarray, bpp: int) -> np.ndarray:
    """Undo the per-row PNG filters; rows is (H, stride) uint8."""
    if np.any(filters > 4):
        raise ValueError(f"bad PNG filter type {int(filters.max())}")
    if np.any(filters >= 3):
        return _unfilter_wavefront(filters, rows, bpp)
    height, stride = rows.shape
    out = np.empty_like(rows)
    prior = np.zeros(stride, dtype=np.uint8)
    for y in range(height):
        kind = int(filters[y])
        line = rows[y]
        if kind == 0:
            cur = line.copy()
        elif kind == 1:  # Sub: running sum per byte lane, modulo 256
            cur = np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.uint8).reshape(-1)
        else:  # Up
            cur = line + prior
        out[y] = cur
        prior = cur
    return out


def _unfilter_wavefront(filters: np.ndarray, rows: np.ndarray, bpp: int) -> np.ndarray:
    """Any mix of the five filters, Average (3) and Paeth (4) included.

    Pixel (y, x) depends on its left (a), upper (b) and upper-left (c) reconstructed neighbours, so all
    pixels of one anti-diagonal y + x = const are independent: H + W vectorised steps instead of H·W.
    """
    height, stride = rows.shape
    width = stride // bpp
    filt = rows.reshape(height, width, bpp).astype(np.int32)
    kinds = filters.astype(np.int64)
    out = np.zeros((height + 1, width + 1, bpp), dtype=np.int32)  # row 0 and column 0 are the zero border
    for diagonal in range(height + width - 1):
        ys = np.arange(max(0, diagonal - width + 1), min(height, diagonal + 1))
        xs = diagonal - ys
        a = out[ys + 1, xs]
        b = out[ys, xs + 1]
        c = out[ys, xs]
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        kind = kinds[ys][:, None]
        pred = np.select([kind == 1, kind == 2, kind == 3, kind == 4], [a, b, (a + b) >> 1, paeth], 0)
        out[ys + 1, xs + 1] = (filt[ys, xs] + pred) & 0xFF
    return out[1:, 1:].reshape(height, stride).astype(np.uint8)
