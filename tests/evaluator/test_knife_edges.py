"""Knife edges (PROTOCOL.md §7): suctions whose official quality lies within 1e-15 … 1e-9 of a
threshold, found the way an auditor would — a bisection along one parameter of the suction until
the official quality sits on the chosen side of ``t ± δ`` — must be decided exactly as the literal
official-order computation (:mod:`evaluator.reference`) decides them; float64- and float32-stored
inputs alike.

The scene: one bar 16 × 3 × 1.5 cm lying on the table (dense top face, jittered in-plane, sides
sparse), seen by the tilted test camera. Two search families, each over a scalar ``λ``:

- ``lever`` — the suction slides along the bar's top, approaching along the face normal: the seal
  stays ≈ 1 and the wrench falls from ≈ 1 to 0 as the lever to the mass centre grows, so every
  threshold is crossed (this is the centre / gravity knife edge);
- ``tilt`` — near the middle of the top, the direction tilts away from the normal: the rim heights
  follow a tilted plane and the seal's fit falls smoothly (the least-squares knife edge).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from evaluator import exact
from evaluator import protocol as P
from evaluator import reference as R
from evaluator import seal as S
from evaluator.scene import score_view
from tests.evaluator import helpers as H

BAR = (0.16, 0.03, 0.015)
#: target offsets from each threshold (the official quality ends within [δ/2, 2δ] of t ± δ·sign,
#: or, for δ = 0, on either side of t by the smallest step the bisection can make)
DELTAS = (0.0, 1e-15, 1e-12, 1e-9)


@functools.cache
def bar_scene(float32: bool):
    shape = H.box_shape(BAR, top_density=3.0, side_density=0.3, model_density=0.5, seed=21)
    o2t = [H.rigid(H.rot_z(0.35), (0.0, 0.0, 0.0))]
    gt = H.make_scene([shape], o2t, [H.tilted_camera()], obj_ids=[5], float32=float32)
    return gt, o2t[0]


def _suction(gt, o2t, family: str, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame (point, direction) of the family's suction at parameter ``lam``."""
    if family == "lever":  # slide along the bar (object x), normal approach
        point, normal = np.array([lam, 0.004, BAR[2]]), np.array([0.0, 0.0, 1.0])
    else:  # tilt about the object y axis by lam radians, near the middle
        point = np.array([0.006, -0.002, BAR[2]])
        normal = np.array([np.sin(lam), 0.0, np.cos(lam)])
    return H.surface_suction(gt, 0, point, normal)


class Official:
    """The literal official quality of one suction of :func:`bar_scene` (reference internals:
    whole transformed cloud in its stored dtype, the numpy 1.23 column mean, lstsq seal), with
    the camera-frame cloud and centre computed once."""

    def __init__(self, gt):
        self.gt = gt
        self.dense = R._to_camera_stored(gt.objects[0].stored, gt.poses[0, 0])
        self.center = R._column_mean_numpy123(self.dense)
        self.gravity = R._gravity(gt.table_to_camera[0])
        self.d64 = self.dense.astype(np.float64)

    def quality(self, p: np.ndarray, d: np.ndarray) -> float:
        u = d / np.linalg.norm(d)
        rel = self.d64 - p
        along = rel @ u
        near = np.einsum("ij,ij->i", rel, rel) - along * along < 0.012 ** 2  # superset of what the seal reads
        seal = R._seal_literal(p, d, self.dense[near])
        return seal * R._wrench_literal(p, d, self.center, self.gravity)


def _bisect(f, lo: float, hi: float, target: float) -> tuple[float, float]:
    """Adjacent-as-possible (λ_lo, λ_hi) with f(λ_lo) ≥ target > f(λ_hi) (f decreasing across)."""
    assert f(lo) >= target > f(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if f(mid) >= target:
            lo = mid
        else:
            hi = mid
    return lo, hi


FAMILIES = {"lever": ((0.0, 0.07), P.THRESHOLDS), "tilt": ((0.0, 0.44), (0.4, 0.6, 0.8))}


@functools.cache
def knife_edge_cases(float32: bool) -> list[tuple[str, float, float, float, float]]:
    """(family, λ, threshold, δ, official q) of every constructed suction."""
    gt, o2t = bar_scene(float32)
    off = Official(gt)
    cases = []
    for family, ((lo, hi), thresholds) in FAMILIES.items():
        q = functools.lru_cache(maxsize=None)(lambda lam: off.quality(*_suction(gt, o2t, family, lam)))
        for t in thresholds:
            for delta in DELTAS:
                for sign in ((1,) if delta == 0 else (1, -1)):
                    a, b = _bisect(q, lo, hi, t + sign * delta)
                    for lam in (a, b):
                        cases.append((family, lam, t, sign * delta, q(lam)))
    return cases


def _fast(gt, o2t, family: str, lam: float):
    p, d = _suction(gt, o2t, family, lam)
    row = np.concatenate([[0.5], d, p])[None, :]
    return score_view(row, gt, 0)


@pytest.mark.parametrize("float32", [False, True], ids=["float64", "float32"])
def test_constructed_cases_are_knife_edges(float32):
    """The bisection really lands within 1e-15 … 1e-9 of every threshold (so the decision test
    below is about knife edges, not about ordinary suctions)."""
    cases = knife_edge_cases(float32)
    for t in P.THRESHOLDS:
        gaps = [abs(q - t) for fam, _, tt, _, q in cases if tt == t]
        assert min(gaps) <= 1e-15, (t, min(gaps))
        assert any(5e-16 <= g <= 2e-15 for g in gaps), t
        assert any(1e-10 <= g <= 2e-9 for g in gaps), t
        assert max(gaps) <= 3e-9, t
    above = sum(q >= t for _, _, t, _, q in cases)
    assert 0 < above < len(cases)


@pytest.mark.parametrize("float32", [False, True], ids=["float64", "float32"])
def test_knife_edges_decided_as_official(float32):
    """Our decision (q ≥ t, and precision@1) equals the literal official computation's for every
    constructed suction and every threshold; the re-check fired for the closest ones."""
    gt, o2t = bar_scene(float32)
    wrong, fired, closest = [], 0, 0
    for family, lam, t, delta, q_off in knife_edge_cases(float32):
        d = _fast(gt, o2t, family, lam)
        assert not d.collision[0]
        q = float(d.quality[0])
        fired += d.rechecked
        if abs(q_off - t) <= 1e-13:
            closest += 1
        for ti, tt in enumerate(P.THRESHOLDS):
            if (q >= tt) != (q_off >= tt) or d.precision[0, ti] != float(q_off >= tt):
                wrong.append((family, lam, tt, q, q_off))
    assert not wrong, wrong[:5]
    assert fired >= closest > 0


#: the offset bar's object-frame origin lies this far from its points (m): every coordinate the
#: centre is computed from is then ~30 m, so the fast centre (the transform of the object-frame
#: mean) and the official one (the mean of the transformed cloud) differ by ~1e-14 m, far more than
#: the ulp of a camera-frame suction point (~1e-16 m at 0.5 m)
OFFSET = np.array([30.0, -20.0, 10.0])


@functools.cache
def offset_bar_scene():
    """:func:`bar_scene` (float64) with the object frame's origin moved by :data:`OFFSET`: the
    same bar at the same place on the table, only its coordinates are large."""
    shape = H.box_shape(BAR, top_density=3.0, side_density=0.3, model_density=0.5, seed=21)
    moved = H.Shape(shape.model + OFFSET, shape.dense + OFFSET, shape.normals)
    Rz = H.rot_z(0.35)
    o2t = H.rigid(Rz, -(Rz @ OFFSET))
    return H.make_scene([moved], [o2t], [H.tilted_camera()], obj_ids=[5]), o2t


def _fast_quality_unchecked(row: np.ndarray, gt) -> float:
    with exact.recheck_disabled():
        d = score_view(row, gt, 0)
    assert d.rechecked == 0
    return float(d.quality[0])


def test_without_the_recheck_some_knife_edges_flip():
    """The construction has teeth: without the re-check, the fast arithmetic alone (here: the centre
    as the transform of the object-frame mean) decides knife edges differently from the official
    computation (the mean of the transformed cloud), and the re-check restores the official
    decision.

    Constructed, not found by chance: on the offset bar (:func:`offset_bar_scene`) the two centres
    differ by ~1e-14 m, which moves the wrench by ~1e-13, while one step of the lever parameter
    (the camera-frame point's ulp) moves the quality by ~1e-15. Bisecting the FAST quality to its own crossing
    ``q_fast(a) ≥ t > q_fast(b)`` (``a``, ``b`` adjacent) therefore leaves the official quality at
    ``a`` or at ``b`` on the other side of ``t`` — at every threshold, on any machine: the
    assertions check both the premise (gap ≫ step) and the flip. (For float32 clouds the fast
    centre already is the official one, PROTOCOL §4.6; their remaining fast/official difference,
    the closed-form fit, is checked by test_rounding_bounds_hold and decided by the re-check in
    test_knife_edges_decided_as_official.)"""
    gt, o2t = offset_bar_scene()
    off = Official(gt)

    # the lever family in the camera frame: slide from the bar's middle along its axis
    p0, d0 = H.surface_suction(gt, 0, np.array([0.0, 0.004, BAR[2]]) + OFFSET, np.array([0.0, 0.0, 1.0]))
    axis = gt.poses[0, 0, :3, :3].astype(np.float64) @ np.array([1.0, 0.0, 0.0])

    def row(lam: float) -> np.ndarray:
        return np.concatenate([[0.5], d0, p0 + lam * axis])[None, :]

    fast = functools.lru_cache(maxsize=None)(lambda lam: _fast_quality_unchecked(row(lam), gt))
    official = functools.lru_cache(maxsize=None)(lambda lam: off.quality(row(lam)[0, 4:7], row(lam)[0, 1:4]))
    (lo, hi), _ = FAMILIES["lever"]
    for t in P.THRESHOLDS:
        a, b = _bisect(fast, lo, hi, t)
        step, gap = abs(fast(a) - fast(b)), min(abs(official(a) - fast(a)), abs(official(b) - fast(b)))
        assert gap > 4 * step, (t, gap, step)  # the premise
        flipped = [lam for lam in (a, b) if (official(lam) >= t) != (fast(lam) >= t)]
        assert flipped, (t, official(a), official(b), fast(a), fast(b))
        for lam in flipped:  # and the re-check decides it as the official computation does
            detail = score_view(row(lam), gt, 0)
            assert detail.rechecked == 1 and (float(detail.quality[0]) >= t) == (official(lam) >= t)


@pytest.mark.parametrize("float32", [False, True], ids=["float64", "float32"])
def test_rounding_bounds_hold(float32):
    """The stated bounds behind the margin (before its safety factor) cover the measured
    differences on every constructed suction: the fast seal (rim profile over the whole cloud,
    closed form) against the official-order seal within :func:`evaluator.exact.seal_rounding`; the
    official-order seal of :mod:`evaluator.exact` equal, bit for bit, to the literal reference's;
    and the re-check does not fire beyond its margin (the 1e-9 cases are decided by the fast path)."""
    gt, o2t = bar_scene(float32)
    off = Official(gt)
    cloud = off.dense.astype(np.float64)
    owner = np.zeros(cloud.shape[0], np.int64)
    far_fired = 0
    for family, lam, t, delta, q_off in knife_edge_cases(float32):
        p, d = _suction(gt, o2t, family, lam)
        heights, failed, ok = S.rim_heights(p[None], d[None], cloud, owner)
        fast = S.seal_from_heights(heights, failed, ok)
        official = exact.official_seal_at(p, d, off.dense)
        assert official == R._seal_literal(p, d, off.dense)
        assert abs(fast[0] - official) <= exact.seal_rounding(heights, fast)[0], (family, lam)
        if abs(q_off - t) > 1e-10:
            far_fired += _fast(gt, o2t, family, lam).rechecked
    assert far_fired == 0


def test_margin_scale():
    """The margin for an ordinary suction (seal ≈ wrench ≈ 1, centre 5 cm away, object within
    1 m, rim within 5 mm of flat) is ~1e-11: orders above the measured differences (≤ 1e-12),
    orders below anything an honest submission resolves, so the re-check stays rare."""
    err = exact.center_rounding(1.0, 150_000)
    heights = np.linspace(-10.005, -9.995, 72)[None, :]
    seal_err = exact.seal_rounding(heights, np.array([1.0]))
    m = exact.quality_margin(np.array([1.0]), np.array([1.0]), np.array([0.05]), np.array([err]), seal_err)[0]
    assert 1e-12 < m < 1e-10
    assert exact.quality_margin(np.array([1.0]), np.array([1.0]), np.array([0.05]), np.array([0.0]), 0.0)[0] < 1e-12
