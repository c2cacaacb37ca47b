"""Crafted edges of the strict comparisons a decision depends on, outside the seal's bins
(tests/evaluator/test_seal_edges.py has those): each input sits where the rounding the protocol
states and a fused (or otherwise re-ordered) one decide differently, and both paths (compiled
kernels and numpy) must decide as the protocol's rounding does. Each test also checks that the
other rounding decides differently there, so it fails if the rounding is changed.

- NMS distance (PROTOCOL §4.1): ``t = sqrt(((0 + dx²) + dy²) + dz²) < 0.02``, sequential, no FMA;
- NMS direction test (§4.1): ``−1 ≤ ((0 + a_x·b_x) + a_y·b_y) + a_z·b_z ≤ 1``, no FMA;
- cup collision (§4.4): ``local = (q − p) @ R`` (R the float32 frame widened to float64; §4.4
  names no FMA, so the products summed in order, as the kernel and evaluator.collision do), then
  ``‖local[1:3]‖ < 0.01``.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from evaluator import kernels
from evaluator import protocol as P
from evaluator.collision import collision_batch, cup_frames
from evaluator.fma import fma
from evaluator.nms import nms

PATHS = ["compiled", "numpy"] if kernels.active() is not None else ["numpy"]


def _path(path: str):
    return kernels.disabled() if path == "numpy" else contextlib.nullcontext()


def _nms_distance_edges(n: int = 12) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """(p_i, p_j, removed by the rule) pairs whose plain distance and FMA-chain distance lie on
    opposite sides of 0.02."""
    rng = np.random.default_rng(41)
    out = []
    while len(out) < n:
        pi = rng.uniform(-0.3, 0.3, size=(20000, 3)) + np.array([0.0, 0.0, 0.6])
        v = rng.normal(size=(20000, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        pj = pi + P.NMS_DIST * v
        pj = pj + rng.integers(-3, 4, size=pj.shape) * np.spacing(pj)
        d = pi - pj
        plain = np.sqrt(((0.0 + d[:, 0] * d[:, 0]) + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])
        fused = np.sqrt(fma(d[:, 2], d[:, 2], fma(d[:, 1], d[:, 1], d[:, 0] * d[:, 0])))
        for k in np.flatnonzero((plain < P.NMS_DIST) != (fused < P.NMS_DIST))[: n - len(out)]:
            out.append((pi[k], pj[k], bool(plain[k] < P.NMS_DIST)))
    return out


def _nms_dot_edges(n: int = 12) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """(d_i, d_j, removed by the rule) for the same point: raw near-unit directions whose plain
    dot product and FMA-chain dot product lie on opposite sides of 1."""
    rng = np.random.default_rng(42)
    out = []
    while len(out) < n:
        a = rng.normal(size=(50000, 3))
        a = a / np.linalg.norm(a, axis=1, keepdims=True)  # float64 unit: |a|² within ulps of 1
        b = a + rng.integers(-2, 3, size=a.shape) * np.spacing(a)
        plain = ((0.0 + a[:, 0] * b[:, 0]) + a[:, 1] * b[:, 1]) + a[:, 2] * b[:, 2]
        fused = fma(a[:, 2], b[:, 2], fma(a[:, 1], b[:, 1], a[:, 0] * b[:, 0]))
        for k in np.flatnonzero((plain <= 1.0) != (fused <= 1.0))[: n - len(out)]:
            out.append((a[k], b[k], bool(-1.0 <= plain[k] <= 1.0)))
    return out


def _rows(pi, pj, di, dj) -> np.ndarray:
    return np.array([[0.9, *di, *pi], [0.8, *dj, *pj]])


@pytest.mark.parametrize("path", PATHS)
def test_nms_distance_edge_is_the_sequential_sum(path):
    cases = _nms_distance_edges()
    assert {removed for *_, removed in cases} == {True, False}  # both sides of the edge
    d = np.array([0.0, 0.6, -0.8])
    with _path(path):
        for pi, pj, removed in cases:
            survivors = nms(_rows(pi, pj, d, d)).tolist()
            assert survivors == ([0] if removed else [0, 1]), (pi.tolist(), pj.tolist(), removed)


@pytest.mark.parametrize("path", PATHS)
def test_nms_direction_edge_is_the_sequential_sum(path):
    cases = _nms_dot_edges()
    assert {removed for *_, removed in cases} == {True, False}
    p = np.array([0.01, -0.02, 0.6])
    with _path(path):
        for di, dj, removed in cases:
            survivors = nms(_rows(p, p, di, dj)).tolist()
            assert survivors == ([0] if removed else [0, 1]), (di.tolist(), dj.tolist(), removed)


def _collision_edges(n: int = 16) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]]:
    """(p, d, q, collides by the rule): one obstacle point ``q`` at depth 5 cm and radius within a
    few ulps of the cup radius, where the plain sum of products and the FMA chain disagree."""
    rng = np.random.default_rng(43)
    out = []
    while len(out) < n:
        d = rng.normal(size=3)
        d[2] = -abs(d[2]) - 0.5
        d /= np.linalg.norm(d)
        R = cup_frames(d[None])[0].astype(np.float64)
        p = np.array([0.02, -0.01, 0.55]) + rng.uniform(-0.01, 0.01, 3)
        ang = rng.uniform(0, 2 * np.pi, 4000)
        local = np.stack([np.full(4000, 0.05), P.CUP_RADIUS * np.cos(ang), P.CUP_RADIUS * np.sin(ang)], axis=1)
        q = p + local @ np.linalg.inv(R)  # test data only: R (float32) is not exactly orthonormal
        q = q + rng.integers(-3, 4, size=q.shape) * np.spacing(q)
        r = q - p
        plain = [(r[:, 0] * R[0, c] + r[:, 1] * R[1, c]) + r[:, 2] * R[2, c] for c in range(3)]
        fused = [fma(r[:, 2], R[2, c], fma(r[:, 1], R[1, c], r[:, 0] * R[0, c])) for c in range(3)]
        hit_plain = np.sqrt(plain[1] * plain[1] + plain[2] * plain[2]) < P.CUP_RADIUS
        hit_fused = np.sqrt(fused[1] * fused[1] + fused[2] * fused[2]) < P.CUP_RADIUS
        for k in np.flatnonzero(hit_plain != hit_fused)[:2]:
            out.append((p, d, q[k], bool(hit_plain[k])))
    return out


def test_collision_radius_edge_is_the_sequential_sum():
    """numpy path (evaluator.collision.collision_batch, which the scene pipeline calls)."""
    cases = _collision_edges()
    assert {hit for *_, hit in cases} == {True, False}
    for p, d, q, hit in cases:
        got = collision_batch(p[None], d[None], q[None], np.zeros(1, np.int64))
        assert bool(got[0]) == hit, (p.tolist(), d.tolist(), q.tolist(), hit)


@pytest.mark.skipif(kernels.active() is None, reason="compiled kernels not built or disabled")
def test_compiled_collision_radius_edge_is_the_sequential_sum():
    """The compiled cup test (evaluator._kernels.cup_collisions) on the same crafted points: one
    obstacle group of one point, no table (an empty grid)."""
    from evaluator.association import cluster_spheres
    from evaluator.collision import collisions_compiled

    cases = _collision_edges()
    k = kernels.active()
    order, offsets, groups = (np.array(a, dtype=np.int64) for a in ([0], [0, 1], [0, 1]))
    for p, d, q, hit in cases:
        scene = np.ascontiguousarray(q[None])
        spheres = cluster_spheres(k, scene, order, offsets, groups)
        far = np.eye(4)
        far[:3, 3] = [100.0, 100.0, 100.0]  # the table far away: no table point in any crop
        axis = np.zeros(1)
        got = collisions_compiled(k, p[None], d[None], (q - 0.05)[None], (q + 0.05)[None], scene,
                                  (order, offsets, groups), spheres, (axis, axis, axis), (0.0, 0.0, 1.0, -1.0, -1.0),
                                  far, np.linalg.inv(far))
        assert bool(got[0]) == hit, (p.tolist(), d.tolist(), q.tolist(), hit)
