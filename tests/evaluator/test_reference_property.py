"""Property test: the fast per-view pipeline (:func:`evaluator.scene.score_view`) equals the literal
reference (:func:`evaluator.reference.reference_view`) on random suction sets.

The scene (built in memory, frames as in :mod:`tests.evaluator.helpers`): a 4 × 4 × 1.5 cm plate,
a 3 × 3 × 4 cm box and a 1.5 cm sphere on the table, close enough to each other that cups hit
neighbours and the table; two camera views. Dense clouds are kept small (~25k points in all) so
the brute-force reference stays fast. Suctions mix points on the surfaces (with outward, slightly
tilted normals), points in the air, near-duplicates (NMS), raw non-unit, zero, camera-axis and
float32-normalised directions, with distinct scores (a permutation).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from evaluator.reference import reference_view
from evaluator.scene import score_view
from tests.evaluator import helpers as H

_SCENES: dict[bool, tuple] = {}


def property_scene(float32: bool = False):
    """The shared hand-built scene (built once per process; SceneGT objects are read-only here).
    ``float32``: the same scene with its dense clouds and table→camera poses stored as float32."""
    if float32 not in _SCENES:
        shapes = [
            H.box_shape((0.04, 0.04, 0.015), top_density=6.0, side_density=0.5, seed=11),
            H.box_shape((0.03, 0.03, 0.04), top_density=6.0, side_density=0.5, seed=12),
            H.sphere_shape(0.015, density=1.5, seed=13),
        ]
        o2t = [H.rigid(H.rot_z(0.3), (-0.045, 0.0, 0.0)),
               H.rigid(H.rot_z(-0.5), (0.01, 0.03, 0.0)),
               H.rigid(None, (0.0, -0.035, 0.015))]
        cams = [H.tilted_camera(), H.look_at((0.25, 0.1, 0.45), (0.0, 0.0, 0.02))]
        gt = H.make_scene(shapes, o2t, cams, obj_ids=[3, 7, 9], float32=float32)
        _SCENES[float32] = (gt, shapes)
    return _SCENES[float32]


def random_suctions(n: int, seed: int, view: int, as_float32: bool = False) -> np.ndarray:
    """(n, 7 or 8) suction rows for view ``view`` of :func:`property_scene` (camera frame, metres)."""
    gt, shapes = property_scene()
    rng = np.random.default_rng(seed)
    T_tc = gt.table_to_camera[view]
    out = np.zeros((n, 7))
    for i in range(n):
        kind = rng.choice(["surface", "air", "near"], p=[0.7, 0.12, 0.18])
        if kind == "near" and i == 0:
            kind = "surface"
        if kind == "surface":
            o = int(rng.integers(len(shapes)))
            j = int(rng.integers(len(shapes[o].dense)))
            pose = gt.poses[view, o].astype(np.float64)
            offset = 0.0 if rng.random() < 0.5 else rng.uniform(-0.001, 0.002)
            p = H.to_camera((shapes[o].dense[j] + offset * shapes[o].normals[j])[None], pose)[0]
            n_obj = shapes[o].normals[j] + rng.normal(scale=0.04, size=3) * (rng.random() < 0.7)
            d = pose[:3, :3] @ n_obj
            d /= np.linalg.norm(d)
        elif kind == "air":
            p = H.to_camera(rng.uniform([-0.12, -0.12, 0.0], [0.12, 0.12, 0.12])[None], T_tc)[0]
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
        else:  # near an earlier row: NMS material
            k = int(rng.integers(i))
            p = out[k, 4:7] + rng.normal(scale=0.006, size=3)
            d = out[k, 1:4].copy()
            if rng.random() < 0.3:
                d = -d
            elif rng.random() < 0.5:
                d = d + rng.normal(scale=0.2, size=3)
                d /= max(np.linalg.norm(d), 1e-12)
        u = rng.random()
        if u < 0.10:
            d = d * rng.uniform(0.5, 2.0)  # raw, not unit
        elif u < 0.13:
            d = np.zeros(3)
        elif u < 0.16:
            d = np.array([0.0, 0.0, -1.0 if rng.random() < 0.8 else 1.0])  # camera axis
        elif u < 0.40:
            d = d.astype(np.float32).astype(np.float64)  # float32-normalised
        out[i, 1:4] = d
        out[i, 4:7] = p
    out[:, 0] = (rng.permutation(n) + 1) / (n + 1)
    if as_float32:
        out = out.astype(np.float32)
    if rng.random() < 0.3:
        out = np.hstack([out, rng.normal(size=(n, 1)).astype(out.dtype)])  # ignored column
    return out


def assert_same(arr: np.ndarray, view: int, float32: bool = False):
    """score_view and reference_view agree (PROTOCOL §7 tolerances). Returns the fast result."""
    gt, _ = property_scene(float32)
    got = score_view(arr, gt, view, keep_nms=True)
    ref = reference_view(arr, gt, view)
    np.testing.assert_array_equal(got.nms, ref["nms"])
    np.testing.assert_array_equal(got.rows, ref["rows"])
    assert got.obj_index.tolist() == ref["obj_index"].tolist()
    assert got.collision.tolist() == ref["collision"].tolist()
    np.testing.assert_allclose(got.seal, ref["seal"], rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(got.wrench, ref["wrench"], rtol=0, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(got.precision, ref["precision"], rtol=0, atol=1e-12)
    return got


@settings(max_examples=25, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(0, 60), seed=st.integers(0, 2**32 - 1), view=st.integers(0, 1), as_float32=st.booleans())
def test_score_view_equals_reference(n, seed, view, as_float32):
    assert_same(random_suctions(n, seed, view, as_float32), view)


@settings(max_examples=10, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 60), seed=st.integers(0, 2**32 - 1), view=st.integers(0, 1))
def test_score_view_equals_reference_float32_stored(n, seed, view):
    """The same with float32-stored dense clouds and pose files: float32 transforms, centre and
    gravity on both sides (PROTOCOL §2.2, §4.6)."""
    assert_same(random_suctions(n, seed, view), view, float32=True)


def test_float32_storage_changes_scores():
    """The float32 scene really differs from the float64 one (else the test above proves nothing)."""
    arr = random_suctions(60, 1, 0)
    a, b = assert_same(arr, 0), assert_same(arr, 0, float32=True)
    ok = ~a.collision & (a.seal > 0)
    assert ok.any() and np.abs(a.seal[ok] - b.seal[ok]).max() > 1e-9 and np.abs(a.wrench[ok] - b.wrench[ok]).max() > 1e-9


@pytest.mark.parametrize("seed, view", [(1, 0), (2, 1)])
def test_generator_exercises_every_branch(seed, view):
    """With a fixed seed and 60 rows the generated sets reach every decision the property checks:
    suppression, the cap, collisions, seals both succeeding and failing, NaN wrench."""
    got = assert_same(random_suctions(60, seed, view), view)
    assert got.n_survivors < 60  # NMS removed some
    assert len(set(got.obj_index.tolist())) == 3
    assert got.collision.any() and not got.collision.all()
    assert (got.seal > 0.5).any() and ((got.seal == 0) & ~got.collision).any()
    assert np.isnan(got.wrench).any() or (got.wrench == 0).any()
    assert got.precision[0, 0] >= 0.0 and got.precision.max() > 0.0


def test_dense_suctions_hit_the_per_object_cap():
    arr = random_suctions(60, 5, 0)
    d = np.array([0.3, 0.4, -0.8])
    arr[:, 1:4] = 1.5 * d / np.linalg.norm(d)  # one scaled direction: dot = 2.25 > 1, NMS keeps all
    got = assert_same(arr, 0)
    assert got.n_survivors == 60
    assert max(np.bincount(got.obj_index)) == 10
