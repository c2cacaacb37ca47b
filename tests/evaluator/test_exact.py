"""The official-order arithmetic of :mod:`evaluator.exact` (PROTOCOL.md §2.2, §4.6, §7): the
float32 FMA chain, the numpy 1.23 column mean, float32 gravity, and the stored dtypes the
dataset loader keeps."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from evaluator import exact, kernels
from evaluator.dataset import Dataset
from evaluator.reference import reference_view
from evaluator.submission import open_submission, view_member
from tests.evaluator import helpers as H
from tests.golden import store


def _fmaf_exact(a: float, b: float, c: float) -> np.float32:
    """fmaf by exact rational arithmetic, rounded once to float32 (nearest, ties to even)."""
    x = Fraction(float(a)) * Fraction(float(b)) + Fraction(float(c))
    lo = np.float32(float(x))  # a candidate within a few ulps; fix by exact comparison
    cands = [np.nextafter(lo, np.float32(-np.inf)), lo, np.nextafter(lo, np.float32(np.inf))]
    best = min(cands, key=lambda v: (abs(Fraction(float(v)) - x), int(np.array(v).view(np.int32)) & 1))
    return np.float32(best)


def test_fma_f32_is_exactly_rounded():
    rng = np.random.default_rng(3)
    a = rng.normal(size=400).astype(np.float32)
    b = rng.normal(size=400).astype(np.float32)
    c = (rng.normal(size=400) * 10.0 ** rng.integers(-8, 3, size=400)).astype(np.float32)
    c[:50] = (-(a[:50].astype(np.float64) * b[:50])).astype(np.float32)  # heavy cancellation
    # double-rounding traps: a·b + c = (1 + 2⁻²³) + 2⁻²⁴ − 2⁻⁷⁰ rounds to a float32 midpoint in
    # float64 (then ties-to-even goes up), while the exact value is just below it (goes down)
    trap_a = np.float32(2.0 ** -12 * (1 + 2.0 ** -23)) * np.array([1, -1, 1], np.float32)
    trap_b = np.float32(2.0 ** -12 * (1 - 2.0 ** -23)) * np.array([1, -1, 1], np.float32)
    trap_c = np.array([1 + 2.0 ** -23, 1 + 2.0 ** -23, 4 * (1 + 2.0 ** -23)], np.float32)
    trap_a[2], trap_b[2] = trap_a[2] * 2, trap_b[2] * 2  # the same trap four times larger
    a, b, c = np.concatenate([a, trap_a]), np.concatenate([b, trap_b]), np.concatenate([c, trap_c])
    got = np.array([exact.fma_f32(x, np.array([y]), np.array([z]))[0] for x, y, z in zip(a, b, c)])
    want = np.array([_fmaf_exact(x, y, z) for x, y, z in zip(a, b, c)])
    np.testing.assert_array_equal(got, want)
    plain = (a.astype(np.float64) * b + c).astype(np.float32)  # rounded twice
    assert (plain[-3:] != want[-3:]).all()


def test_transform_f32_is_the_fma_chain_and_differs_from_float64():
    """The float32 transform is the FMA chain of PROTOCOL §2.2 (each step exactly rounded, checked
    here by rational arithmetic, not against the host's float32 matmul, whose kernel depends on
    the CPU); widening to float64 first gives other values."""
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.1, 0.1, size=(20000, 3)).astype(np.float32)
    T = H.rigid(H.rot_x(0.7) @ H.rot_z(1.1), (0.05, -0.02, 0.55)).astype(np.float32)
    got = exact.transform_f32(pts, T)
    assert got.dtype == np.float32
    for k in range(0, len(pts), 97):
        x, y, z = pts[k]
        for i in range(3):
            acc = np.float32(x * T[i, 0])
            acc = _fmaf_exact(T[i, 1], y, acc)
            acc = _fmaf_exact(T[i, 2], z, acc)
            assert got[k, i] == np.float32(acc + T[i, 3]), (k, i)
    wide = H.to_camera(pts, T)
    assert (wide.astype(np.float32) != got).any() and (wide != got).mean() > 0.5


def test_official_column_sum_is_blockwise():
    rng = np.random.default_rng(5)
    col = (rng.uniform(0.4, 0.6, size=3 * exact.REDUCE_BLOCK + 17)).astype(np.float32)
    blocks = [np.add.reduce(col[i : i + exact.REDUCE_BLOCK]) for i in range(0, len(col), exact.REDUCE_BLOCK)]
    seq = blocks[0]
    for b in blocks[1:]:
        seq = np.float32(seq + b)
    assert exact.official_column_sum(col) == seq
    assert exact.official_column_sum(col[: exact.REDUCE_BLOCK]) == np.add.reduce(col[: exact.REDUCE_BLOCK])
    many = [(rng.uniform(0.4, 0.6, size=60000)).astype(np.float32) for _ in range(8)]
    assert any(exact.official_column_sum(c) != np.add.reduce(c) for c in many)  # the blocks matter


def test_gravity_keeps_the_pose_dtype():
    T = H.tilted_camera()
    g64 = exact.official_gravity(T)
    g32 = exact.official_gravity(T.astype(np.float32))
    assert g64.dtype == np.float64 and g32.dtype == np.float32
    assert abs(np.linalg.norm(g64) - 9.8) < 1e-12
    assert np.abs(g32.astype(np.float64) - g64).max() < 1e-5 and (g32.astype(np.float64) != g64).any()


@pytest.mark.parametrize("case", ["tiny", "tiny-f32"])
def test_dataset_keeps_stored_dtypes(golden_dir, case):
    ds = Dataset(golden_dir / case / "dataset")
    gt = ds.load_scene(100, "realsense", views=1)
    dtype = np.float32 if case == "tiny-f32" else np.float64
    assert gt.table_to_camera.dtype == dtype
    for o in gt.objects:
        assert o.stored.dtype == dtype and o.dense.dtype == np.float64
        assert o.float32_cloud == (case == "tiny-f32")
        # the same points: ``dense`` may already be in the index's voxel order (from the index cache)
        widened = o.stored.astype(np.float64)
        np.testing.assert_array_equal(widened[np.lexsort(widened.T)], o.dense[np.lexsort(o.dense.T)])
        raw = np.load(golden_dir / case / "dataset" / "dense_point_clouds" / f"{o.obj_id:03d}.npz")["points"]
        np.testing.assert_array_equal(o.stored, raw)


@pytest.mark.parametrize("case", ["tiny", "tiny-f32"])
def test_official_order_wrench_is_the_official_bits(golden_dir, case):
    """The literal official-order wrench (reference.py: stored-dtype transform, numpy 1.23 column
    mean, gravity in the pose files' dtype) reproduces the official wrench of every kept row of a
    golden view bit for bit — the centre and gravity rules are the official ones, not approximations."""
    entry = next(c for c in store.cases() if c.case == case)
    ds = Dataset(golden_dir / case / "dataset")
    gt = ds.load_scene(100, "realsense")
    view = entry.views[1]
    with open_submission(golden_dir / entry.submission) as r:
        arr = r.load(view_member(100, "realsense", view, "test_seen"))
    ref = reference_view(arr, gt, view)
    official = np.load(golden_dir / case / "official" / entry.name / "details" / "scene_0100" / f"{view:04d}.npz")
    np.testing.assert_array_equal(ref["rows"], official["rows"])
    np.testing.assert_array_equal(ref["wrench"], official["wrench"])
    np.testing.assert_allclose(ref["seal"], official["seal"], rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [1, 7, 8, 100, 129, 8192, 8193, 40000, 130001])
def test_compiled_float32_center_equals_the_official_numpy_one(n):
    """The compiled centre of a float32 cloud (float32 FMA products, numpy's pairwise sum in
    blocks of 8192) equals the literal numpy computation bit for bit, at every size boundary."""
    rng = np.random.default_rng(n)
    cloud = rng.uniform(-0.08, 0.08, size=(n, 3)).astype(np.float32)
    T = H.rigid(H.rot_x(0.4) @ H.rot_z(-0.9), (0.03, 0.01, 0.6)).astype(np.float32)
    with kernels.disabled():
        numpy_center = exact.official_center(cloud, T)
    compiled = exact.official_center(cloud, T)
    assert compiled.dtype == numpy_center.dtype == np.float32
    np.testing.assert_array_equal(compiled, numpy_center)
