"""The compiled kernels (:mod:`evaluator.kernels`) against the numpy path they replace.

Each kernel step — greedy NMS, cup collision, seal rim profile — must give the same decisions as
the vectorised numpy code (and so, through ``test_parity``/``test_reference_property``, as the
official evaluator and the literal reference). Scores are compared at 1e-12 (the transforms are
rounded the same way, so they agree far below the protocol's 1e-9).
"""

from __future__ import annotations

import contextlib
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaluator import kernels
from evaluator import protocol as P
from evaluator.geometry import transform_points
from evaluator.nms import nms
from evaluator.scene import score_view
from evaluator.seal import frame_margin, pose_deviation, rim_heights, rim_heights_object, seal_frames
from tests.evaluator import helpers as H
from tests.evaluator.test_reference_property import property_scene, random_suctions

needs_kernels = pytest.mark.skipif(kernels.active() is None, reason="compiled kernels not built or disabled")


def test_kernels_are_built_in_ci():
    """CI installs with a compiler: a missing extension there is a build regression, not a skip."""
    if os.environ.get("CI", "").lower() != "true" and not kernels.available():
        pytest.skip("compiled kernels not built on this machine (numpy path in use)")
    assert kernels.available()
    if os.environ.get("SUCTIONBOARD_NO_KERNELS", "") == "":
        assert kernels.active() is not None


@needs_kernels
def test_disabled_switches_to_numpy_and_back():
    assert kernels.active() is not None
    with kernels.disabled():
        assert kernels.active() is None
    assert kernels.active() is not None


def _both(fn, *args, **kw):
    fast = fn(*args, **kw)
    with kernels.disabled():
        slow = fn(*args, **kw)
    return fast, slow


# ----------------------------------------------------------------------------- NMS
def _clustered_rows(n: int, seed: int, spread: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-0.2, 0.2, size=(max(n // 8, 1), 3)) + [0, 0, 0.6]
    pts = centres[rng.integers(len(centres), size=n)] + rng.normal(scale=spread, size=(n, 3))
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs[rng.random(n) < 0.2] *= 1.3  # raw non-unit: dot may exceed 1 and disable suppression
    rows = np.column_stack([rng.permutation(n) / n, dirs, pts])
    if n > 4:  # exact duplicates and points exactly NMS_DIST apart along an axis
        rows[1] = rows[0]
        rows[3, 4:7] = rows[2, 4:7] + [P.NMS_DIST, 0, 0]
        rows[3, 1:4] = rows[2, 1:4]
    return rows[np.argsort(-rows[:, 0], kind="stable")]


@needs_kernels
@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(0, 400), seed=st.integers(0, 2**32 - 1), spread=st.sampled_from([0.002, 0.01, 0.03]))
def test_nms_kernel_equals_numpy(n, seed, spread):
    rows = _clustered_rows(n, seed, spread)
    fast, slow = _both(nms, rows)
    np.testing.assert_array_equal(fast, slow)


@needs_kernels
def _greedy_nms_literal(rows: np.ndarray) -> list[int]:
    """The official greedy loop, row by row (rows in score order)."""
    removed = np.zeros(len(rows), dtype=bool)
    for i in range(len(rows)):
        if removed[i]:
            continue
        for j in range(i + 1, len(rows)):
            e = rows[i, 4:7] - rows[j, 4:7]
            with np.errstate(over="ignore", invalid="ignore"):
                t = np.sqrt((e[0] * e[0] + e[1] * e[1]) + e[2] * e[2])
            di, dj = rows[i, 1:4], rows[j, 1:4]
            dot = (di[0] * dj[0] + di[1] * dj[1]) + di[2] * dj[2]
            if t < P.NMS_DIST and P.NMS_DOT_MIN <= dot <= P.NMS_DOT_MAX:
                removed[j] = True
    return np.flatnonzero(~removed).tolist()


@needs_kernels
@pytest.mark.parametrize("scale", [2e4, 1e12, 1e200])
def test_nms_kernel_huge_coordinates(scale):
    """Rows beyond the kernel's cell range share its outermost cells: pairs 1 cm apart out there
    are still suppressed, near ones unaffected (any finite array, PROTOCOL §6)."""
    rows = _clustered_rows(120, 4, 0.01)
    far = rows.copy()
    far[::4, 4] = scale
    far[1::4, 4] = scale * (1 + 1e-16) if scale > 1e15 else scale + 0.01  # the same point or 1 cm away
    far[1::4, 1:4] = far[::4, 1:4][: len(far[1::4])]
    far[2::4, 4:7] = -scale
    got = nms(far).tolist()
    assert got == _greedy_nms_literal(far)
    assert len(got) < len(far)


def test_nms_kernel_handles_far_points():
    """Far coordinates: the kernel and the numpy path agree (the scoring core accepts any finite
    array, PROTOCOL §6)."""
    rows = _clustered_rows(200, 3, 0.01)
    far = rows.copy()
    far[5, 4:7] = [2e4, 0, 0]
    far[6, 4:7] = far[5, 4:7] + [0.001, 0, 0]
    far[5, 1:4] = far[6, 1:4] = [0.0, 0.0, 1.0]
    fast, slow = _both(nms, far)
    np.testing.assert_array_equal(fast, slow)
    assert 6 not in fast.tolist() or 5 not in fast.tolist()
    f, _ = _both(nms, rows)
    assert f.size < rows.shape[0]  # suppression happened


# ----------------------------------------------------------------------------- association
@needs_kernels
@settings(max_examples=40, deadline=None, database=None)
@given(n=st.integers(1, 300), m=st.integers(1, 400), seed=st.integers(0, 2**32 - 1),
       groups=st.integers(1, 40), grid=st.booleans())
def test_nearest_clustered_equals_kd_tree(n, m, seed, groups, grid):
    """Any grouping of the scene points gives the KD-tree's answer, ties included: ``grid`` puts
    points and queries on a coarse lattice (many exact distance ties, duplicate points with
    different labels)."""
    from scipy.spatial import cKDTree

    from evaluator.association import nearest_object, nearest_object_clustered

    rng = np.random.default_rng(seed)
    if grid:
        scene = rng.integers(-3, 4, size=(m, 3)) * 0.01
        q = rng.integers(-5, 6, size=(n, 3)) * 0.005
    else:
        scene = rng.normal(scale=0.05, size=(m, 3))
        q = np.concatenate([rng.normal(scale=0.05, size=(n, 3)), [[1.0, 1.0, 3.0]]])  # one far away
    labels = rng.integers(0, 5, size=m)
    group = rng.integers(0, groups, size=m)
    order = np.argsort(group, kind="stable")
    offsets = np.searchsorted(group[order], np.arange(groups + 1))
    got = nearest_object_clustered(kernels.active(), q, scene, labels, order, offsets)
    want = nearest_object(q, scene, labels, cKDTree(scene))
    np.testing.assert_array_equal(got, want)
    # the clusters in groups (as the objects group them in score_view), empty groups included
    cuts = np.sort(rng.integers(0, groups + 1, size=int(rng.integers(1, 5))))
    grouped = nearest_object_clustered(kernels.active(), q, scene, labels, order, offsets,
                                       np.concatenate([[0], cuts, [groups]]))
    np.testing.assert_array_equal(grouped, want)


@needs_kernels
def test_nearest_clustered_with_overflowing_distances():
    """Distances that overflow to inf still name a real point (the lowest index), never -1."""
    from evaluator.association import nearest_object_clustered

    scene = np.array([[1e200, 0, 0], [-1e200, 0, 0], [0, 0, 1.0]])
    q = np.array([[-1e200, 1e200, 0.0], [0.0, 0.0, 0.5]])
    got = nearest_object_clustered(kernels.active(), q, scene, np.array([7, 8, 9]), np.arange(3), np.array([0, 1, 3]))
    assert got.tolist() == [7, 9]  # all distances inf: the lowest index, as a linear scan


# ----------------------------------------------------------------------------- seal
_DENSE = None


def dense_scene():
    """Two densely sampled objects (6 points/mm² on every face, like the real dense clouds) so
    that most tilted suctions see a complete rim: a 5 × 4 × 2.5 cm box and a 2 cm sphere."""
    global _DENSE
    if _DENSE is None:
        shapes = [H.box_shape((0.05, 0.04, 0.025), top_density=6.0, side_density=6.0, seed=21),
                  H.sphere_shape(0.02, density=6.0, seed=22)]
        o2t = [H.rigid(H.rot_z(0.4), (-0.03, 0.0, 0.0)), H.rigid(None, (0.04, 0.02, 0.02))]
        gt = H.make_scene(shapes, o2t, [H.tilted_camera(), H.look_at((0.2, -0.1, 0.4), (0.0, 0.0, 0.02))])
        _DENSE = (gt, shapes)
    return _DENSE


def _lines(gt, shape, obj: int, view: int, n: int, seed: int):
    """Suction lines on one object (camera frame) and the same lines in its frame: surface points
    with their normal tilted by up to 35° (ring heights then spread over more than a cell, so the
    kernel's early stop is exercised), a few reversed, a few anywhere with random directions."""
    rng = np.random.default_rng(seed)
    pose = gt.poses[view, obj].astype(np.float64)
    j = rng.integers(shape.dense.shape[0], size=n)
    p_obj = shape.dense[j].copy()
    normal = shape.normals[j]
    side = np.cross(normal, rng.normal(size=(n, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    tilt = np.radians(rng.uniform(0, 35, size=(n, 1)))
    d_obj = np.cos(tilt) * normal + np.sin(tilt) * side
    d_obj[rng.random(n) < 0.1] *= -1  # into the object
    wild = rng.random(n) < 0.1
    p_obj[wild] = rng.uniform(-0.05, 0.05, size=(int(wild.sum()), 3))
    d_obj[wild] = rng.normal(size=(int(wild.sum()), 3))
    d = d_obj @ pose[:3, :3].T
    d *= rng.uniform(0.5, 2.0, size=(n, 1))  # raw, not unit
    d[0] = [0.0, 0.0, -1.0]  # the camera axis: seal frame NaN
    p = transform_points(p_obj, pose)
    inv = np.linalg.inv(pose)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d @ inv[:3, :3].T
        u /= np.linalg.norm(u, axis=1, keepdims=True)
    return p, d, p @ inv[:3, :3].T + inv[:3, 3], u, pose


@needs_kernels
def test_kernel_rim_bins_equal_atan2_bins():
    """The kernel's cheap angle decides a bin only far from its edges; on or near an edge (and
    at ±π, on the axes, for tiny and huge radii) it must agree with ``bin_of(arctan2)``."""
    rng = np.random.default_rng(7)
    from evaluator.seal import BIN_EDGES, bin_of

    theta = np.concatenate([
        rng.uniform(-np.pi, np.pi, 200_000),
        np.repeat(BIN_EDGES, 200) + rng.normal(scale=1e-6, size=200 * BIN_EDGES.size),  # around the guard
        np.repeat(BIN_EDGES, 20) + rng.normal(scale=1e-14, size=20 * BIN_EDGES.size),  # ulps from edges
        np.nextafter(BIN_EDGES, np.inf), np.nextafter(BIN_EDGES, -np.inf), BIN_EDGES,
        [0.0, np.pi / 2, -np.pi / 2, np.pi, -np.pi],
    ])
    r = rng.choice([1e-300, 1e-9, 0.01, 1.0, 1e200], size=theta.size)
    lx, ly = r * np.cos(theta), r * np.sin(theta)
    lx = np.concatenate([lx, [-1.0, -1.0, 0.0, 0.0, 1.0]])
    ly = np.concatenate([ly, [0.0, -0.0, 1.0, -1.0, -0.0]])
    out = np.empty(lx.size, dtype=np.int64)
    kernels.active().rim_bins(lx, ly, BIN_EDGES, out)
    np.testing.assert_array_equal(out, bin_of(np.arctan2(ly, lx)))


@needs_kernels
@pytest.mark.parametrize("obj", [0, 1])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_seal_kernel_equals_brute_force_profile(obj, seed):
    gt, shapes = dense_scene()
    view = seed % 2
    p, d, p_o, u_o, pose = _lines(gt, shapes[obj], obj, view, 150, seed)
    index = gt.objects[obj].dense_index
    m = frame_margin(pose_deviation(pose[None])[0], p_o, index)  # the margins score_view uses
    assert 1e-6 < m < 1e-5
    h, f = rim_heights_object(index, pose, p, seal_frames(d), p_o, u_o, kernels.active(),
                              rho=P.SEAL_RING_OUTER + m, ring_min=P.SEAL_RING_INNER - m,
                              above=P.SEAL_INSIDE_HEIGHT - m, margin=m)
    # brute force: every dense point of the object against every suction
    cloud = transform_points(index.points, pose)
    K, M = p.shape[0], cloud.shape[0]
    owner = np.repeat(np.arange(K), M)
    h_ref, f_ref, ok = rim_heights(p, d, np.tile(cloud, (K, 1)), owner)
    assert not ok[0]
    np.testing.assert_array_equal(f[ok], f_ref[ok])
    # early stopping leaves failed suctions' profiles incomplete; compare the others bin by bin
    live = ok & ~f_ref
    np.testing.assert_array_equal(np.isneginf(h[live]), np.isneginf(h_ref[live]))
    np.testing.assert_allclose(h[live], h_ref[live], rtol=0, atol=1e-12)
    complete = live & ~np.isneginf(h_ref).any(axis=1)
    assert f_ref.sum() >= 5 and complete.sum() >= 30  # both outcomes well exercised


# ----------------------------------------------------------------------------- whole views
@needs_kernels
@settings(max_examples=30, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(0, 80), seed=st.integers(0, 2**32 - 1), view=st.integers(0, 1))
def test_score_view_kernels_equal_numpy(n, seed, view):
    gt, _ = property_scene()
    arr = random_suctions(n, seed, view)
    fast, slow = _both(score_view, arr, gt, view, keep_nms=True)
    np.testing.assert_array_equal(fast.nms, slow.nms)
    np.testing.assert_array_equal(fast.rows, slow.rows)
    np.testing.assert_array_equal(fast.obj_index, slow.obj_index)
    np.testing.assert_array_equal(fast.collision, slow.collision)
    np.testing.assert_allclose(fast.seal, slow.seal, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.wrench, slow.wrench, rtol=0, atol=0, equal_nan=True)
    np.testing.assert_array_equal(fast.precision, slow.precision)


@needs_kernels
@pytest.mark.parametrize("scale", [5e3, 1e6, 1e20, 1e100])
def test_far_suctions_are_scored_like_numpy(scale):
    """Suction points far outside every grid (either sign on every axis) stay in bounds in the
    kernels and give the numpy path's decisions (the scoring core accepts any finite array)."""
    gt, _ = property_scene()
    rng = np.random.default_rng(int(np.log10(scale)))
    arr = random_suctions(60, 3, 0)
    far = rng.random(60) < 0.4
    arr[far, 4:7] = rng.choice([-scale, scale], size=(int(far.sum()), 3)) * rng.uniform(0.5, 1, (int(far.sum()), 3))
    fast, slow = _both(score_view, arr, gt, 0, keep_nms=True)
    np.testing.assert_array_equal(fast.rows, slow.rows)
    np.testing.assert_array_equal(fast.obj_index, slow.obj_index)
    np.testing.assert_array_equal(fast.collision, slow.collision)
    np.testing.assert_allclose(fast.seal, slow.seal, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(fast.precision, slow.precision)


@needs_kernels
def test_seal_kernel_far_lines_stay_in_the_grid():
    """Lines 1e100 m away (any sign) miss the object: empty profiles, no failure, no wild index
    (checked under UBSan while developing: the slice ranges are clipped before any conversion)."""
    gt, _ = dense_scene()
    index = gt.objects[0].dense_index
    pose = gt.poses[0, 0].astype(np.float64)
    p_o = np.array([[1e100, 1e100, 1e100], [-1e100, 1e100, -1e100], [1e100, -1e100, 0.0], [0.0, 0.0, -1e100]])
    u_o = np.array([[0.9, 0.3, 0.1], [0.1, 0.9, 0.3], [0.3, 0.1, 0.9], [0.0, 0.0, 1.0]])
    u_o /= np.linalg.norm(u_o, axis=1, keepdims=True)
    p, d = p_o @ pose[:3, :3].T + pose[:3, 3], u_o @ pose[:3, :3].T
    h, f = rim_heights_object(index, pose, p, seal_frames(d), p_o, u_o, kernels.active(), rho=P.SEAL_RING_OUTER + 1e-6,
                              ring_min=P.SEAL_RING_INNER - 1e-6, above=P.SEAL_INSIDE_HEIGHT - 1e-6, margin=1e-6)
    assert not f[:3].any() and np.isneginf(h[:3]).all()


@needs_kernels
def test_synthetic_benchmark_scores_identically_on_both_paths(tiny_dataset, tiny_submission):
    """The synthetic benchmark (meshes from pybullet_data, sensor noise, both realistic and
    awkward geometry) scored from the Normal-STD baseline: every decision and every P@k equal on
    the compiled and the numpy path."""
    from evaluator.dataset import Dataset
    from evaluator.evaluate import score_submission_scene
    from evaluator.submission import open_submission

    ds = Dataset(tiny_dataset)
    scenes = ds.manifest.test_scenes()[:2]
    with open_submission(tiny_submission) as reader:
        fast = [score_submission_scene(ds, reader, s, "realsense", keep_nms=True) for s in scenes]
        with kernels.disabled():
            slow = [score_submission_scene(ds, reader, s, "realsense", keep_nms=True) for s in scenes]
    n_kept = 0
    for f, s in zip(fast, slow):
        np.testing.assert_array_equal(f.res, s.res)
        for a, b in zip(f.views, s.views):
            np.testing.assert_array_equal(a.nms, b.nms)
            np.testing.assert_array_equal(a.rows, b.rows)
            np.testing.assert_array_equal(a.collision, b.collision)
            np.testing.assert_allclose(a.seal, b.seal, rtol=0, atol=1e-12)
            n_kept += a.rows.shape[0]
    assert n_kept > 0 and any(v.seal.max(initial=0) > 0.5 for r in fast for v in r.views)


@needs_kernels
@pytest.mark.parametrize("scale", [1e200, 1.7e308])
def test_score_view_accepts_any_finite_coordinates(scale):
    """Points whose distances overflow: scored (they seal nothing), never an error or a wild index."""
    gt, _ = property_scene()
    arr = random_suctions(60, 1, 0)
    arr[::4, 4] = scale
    arr[1::7, 5:7] = -scale
    with np.errstate(all="ignore"):
        d = score_view(arr, gt, 0)
    far = np.abs(d.rows[:, 4:7]).max(axis=1) > 1e100
    assert far.any() and (d.seal[far] == 0).all()
    assert (d.seal[~far] > 0).any()  # the near rows are still scored
    assert np.isfinite(d.precision).all()


@needs_kernels
def test_seal_kernel_variants_give_the_same_bits(monkeypatch):
    """The seal kernel is compiled for AVX2 + FMA, FMA alone and the baseline x86-64 (the machine
    picks the widest it supports; ``SUCTIONBOARD_KERNEL_ISA`` caps it): every variant this CPU
    runs gives the same profiles, bit for bit, on dense objects with tilted, reversed and wild
    lines and both float64 and float32 transforms."""
    gt, shapes = dense_scene()
    runs: dict[str, list[np.ndarray]] = {}
    for isa in ("avx2", "fma", "default"):
        monkeypatch.setenv("SUCTIONBOARD_KERNEL_ISA", isa)
        out = []
        for obj in (0, 1):
            for seed in (3, 4):
                p, d, p_o, u_o, pose = _lines(gt, shapes[obj], obj, seed % 2, 120, seed)
                index = gt.objects[obj].dense_index
                m = frame_margin(pose_deviation(pose[None])[0], p_o, index)
                for f32 in (False, True):
                    h, f = rim_heights_object(index, pose.astype(np.float32).astype(np.float64) if f32 else pose,
                                              p, seal_frames(d), p_o, u_o, kernels.active(),
                                              rho=P.SEAL_RING_OUTER + m, ring_min=P.SEAL_RING_INNER - m,
                                              above=P.SEAL_INSIDE_HEIGHT - m, margin=m, float32=f32)
                    out += [h.copy(), f.copy()]
        runs[isa] = out
    assert sum(int(np.isfinite(h).sum()) for h in runs["default"][::2]) > 10_000  # profiles were filled
    for isa in ("fma", "avx2"):
        assert len(runs[isa]) == len(runs["default"])
        for a, b in zip(runs[isa], runs["default"]):
            assert a.tobytes() == b.tobytes(), isa


def test_frame_margins_equal_one_frame_margin_per_object():
    """The batched margins (score_view's) are :func:`frame_margin` object by object, to the bit,
    non-finite suction points included."""
    from evaluator.seal import frame_margins

    gt, shapes = dense_scene()
    rng = np.random.default_rng(9)
    idx = [gt.objects[o].dense_index for o in (0, 1, 0)]
    pts = [rng.normal(scale=0.05, size=(n, 3)) for n in (5, 1, 7)]
    pts[2][3] = np.nan
    eps = np.array([1e-7, 3e-6, 0.0])
    starts = np.cumsum([0] + [len(p) for p in pts]).tolist()
    got = frame_margins(eps, np.concatenate(pts), starts, np.array([ix.center for ix in idx]), [ix.radius for ix in idx])
    want = [frame_margin(e, p, ix) for e, p, ix in zip(eps, pts, idx)]
    assert [float(g).hex() for g in got] == [float(w).hex() for w in want]


@needs_kernels
@pytest.mark.parametrize("float32", [False, True])
def test_score_scene_batches_give_each_views_own_result(monkeypatch, float32):
    """``score_scene`` scores batches of views together (their rim profiles in one kernel call per
    object, suctions of all the views sorted by place): every view's details equal scoring that
    view alone, bit for bit — batches of 3 over 8 views (a short last batch), views with no rows,
    with every row colliding or in the air, float64 and float32 clouds, and on the numpy path."""
    from evaluator import scene as S

    _, shapes = dense_scene()
    eyes = [(0.0, -0.3, 0.5), (0.25, 0.1, 0.45), (-0.2, 0.2, 0.4), (0.1, 0.3, 0.35), (-0.3, -0.1, 0.3),
            (0.05, 0.05, 0.6), (0.3, -0.25, 0.3), (-0.1, -0.3, 0.45)]
    o2t = [H.rigid(H.rot_z(0.4), (-0.03, 0.0, 0.0)), H.rigid(None, (0.04, 0.02, 0.02))]  # as dense_scene's
    gt = H.make_scene(shapes, o2t, [H.look_at(e, (0.0, 0.0, 0.02)) for e in eyes], float32=float32)
    rng = np.random.default_rng(5)
    arrays = {}
    for v in range(8):  # points on the objects' surfaces along their normals (tilted), a few in the air
        n = int(rng.integers(20, 70))
        o = rng.integers(len(shapes), size=n)
        rows = np.zeros((n, 7))
        for i in range(n):
            s, pose = shapes[o[i]], gt.poses[v, o[i]].astype(np.float64)
            j = int(rng.integers(len(s.dense)))
            rows[i, 4:7] = H.to_camera(s.dense[j][None], pose)[0]
            d = pose[:3, :3] @ (s.normals[j] + rng.normal(scale=0.05, size=3))
            rows[i, 1:4] = d / np.linalg.norm(d)
        air = rng.random(n) < 0.15
        rows[air, 4:7] += rng.normal(scale=0.05, size=(int(air.sum()), 3))
        rows[:, 0] = rng.permutation(n) / n
        arrays[v] = rows
    arrays[3] = np.zeros((0, 7))
    arrays[5] = arrays[5][:1]
    monkeypatch.setattr(S, "VIEW_BATCH", 3)
    for numpy_path in (False, True):
        ctx = kernels.disabled() if numpy_path else contextlib.nullcontext()
        with ctx:
            batched = S.score_scene(gt, arrays, keep_nms=True)
            alone = [S.score_view(arrays[v], gt, v, keep_nms=True) for v in range(8)]
        assert [d.view for d in batched.views] == list(range(8))
        assert sum(int((d.seal > 0).sum()) for d in alone) >= 15  # seals were computed
        for a, b in zip(batched.views, alone):
            for name in ("rows", "obj_index", "seal", "wrench", "collision", "precision", "nms"):
                assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), (numpy_path, a.view, name)
            assert (a.n_rows, a.n_survivors, a.rechecked) == (b.n_rows, b.n_survivors, b.rechecked)
        np.testing.assert_array_equal(batched.res, np.stack([d.precision for d in alone]))
