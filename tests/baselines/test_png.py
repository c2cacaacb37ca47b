"""``read_png`` (Pillow) reads what the official layout holds: 16-bit grey depth, 8-bit grey labels,
8-bit RGB, whatever row filters the writer chose."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from evaluator.baselines.png import read_png


def _image(kind: str, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "u16":
        return rng.integers(0, 65536, size=(7, 9), dtype=np.uint16)
    if kind == "u8":
        return rng.integers(0, 256, size=(5, 11), dtype=np.uint8)
    return rng.integers(0, 256, size=(4, 6, 3), dtype=np.uint8)


@pytest.mark.parametrize("optimize", [False, True])  # Pillow's default filter choice, and its search
@pytest.mark.parametrize("kind", ["u16", "u8", "rgb"])
def test_read_round_trip(tmp_path, kind: str, optimize: bool) -> None:
    image = _image(kind, 3)
    path = tmp_path / "x.png"
    Image.fromarray(image).save(path, format="PNG", optimize=optimize)
    decoded = read_png(path)
    assert decoded.dtype == image.dtype and decoded.shape == image.shape
    np.testing.assert_array_equal(decoded, image)


def test_sixteen_bit_depth_keeps_values_above_32767(tmp_path) -> None:
    depth = np.array([[0, 1, 32767], [32768, 65534, 65535]], dtype=np.uint16)
    Image.fromarray(depth).save(tmp_path / "d.png")
    out = read_png(tmp_path / "d.png")
    assert out.dtype == np.uint16
    np.testing.assert_array_equal(out, depth)


def test_rejects_non_png(tmp_path) -> None:
    (tmp_path / "a.png").write_bytes(b"not a png at all")
    with pytest.raises(ValueError):
        read_png(tmp_path / "a.png")
    Image.fromarray(_image("u8", 0)).save(tmp_path / "b.png", format="BMP")
    with pytest.raises(ValueError, match="not a PNG"):
        read_png(tmp_path / "b.png")
