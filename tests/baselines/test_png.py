"""The fallback PNG decoder reads every filter type, 8/16-bit, grey and RGB."""

from __future__ import annotations

import numpy as np
import pytest

from evaluator.baselines.png import decode_png, read_png
from tests.baselines.pngwrite import encode_png


@pytest.mark.parametrize("filter_type", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("kind", ["u16", "u8", "rgb"])
def test_decode_roundtrip(filter_type: int, kind: str) -> None:
    rng = np.random.default_rng(filter_type)
    if kind == "u16":
        image = rng.integers(0, 65536, size=(7, 9), dtype=np.uint16)
    elif kind == "u8":
        image = rng.integers(0, 256, size=(5, 11), dtype=np.uint8)
    else:
        image = rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8)
    decoded = decode_png(encode_png(image, filter_type))
    assert decoded.dtype == image.dtype
    np.testing.assert_array_equal(decoded, image)


def test_decode_mixed_row_filters() -> None:
    image = np.random.default_rng(5).integers(0, 65536, size=(11, 13), dtype=np.uint16)
    np.testing.assert_array_equal(decode_png(encode_png(image, [4, 0, 3, 1, 2])), image)


def test_read_png_file(tmp_path) -> None:
    depth = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    path = tmp_path / "d.png"
    path.write_bytes(encode_png(depth, 2))
    np.testing.assert_array_equal(read_png(path), depth)


def test_rejects_non_png() -> None:
    with pytest.raises(ValueError):
        decode_png(b"not a png at all")
