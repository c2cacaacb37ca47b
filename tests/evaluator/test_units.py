"""Unit tests of the scoring core on hand-built geometry with exact expectations (PROTOCOL.md §2–4).

Scenes come from :mod:`tests.evaluator.helpers` (frames documented there): a 6 × 6 × 2 cm plate
standing on the table at the origin, seen by the tilted test camera unless stated otherwise.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluator.association import cap_per_object, cap_sorted, nearest_object
from evaluator.collision import collision_mask, cup_frame
from evaluator.dataset import Dataset, read_annotation_xml
from evaluator.geometry import (pose_from_annotation, quat2mat, table_grid, transform_points,
                                voxel_down_sample)
from evaluator.nms import nms, order_by_score, pair_dot
from evaluator.precision import precision_at_k
from evaluator.scene import score_scene, score_view
from evaluator.seal import seal_frame, seal_scores
from evaluator.wrench import gravity_in_camera, wrench_scores
from tests.evaluator import helpers as H

PLATE_TOP = 0.02  # m, top face height of the default plate (object frame z)
UP = (0.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def plate() -> H.Shape:
    return H.plate_shape()


@pytest.fixture(scope="module")
def plate_scene(plate):
    return H.make_scene([plate], [H.rigid()], H.tilted_camera())


def _dense_cam(gt, obj=0, view=0):
    return H.to_camera(gt.objects[obj].dense, gt.poses[view, obj])


def _one(gt, p, d, score=0.9):
    return score_view(H.rows([score], d[None], p[None]), gt, 0)


def _expected_wrench(p, d, center, g):
    """Independent statement of §4.6: τ = c × G, c = centre − p, projected on the cup y and z axes."""
    x = d / np.linalg.norm(d)
    y = np.array([-d[1], d[0], 0.0])
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    tau = np.cross(center - p, g)
    t = max(abs(tau @ y), abs(tau @ z))
    return 1.0 - min(t / (15.6 * 0.01 * math.pi), 1.0)


# --------------------------------------------------------------------------- seal (§4.5)
def test_cup_on_plate_centre_seals_with_score_one(plate_scene):
    p, d = H.surface_suction(plate_scene, 0, (0, 0, PLATE_TOP), UP)
    assert abs(d[2]) < 0.999  # not parallel to the camera axis (the tilted camera)
    direct = seal_scores(p[None], d[None], _dense_cam(plate_scene))
    assert direct.shape == (1,) and direct.dtype == np.float64
    assert abs(direct[0] - 1.0) < 1e-9
    v = _one(plate_scene, p, d)
    assert not v.collision[0]
    assert abs(v.seal[0] - 1.0) < 1e-9
    # wrench as the formula says, with the official (point-not-direction) gravity
    center = _dense_cam(plate_scene).mean(axis=0)
    g = gravity_in_camera(plate_scene.table_to_camera[0])
    expected = _expected_wrench(p, d, center, g)
    assert 0.5 < expected < 1.0  # the gravity quirk tilts g away from −d: some torque
    assert abs(v.wrench[0] - expected) < 1e-9
    assert abs(wrench_scores(p[None], d[None], center, g)[0] - expected) < 1e-12


@pytest.mark.parametrize("where", [(0.03, 0.0), (0.0, -0.03), (0.03, 0.03), (-0.025, 0.0)])
def test_cup_on_plate_edge_fails_seal(plate_scene, where):
    p, d = H.surface_suction(plate_scene, 0, (where[0], where[1], PLATE_TOP), UP)
    assert seal_scores(p[None], d[None], _dense_cam(plate_scene))[0] == 0.0
    assert _one(plate_scene, p, d).seal[0] == 0.0


def test_cup_close_to_edge_partially_off_plate_scores_between_zero_and_one(plate_scene):
    # the ring (r up to 11 mm) reaches 1 mm past the edge: the side face lowers a few bins
    p, d = H.surface_suction(plate_scene, 0, (0.021, 0.0, PLATE_TOP), UP)
    s = seal_scores(p[None], d[None], _dense_cam(plate_scene))[0]
    assert 0.0 < s < 0.99


def _plate_with_bump(plate, height, radius_xy=0.003):
    """The plate's dense cloud plus a few points ``height`` above the top face, inside the cup."""
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    bump = np.stack([radius_xy * np.cos(ang), radius_xy * np.sin(ang), np.full(8, PLATE_TOP + height)], axis=1)
    return H.Shape(plate.model, np.concatenate([plate.dense, bump]),
                   np.concatenate([plate.normals, np.tile([0.0, 0.0, 1.0], (8, 1))]))


@pytest.mark.parametrize("height, expect_seal", [(0.006, False), (0.0051, False), (0.0049, True), (0.004, True)])
def test_protrusion_inside_cup_above_5mm_fails(plate, height, expect_seal):
    gt = H.make_scene([_plate_with_bump(plate, height)], [H.rigid()], H.tilted_camera())
    p, d = H.surface_suction(gt, 0, (0, 0, PLATE_TOP), UP)
    direct = seal_scores(p[None], d[None], _dense_cam(gt))[0]
    v = _one(gt, p, d)
    if expect_seal:  # a bump below 5 mm inside the ring does not touch the rim
        assert abs(direct - 1.0) < 1e-9 and abs(v.seal[0] - 1.0) < 1e-9
    else:
        assert direct == 0.0 and v.seal[0] == 0.0


def test_empty_angular_bin_fails_seal(plate):
    # cut a 12° sector (more than a 5° bin) through the whole plate around its centre: the ring
    # is a cylinder, so bottom-face points would otherwise fill the bin (at 2 cm depth)
    ang = np.arctan2(plate.dense[:, 1], plate.dense[:, 0])
    hole = np.abs(ang - 0.5) < np.deg2rad(6)
    gt = H.make_scene([H.Shape(plate.model, plate.dense[~hole], plate.normals[~hole])], [H.rigid()],
                      H.tilted_camera())
    p, d = H.surface_suction(gt, 0, (0, 0, PLATE_TOP), UP)
    assert seal_scores(p[None], d[None], _dense_cam(gt))[0] == 0.0
    # the same cup 2 cm away (ring away from the hole) still seals
    p2, d2 = H.surface_suction(gt, 0, (-0.005, -0.01, PLATE_TOP), UP)
    assert abs(seal_scores(p2[None], d2[None], _dense_cam(gt))[0] - 1.0) < 1e-9


def test_direction_along_camera_axis_gives_seal_zero_and_wrench_nan(plate):
    # straight-down camera: the plate normal is exactly camera −z; §4.5 and §4.6 have no fallback
    gt = H.make_scene([plate], [H.rigid()], H.straight_down_camera(0.5))
    p, d = H.surface_suction(gt, 0, (0, 0, PLATE_TOP), UP)
    np.testing.assert_array_equal(d, [0.0, 0.0, -1.0])
    assert np.isnan(seal_frame(d)).any()
    assert seal_scores(p[None], d[None], _dense_cam(gt))[0] == 0.0
    v = _one(gt, p, d)
    assert v.seal[0] == 0.0 and np.isnan(v.wrench[0]) and not v.collision[0]
    assert np.all(v.precision == 0.0)


def test_tilted_cup_loses_seal_quality(plate_scene):
    p, _ = H.surface_suction(plate_scene, 0, (0, 0, PLATE_TOP), UP)
    scores = []
    for tilt in (0.0, 0.02, 0.05):
        _, d = H.surface_suction(plate_scene, 0, (0, 0, PLATE_TOP), (np.sin(tilt), 0.0, np.cos(tilt)))
        scores.append(seal_scores(p[None], d[None], _dense_cam(plate_scene))[0])
    assert scores[0] > scores[1] > scores[2] > 0.0


# --------------------------------------------------------------------------- collision (§4.4)
@pytest.mark.parametrize("depth, radial, hit", [
    (0.05, 0.0, True), (0.05, 0.0095, True), (0.05, 0.0105, False), (0.0105, 0.0, True),
    (0.0095, 0.0, False), (0.0995, 0.0, True), (0.1005, 0.0, False), (-0.05, 0.0, False),
])
def test_collision_cylinder(depth, radial, hit):
    p = np.array([0.01, -0.02, 0.5])
    d = np.array([0.3, -0.2, -1.0])
    d /= np.linalg.norm(d)
    perp = np.cross(d, [1.0, 0.0, 0.0])
    perp /= np.linalg.norm(perp)
    obstacle = p + depth * d + radial * perp
    assert collision_mask(p[None], d[None], obstacle[None])[0] == hit


def test_zero_direction_never_collides():
    p = np.zeros((1, 3))
    obstacles = np.random.default_rng(0).uniform(-0.05, 0.05, size=(500, 3))
    assert np.isnan(cup_frame(np.zeros(3))).any()
    assert not collision_mask(p, np.zeros((1, 3)), obstacles)[0]


def test_cup_frame_is_float32_with_fallback_axis():
    R = cup_frame(np.array([0.0, 0.0, -2.0]))
    assert R.dtype == np.float32
    np.testing.assert_array_equal(R[:, 0], [0, 0, -1])
    np.testing.assert_array_equal(R[:, 1], [0, 1, 0])  # (−d_y, d_x, 0) = 0 → (0, 1, 0)


def test_suction_under_another_object_collides(plate):
    blocker = H.box_shape((0.04, 0.04, 0.01), seed=3)
    free = H.make_scene([plate], [H.rigid()], H.tilted_camera())
    blocked = H.make_scene([plate, blocker], [H.rigid(), H.rigid(t=(0.0, 0.0, 0.06))], H.tilted_camera())
    p, d = H.surface_suction(free, 0, (0, 0, PLATE_TOP), UP)
    v_free = _one(free, p, d)
    v_blk = _one(blocked, p, d)
    assert not v_free.collision[0] and v_free.seal[0] > 0.999 and v_free.wrench[0] > 0.5
    assert v_blk.obj_index.tolist() == [0]  # still the plate's suction
    assert v_blk.collision[0]
    assert v_blk.seal[0] == 0.0 and v_blk.wrench[0] == 0.0
    assert np.all(v_blk.precision == 0.0) and v_free.precision[0, 0] == 1.0


def test_cup_next_to_table_collides_with_table_grid(plate_scene):
    # on the +x side face, pointing horizontally: at 5 mm height the cylinder dips below z = 0
    low_p, low_d = H.surface_suction(plate_scene, 0, (0.03, 0.0, 0.005), (1.0, 0.0, 0.0))
    high_p, high_d = H.surface_suction(plate_scene, 0, (0.03, 0.0, 0.015), (1.0, 0.0, 0.0))
    assert _one(plate_scene, low_p, low_d).collision.tolist() == [True]
    assert _one(plate_scene, high_p, high_d).collision.tolist() == [False]


# --------------------------------------------------------------------------- wrench and gravity (§4.6)
def test_gravity_is_the_mapped_point_not_the_rotated_direction():
    T = H.tilted_camera()
    g = gravity_in_camera(T)
    point = T[:3, :3] @ np.array([0.0, 0.0, -1.0]) + T[:3, 3]
    np.testing.assert_allclose(g, 9.8 * point / np.linalg.norm(point), rtol=0, atol=1e-12)
    rotated = 9.8 * (T[:3, :3] @ np.array([0.0, 0.0, -1.0]))
    angle = math.degrees(math.acos(np.clip(g @ rotated / 9.8 ** 2, -1, 1)))
    assert 5.0 < angle < 20.0  # ~11.3°: atan(0.3 / 1.5)
    assert abs(np.linalg.norm(g) - 9.8) < 1e-12
    # without translation the quirk is invisible: point and direction agree
    R_only = T.copy()
    R_only[:3, 3] = 0.0
    np.testing.assert_allclose(gravity_in_camera(R_only), rotated, atol=1e-12)
    # a straight-down camera above the origin also hides it
    np.testing.assert_allclose(gravity_in_camera(H.straight_down_camera(0.5)), [0, 0, 9.8], atol=1e-12)


def test_torque_zero_when_cup_above_centre_along_gravity():
    T = H.tilted_camera()
    g = gravity_in_camera(T)
    center = np.array([0.02, -0.01, 0.55])
    d = -g / np.linalg.norm(g)  # cup pulls straight up against (the protocol's) gravity
    p = center + 0.01 * d
    assert abs(wrench_scores(p[None], d[None], center, g)[0] - 1.0) < 1e-12
    # offset by 2 cm along the cup's y axis: τ = 0.02 · 9.8 about the cup z axis
    y = np.array([-d[1], d[0], 0.0])
    y /= np.linalg.norm(y)
    w_off = wrench_scores((p + 0.02 * y)[None], d[None], center, g)[0]
    assert abs(w_off - (1.0 - 0.02 * 9.8 / (15.6 * 0.01 * math.pi))) < 1e-12
    # further offsets lower it more, then it clips at 0
    w = wrench_scores(np.stack([p + s * y for s in (0.0, 0.01, 0.02, 0.04, 0.1)]), np.tile(d, (5, 1)), center, g)
    assert np.all(np.diff(w) < 0) and w[-1] == 0.0
    # a raw (unnormalised) direction gives the same wrench
    assert abs(wrench_scores(p[None], 3.0 * d[None], center, g)[0] - 1.0) < 1e-12


def test_wrench_formula_random_against_cross_product():
    rng = np.random.default_rng(5)
    g = gravity_in_camera(H.tilted_camera())
    center = np.array([0.0, 0.01, 0.5])
    p = center + rng.normal(scale=0.02, size=(20, 3))
    d = rng.normal(size=(20, 3))
    got = wrench_scores(p, d, center, g)
    want = [_expected_wrench(p[i], d[i], center, g) for i in range(20)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------- NMS (§4.1, §6)
def _sorted_rows(points, dirs):
    """Rows already in score order (descending, distinct)."""
    return H.rows(np.linspace(1.0, 0.5, len(points)), dirs, points)


def test_nms_suppresses_within_2cm_greedily():
    d = np.tile([0.0, 0.6, -0.8], (5, 1))
    pts = np.array([[0.0, 0, 0.5], [0.015, 0, 0.5], [0.03, 0, 0.5], [0.0199, 0, 0.5], [0.0, 0.02, 0.5]])
    # row1 is removed by row0; row2 is 1.5 cm from (removed) row1 but 3 cm from row0: kept;
    # row3 is within 2 cm of row0 (and row2); row4 is exactly 2 cm away: kept (strict <)
    assert nms(_sorted_rows(pts, d)).tolist() == [0, 2, 4]


def test_nms_opposite_directions_suppressed_but_dot_below_minus_one_survives():
    pts = np.array([[0.0, 0, 0.5], [0.001, 0, 0.5], [0.0, 0.001, 0.5]])
    d = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0000001]])
    assert pair_dot(d[:1], d[1:2])[0] == -1.0
    assert nms(_sorted_rows(pts, d)).tolist() == [0, 2]
    # scaled (non-unit) directions give dot > 1 and disable suppression: the loophole
    d2 = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert nms(_sorted_rows(pts, d2)).tolist() == [0, 1]


def _float32_unit(v):
    return (v / np.linalg.norm(v)).astype(np.float32).astype(np.float64)


def test_nms_float32_normalised_duplicates_with_dot_above_one_both_survive():
    rng = np.random.default_rng(0)
    above = below = None
    for _ in range(200):
        u = _float32_unit(rng.normal(size=3))
        dot = pair_dot(u[None], u[None])[0]
        if dot > 1.0 and above is None:
            above = u
        if dot <= 1.0 and below is None:
            below = u
        if above is not None and below is not None:
            break
    assert above is not None and below is not None
    pts = np.array([[0.0, 0.0, 0.5], [0.001, 0.0, 0.5]])
    assert nms(_sorted_rows(pts, np.stack([above, above]))).tolist() == [0, 1]
    assert nms(_sorted_rows(pts, np.stack([below, below]))).tolist() == [0]


def test_nms_empty_and_single():
    assert nms(np.zeros((0, 7))).tolist() == []
    assert nms(H.rows([1.0], [[0, 0, 1.0]], [[0, 0, 0.5]])).tolist() == [0]


def test_order_by_score_is_stable_descending():
    s = np.array([0.5, 0.9, 0.5, 0.9, 0.1, 0.5])
    assert order_by_score(s).tolist() == [1, 3, 0, 2, 5, 4]


def test_tied_duplicates_first_input_row_survives(plate_scene):
    p, d = H.surface_suction(plate_scene, 0, (0, 0, PLATE_TOP), UP)
    r = H.rows([0.5, 0.5, 0.7], [d, d, d], [p + [0.005, 0, 0], p, p + [0.03, 0, 0]])
    r = np.hstack([r, np.arange(3.0)[:, None]])  # column 7: an id (ignored by scoring)
    v = score_view(r, plate_scene, 0, keep_nms=True)
    # 0.7 first; of the tied pair within 2 cm, the first input row (row 0) survives
    np.testing.assert_array_equal(v.nms, r[[2, 0], :7])


# --------------------------------------------------------------------------- association and cap (§4.2–4.3)
def test_nearest_object_first_index_on_exact_ties():
    scene = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
    q = np.zeros((1, 3))
    for first in range(6):
        labels = np.full(6, 0)
        labels[first] = 1
        # every scene point is at distance exactly 1; the lowest index wins
        order = [first] + [i for i in range(6) if i != first]
        assert nearest_object(q, scene[order], labels[order])[0] == 1
    labels = np.array([3, 1, 2])
    assert nearest_object(np.array([[0.2, 0, 0], [0, 0, -5.0]]), scene[[0, 1, 5]], labels).tolist() == [3, 2]


def _thirty_equidistant_points():
    """The 30 integer points at distance exactly 5 from the origin: permutations/signs of (5,0,0), (3,4,0)."""
    import itertools

    pts = set()
    for base in ((5, 0, 0), (3, 4, 0)):
        for perm in itertools.permutations(base):
            for signs in itertools.product((1, -1), repeat=3):
                pts.add(tuple(s * v for s, v in zip(signs, perm)))
    return np.array(sorted(pts), dtype=np.float64)


def test_nearest_object_first_index_with_many_exact_ties():
    pts = _thirty_equidistant_points()
    assert len(pts) == 30 and np.all(np.linalg.norm(pts, axis=1) == 5.0)
    wrong = []
    for first in range(30):
        order = [first] + [i for i in range(30) if i != first]
        labels = np.zeros(30, dtype=np.int64)
        labels[0] = 1  # the scene point at index 0 (= pts[first]) is the only one labelled 1
        if nearest_object(np.zeros((1, 3)), pts[order], labels)[0] != 1:
            wrong.append(first)
    assert wrong == []


def test_nearest_object_in_score_view_no_distance_limit(plate):
    box = H.box_shape((0.03, 0.03, 0.03), seed=2)
    gt = H.make_scene([plate, box], [H.rigid(), H.rigid(t=(0.15, 0.0, 0.0))], H.tilted_camera())
    T = gt.table_to_camera[0]
    air = H.to_camera(np.array([[0.0, 0.0, 0.3], [0.16, 0.0, 0.4], [-0.3, 0.0, 0.0]]), T)
    d = np.tile([0.0, 0.0, -1.0], (3, 1)) + [0.1, 0.0, 0.0]
    v = score_view(H.rows([0.3, 0.2, 0.1], d, air), gt, 0)
    # kept rows are listed object by object (XML order)
    assert v.obj_index.tolist() == [0, 0, 1]
    np.testing.assert_array_equal(v.rows[:, 0], [0.3, 0.1, 0.2])


def test_cap_per_object_keeps_top_ten_stably():
    obj = np.array([0] * 15 + [1] * 3)
    scores = np.concatenate([np.array([0.5] * 5 + list(np.linspace(0.9, 0.1, 10))), [0.3, 0.2, 0.1]])
    out = cap_per_object(obj, scores, 3)
    assert [len(o) for o in out] == [10, 3, 0]
    # 0.9 … 0.54 (rows 5–9), then the 5 tied 0.5 rows in input order (rows 0–4); 0.46… dropped
    assert out[0].tolist() == [5, 6, 7, 8, 9, 0, 1, 2, 3, 4]
    assert out[1].tolist() == [15, 16, 17]


def test_cap_sorted_matches_cap_per_object_on_score_ordered_rows():
    """The one-sort cap of score_view equals the per-object stable sorts, concatenated, on rows
    in score order (ties, signed zeros, infinities and NaN scores included)."""
    rng = np.random.default_rng(7)
    for trial in range(200):
        n, n_obj = int(rng.integers(0, 60)), int(rng.integers(1, 6))
        scores = rng.choice(np.array([0.5, 0.25, 0.0, -0.0, np.inf, np.nan, 1.0]), n) if trial % 2 \
            else rng.uniform(size=n)
        scores = scores[order_by_score(scores)]
        obj = rng.integers(0, n_obj, n)
        cap = int(rng.integers(1, 12))
        want = np.concatenate([np.zeros(0, np.int64)] + cap_per_object(obj, scores, n_obj, cap=cap))
        got = cap_sorted(obj, n_obj, cap=cap)
        assert got.dtype == np.int64 and got.tolist() == want.tolist()
    # rows not in score order are what cap_per_object is for: the two then differ
    obj, scores = np.array([0, 0]), np.array([0.1, 0.9])
    assert cap_sorted(obj, 1, cap=1).tolist() == [0] and cap_per_object(obj, scores, 1, cap=1)[0].tolist() == [1]


def test_score_view_caps_each_object_at_ten(plate_scene):
    T = plate_scene.table_to_camera[0]
    pts = H.to_camera(np.array([[-0.2 + 0.025 * i, 0.0, 0.1] for i in range(15)]), T)
    d = np.tile([0.1, 0.2, -1.0], (15, 1))
    scores = np.random.default_rng(1).permutation(15) / 15.0
    v = score_view(H.rows(scores, d, pts), plate_scene, 0)
    assert v.n_survivors == 15 and v.rows.shape == (10, 7)
    np.testing.assert_array_equal(v.rows[:, 0], np.sort(scores)[::-1][:10])


def test_score_view_per_scene_plan_follows_replaced_poses(plate):
    """score_view keeps per-scene data on the SceneGT; replacing its poses afterwards must give
    the scores of a scene built with the new poses (not those of the old plan)."""
    shapes = [plate, plate]
    gt = H.make_scene(shapes, [H.rigid(t=(-0.05, 0.0, 0.0)), H.rigid(t=(0.05, 0.0, 0.0))], H.tilted_camera())
    moved = H.make_scene(shapes, [H.rigid(t=(-0.05, 0.03, 0.0)), H.rigid(t=(0.08, 0.0, 0.0))], H.tilted_camera())
    sucks = [H.surface_suction(moved, o, (x, y, PLATE_TOP), UP) for o in range(2)
             for x in (-0.015, 0.0, 0.015) for y in (-0.01, 0.01)]
    pts, dirs = np.array([p for p, _ in sucks]), np.array([d for _, d in sucks])
    rows = H.rows(np.linspace(0.9, 0.1, len(pts)), dirs, pts)
    before = score_view(rows, gt, 0)  # builds gt's plan from the old poses
    gt.poses = moved.poses.copy()
    after, fresh = score_view(rows, gt, 0), score_view(rows, moved, 0)
    assert not (np.array_equal(before.seal, fresh.seal) and np.array_equal(before.obj_index, fresh.obj_index))
    assert (fresh.seal > 0).any()
    for f in ("rows", "obj_index", "seal", "wrench", "collision", "precision"):
        np.testing.assert_array_equal(getattr(after, f), getattr(fresh, f))


# --------------------------------------------------------------------------- precision (§4.7)
def test_precision_with_fewer_rows_than_k_and_nan_quality():
    scores = np.array([0.9, 0.5, 0.7])
    quality = np.array([1.0, np.nan, 0.5])
    out = precision_at_k(scores, quality)
    assert out.shape == (50, 4) and out.dtype == np.float64
    k = np.arange(1, 51, dtype=np.float64)
    # ranked: q = 1.0, 0.5, NaN
    want02 = np.minimum(np.array([1, 2, 2] + [2] * 47), k) / k
    want06 = np.ones(50) / k
    np.testing.assert_array_equal(out[:, 0], want02)
    np.testing.assert_array_equal(out[:, 1], want02)  # 0.5 ≥ 0.4
    np.testing.assert_array_equal(out[:, 2], want06)
    np.testing.assert_array_equal(out[:, 3], want06)
    assert out[2, 0] == 2 / 3 and out[49, 0] == 2 / 50


def test_precision_threshold_is_inclusive():
    out = precision_at_k(np.array([1.0, 0.5]), np.array([0.8, 0.2]))
    assert out[0].tolist() == [1.0, 1.0, 1.0, 1.0]
    assert out[1].tolist() == [1.0, 0.5, 0.5, 0.5]


def test_empty_view_scores_zero(plate_scene):
    assert np.all(precision_at_k(np.zeros(0), np.zeros(0)) == 0.0)
    v = score_view(np.zeros((0, 7)), plate_scene, 0)
    assert v.precision.shape == (50, 4) and np.all(v.precision == 0.0)
    assert v.rows.shape == (0, 7) and v.n_rows == 0
    p, d = H.surface_suction(plate_scene, 0, (0, 0, PLATE_TOP), UP)
    res = score_scene(plate_scene, {0: np.zeros((0, 7))}).res
    assert res.shape == (1, 50, 4) and np.all(res == 0)
    res = score_scene(plate_scene, lambda v: H.rows([1.0], d[None], p[None])).res
    assert res[0, 0].tolist() == [1.0, 1.0, 1.0, 1.0]


def test_score_view_rejects_too_few_columns(plate_scene):
    with pytest.raises(ValueError):
        score_view(np.zeros((3, 6)), plate_scene, 0)


def test_extra_columns_ignored_and_float32_input_kept(plate_scene):
    p, d = H.surface_suction(plate_scene, 0, (0.005, 0.0, PLATE_TOP), UP)
    r = H.rows([0.7], d[None], p[None]).astype(np.float32)
    v32 = score_view(r, plate_scene, 0)
    v32x = score_view(np.hstack([r, np.full((1, 3), 42.0, np.float32)]), plate_scene, 0)
    np.testing.assert_array_equal(v32.rows, r.astype(np.float64))
    assert v32.seal.tolist() == v32x.seal.tolist() and v32.wrench.tolist() == v32x.wrench.tolist()


# --------------------------------------------------------------------------- pose decoding, frames (§2)
def _is_rotation(R, tol):
    return np.allclose(R @ R.T, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol


def _pose_literal(t, q):
    """PROTOCOL §2.1 steps 2–5 written out once more, independently of evaluator.geometry."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    if n < np.finfo(np.float64).eps:
        M = np.eye(3)
    else:
        s = 2.0 / n
        X, Y, Z = x * s, y * s, z * s
        M = np.array([[1.0 - (y * Y + z * Z), x * Y - w * Z, x * Z + w * Y],
                      [x * Y + w * Z, 1.0 - (x * X + z * Z), y * Z - w * X],
                      [x * Z - w * Y, y * Z + w * X, 1.0 - (x * X + y * Y)]])
    cy = np.sqrt(M[0, 0] * M[0, 0] + M[1, 0] * M[1, 0])
    if cy > 4 * np.finfo(np.float64).eps:
        ax, ay, az = np.arctan2(M[2, 1], M[2, 2]), np.arctan2(-M[2, 0], cy), np.arctan2(M[1, 0], M[0, 0])
    else:
        ax, ay, az = np.arctan2(-M[1, 2], M[1, 1]), np.arctan2(-M[2, 0], cy), 0.0
    ax, ay, az = ((a * 180 / np.pi) / 180.0 * np.pi for a in (ax, ay, az))
    cx, sx, cyy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cyy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cyy]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    T = np.zeros((4, 4), np.float32)
    T[:3, :3] = Rz @ Ry @ Rx
    T[:3, 3] = t
    T[3, 3] = 1
    return T, M


def test_pose_from_annotation_is_float32_valid_rotation_as_specified():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for _ in range(200):
        q = np.round(rng.normal(size=4), 4)  # XML quaternions have 4 decimals, not exactly unit
        t = rng.uniform(-0.3, 0.3, size=3)
        pose = pose_from_annotation(t, q)
        assert pose.dtype == np.float32 and pose.shape == (4, 4)
        R = pose[:3, :3].astype(np.float64)
        assert _is_rotation(R, 1e-6)
        ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy normalises
        np.testing.assert_allclose(R, ref, atol=1e-6)
        np.testing.assert_allclose(quat2mat(q), ref, atol=1e-12)
        np.testing.assert_array_equal(pose[:3, 3], t.astype(np.float32))
        assert pose[3].tolist() == [0, 0, 0, 1]
        np.testing.assert_array_equal(pose, _pose_literal(t, q)[0])


def test_euler_round_trip_changes_float32_bits():
    """Quaternions about z whose matrix entry lands within float64 rounding of a float32
    rounding midpoint: the Euler (degrees) round trip then flips the float32 result for some."""
    differs = []
    for m32 in np.linspace(0.05, 0.95, 150).astype(np.float32):
        mid = float(m32) + float(np.spacing(m32)) / 2  # exactly between two float32 values
        z0 = math.sqrt((1 - mid) / (1 + mid))  # M00 = 1 − 2z²/(1+z²) = mid for q = (1, 0, 0, z)
        z = z0
        for _ in range(5):
            z = float(np.nextafter(z, 0.0))
        for _ in range(10):  # scan ±5 float64 steps around z0
            z = float(np.nextafter(z, 1.0))
            q = np.array([1.0, 0.0, 0.0, z])
            pose = pose_from_annotation(np.zeros(3), q)
            direct = quat2mat(q).astype(np.float32)
            np.testing.assert_array_equal(pose, _pose_literal(np.zeros(3), q)[0])
            if not np.array_equal(pose[:3, :3], direct):
                differs.append(z)
                assert np.max(np.abs(pose[:3, :3].astype(np.float64) - direct)) <= 1e-7
    assert differs, "no quaternion found whose float32 pose depends on the Euler round trip"


def test_pose_from_annotation_gimbal_branch_and_degenerate_quaternion():
    # (1, 0, 1, 0): 90° about y, exactly cy = 0 → the second Euler branch
    R = pose_from_annotation(np.zeros(3), np.array([1.0, 0.0, 1.0, 0.0]))[:3, :3].astype(np.float64)
    np.testing.assert_allclose(R, [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], atol=1e-6)
    assert np.array_equal(quat2mat(np.zeros(4)), np.eye(3))


def test_transform_points_float32_pose_gives_float64():
    T = H.rigid(H.rot_z(0.3), (0.1, 0.2, 0.3)).astype(np.float32)
    pts = np.array([[0.1, 0.2, 0.3], [1e-3, 2e-3, 3e-3]])
    out = transform_points(pts, T)
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, (np.column_stack([pts, np.ones(2)]) @ T.T.astype(np.float64))[:, :3])


def _voxel_brute(points, voxel):
    vmin = points.min(axis=0) - voxel * 0.5
    acc: dict[tuple, list] = {}
    for p in points:
        key = tuple(int(k) for k in np.floor((p - vmin) / voxel))
        s = acc.setdefault(key, [0.0, 0.0, 0.0, 0])
        s[0] += p[0]
        s[1] += p[1]
        s[2] += p[2]
        s[3] += 1
    keys = sorted(acc)
    return np.array([[acc[k][0] / acc[k][3], acc[k][1] / acc[k][3], acc[k][2] / acc[k][3]] for k in keys])


@pytest.mark.parametrize("kind", ["random", "grid", "plate"])
def test_voxel_down_sample_matches_brute_force(kind, plate):
    rng = np.random.default_rng(3)
    if kind == "random":
        pts = rng.uniform(-0.05, 0.05, size=(3000, 3))
    elif kind == "grid":  # points exactly on voxel boundaries
        g = np.arange(0, 0.04, 0.0025)
        pts = np.stack(np.meshgrid(g, g, g[:4], indexing="ij"), -1).reshape(-1, 3)
        pts = pts[rng.permutation(len(pts))]
    else:
        pts = plate.model
    got = voxel_down_sample(pts, 0.005)
    want = _voxel_brute(pts, 0.005)
    assert got.shape == want.shape
    got = got[np.lexsort(got.T[::-1])]
    want = want[np.lexsort(want.T[::-1])]
    np.testing.assert_array_equal(got, want)
    assert voxel_down_sample(np.zeros((0, 3)), 0.005).shape == (0, 3)


def test_table_grid():
    g = table_grid()
    assert g.shape == (50000, 3) and g.dtype == np.float64
    xs, ys, zs = np.unique(g[:, 0]), np.unique(g[:, 1]), np.unique(g[:, 2])
    assert len(xs) == 100 and len(ys) == 100 and len(zs) == 5
    np.testing.assert_allclose(np.diff(xs), 1 / 99, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.diff(ys), 1 / 99, rtol=0, atol=1e-15)
    assert xs[0] == -0.5 and xs[-1] == 0.5
    np.testing.assert_allclose(zs, [-0.05, -0.0375, -0.025, -0.0125, 0.0], atol=1e-15)
    # index = (ix·100 + iy)·5 + iz
    assert g[(3 * 100 + 7) * 5 + 2].tolist() == [xs[3], ys[7], zs[2]]


# --------------------------------------------------------------------------- dataset round trip (§2)
def test_written_dataset_loads_back(tmp_path):
    info = H.write_tiny_dataset(tmp_path, views=3)
    ds = Dataset(tmp_path)
    assert ds.manifest.views_per_scene == 3 and ds.manifest.test_scenes() == [100]
    gt = ds.load_scene(100, "realsense")
    assert gt.obj_ids == [0, 1] and gt.poses.shape == (3, 2, 4, 4) and gt.poses.dtype == np.float32
    for o, oid in enumerate(info["obj_ids"]):
        shape = info["shapes"][oid]
        # the stored cloud keeps the file's order; ``dense`` holds the same points, in voxel order
        # when it comes from the index cache (ObjectGT documents both)
        np.testing.assert_array_equal(gt.objects[o].stored, shape.dense)
        by_row = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731 -- a named one-line key/helper reads better than a def here
        np.testing.assert_array_equal(by_row(np.asarray(gt.objects[o].dense)), by_row(shape.dense))
        np.testing.assert_array_equal(gt.objects[o].model, voxel_down_sample(shape.model, 0.005))
    for v in range(3):
        T_tc = np.linalg.inv(info["cam0_wrt_table"] @ info["camera_poses"][v])
        np.testing.assert_array_equal(gt.table_to_camera[v], T_tc)
        for o, o2t in enumerate(info["object_to_table"]):
            # 4-decimal quaternions: rotation within ~1e-4, translation to float32 precision
            np.testing.assert_allclose(gt.poses[v, o], T_tc @ o2t, atol=3e-4)
    ids, poses = read_annotation_xml(tmp_path / "scenes/scene_0100/realsense/annotations/0001.xml")
    assert ids == [0, 1] and np.array_equal(poses, gt.poses[1])


def test_metric_functions_reject_mismatched_inputs():
    """Like scikit-learn's metrics: inputs of mismatched lengths or shapes are an error, not a guess."""
    from evaluator.aggregate import metrics, paired_difference

    with pytest.raises(ValueError, match="one length"):
        precision_at_k(np.array([0.9, 0.8, 0.7]), np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="1-D"):
        precision_at_k(np.zeros((2, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="top_k"):
        precision_at_k(np.array([1.0]), np.array([1.0]), top_k=0)
    with pytest.raises(ValueError, match=r"\(50, 4\)"):
        metrics(np.zeros((3, 50, 3)))
    with pytest.raises(ValueError, match="shapes differ"):
        paired_difference(np.zeros((2, 3, 50, 4)), np.zeros((2, 4, 50, 4)), n_boot=2)
    assert np.isnan(metrics(np.zeros((0, 50, 4)))["AP"])
