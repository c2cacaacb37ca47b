"""Ring points within an ulp of every one of the 72 rim bin edges (PROTOCOL.md §4.5 steps 2 and 5),
float64 and float32 dense clouds: the numpy path and every variant of the compiled kernel bin them
exactly as a literal, slow reading of the rule does — local coordinates as the FMA chain
``fma(r_z, F[2,c], fma(r_y, F[1,c], r_x·F[0,c]))`` (each step rounded once: rational arithmetic
here), then strict ``e_{j−1} < θ < e_j``.

Construction: one suction per (edge, offset). Its frame comes from a random direction; the one
ring point ``q`` sits at radius 1 cm and angle ``e_i + δ`` (δ a few ulps of the angle, or 0)
in that frame, rounded to the cloud's dtype; the suction point ``p`` (float64, ~1 mm from the
origin, so that ``q − p`` resolves the angle to about an ulp) is then solved for from ``q``. The
literal chain puts these points on either side of, or exactly on, their edge; the plain sum of
products (the rounding PROTOCOL §4.5 step 2 rules out) disagrees with it on some of them — the
test checks both, so it fails if the rounding of ``local`` changes anywhere. The same
construction puts ring points within ulps of the ring radii 0.009 / 0.011 (step 4) and points
within ulps of the inside test's height 0.005 (step 3).
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest

from evaluator import kernels
from evaluator import protocol as P
from evaluator import seal as S
from evaluator.spatial import VoxelIndex

#: the edges as the protocol states them: e_i = 2π·i/72 − π (i = 0…71), e_72 = π
EDGES = [2 * math.pi * i / 72 - math.pi for i in range(72)] + [math.pi]
OFFSETS_ULP = (-3, -2, -1, 0, 1, 2, 3)


def _fma_exact(a: float, b: float, c: float) -> float:
    return float(Fraction(a) * Fraction(b) + Fraction(c))  # int/int division: rounded once


def literal_frame(d) -> list[list[float]]:
    """§4.5 step 2's frame, literally: z = d/‖d‖; y = (z1, −z0, 0)/‖·‖; x = (y × z)/‖y × z‖
    (norms as sqrt of the sums of squares in order). Columns x, y, z: F[a][c]."""
    d = [float(v) for v in d]
    n = math.sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
    z = [v / n for v in d]
    y = [z[1], -z[0], 0.0]
    n = math.sqrt(y[0] * y[0] + y[1] * y[1])
    y = [v / n for v in y]
    x = [y[1] * z[2] - y[2] * z[1], y[2] * z[0] - y[0] * z[2], y[0] * z[1] - y[1] * z[0]]
    n = math.sqrt((x[0] * x[0] + x[1] * x[1]) + x[2] * x[2])
    x = [v / n for v in x]
    return [[x[a], y[a], z[a]] for a in range(3)]


def literal_heights(p, d, cloud, *, fused: bool = True) -> np.ndarray:
    """§4.5 steps 2–5 for one suction, one point at a time: (72,) highest ring z − 10 per bin,
    ``-inf`` for an empty bin. ``fused=False``: the plain sum of products instead (to show the
    test has teeth)."""
    return literal_profile(p, d, cloud, fused=fused)[0]


def literal_profile(p, d, cloud, *, fused: bool = True) -> tuple[np.ndarray, bool]:
    """:func:`literal_heights` and step 3's failure (a point with ``l_z > 0.005`` and ``r < 0.01``)."""
    F = literal_frame(d)
    h = [-math.inf] * 72
    failed = False
    for q in np.asarray(cloud, dtype=np.float64).tolist():
        r = [q[0] - float(p[0]), q[1] - float(p[1]), q[2] - float(p[2])]
        if fused:
            loc = [_fma_exact(r[2], F[2][c], _fma_exact(r[1], F[1][c], r[0] * F[0][c])) for c in range(3)]
        else:
            loc = [(r[0] * F[0][c] + r[1] * F[1][c]) + r[2] * F[2][c] for c in range(3)]
        rad = math.sqrt(loc[0] * loc[0] + loc[1] * loc[1])
        failed = failed or (loc[2] > 0.005 and rad < 0.01)
        if not (0.009 < rad < 0.011):
            continue
        theta = math.atan2(loc[1], loc[0])
        for j in range(1, 73):
            if EDGES[j - 1] < theta < EDGES[j]:
                h[j - 1] = max(h[j - 1], loc[2] - 10)
    return np.array(h), failed


def edge_suctions(dtype) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(edge i, p, unit d, cloud (1,3) in ``dtype``) for every edge and offset."""
    rng = np.random.default_rng(72 if dtype == np.float64 else 32)
    out = []
    for i in range(73):
        for k in OFFSETS_ULP:
            theta = EDGES[i]
            for _ in range(abs(k)):
                theta = math.nextafter(theta, math.inf if k > 0 else -math.inf)
            if not (-math.pi <= theta <= math.pi):
                continue
            d = rng.normal(size=3)
            d[2] = -abs(d[2]) - 0.3  # generic, away from the camera axis
            d /= np.linalg.norm(d)
            F = np.array(literal_frame(d))
            lz = float(rng.uniform(-0.003, 0.003))
            l_t = np.array([0.01 * math.cos(theta), 0.01 * math.sin(theta), lz])
            p0 = rng.uniform(-1e-3, 1e-3, size=3)
            q = (p0 + F @ l_t).astype(dtype)  # test data only: the rounding of q is irrelevant
            p = q.astype(np.float64) - F @ l_t  # p solved for, so that q sits at the target angle
            out.append((i, p, d, q.reshape(1, 3)))
    return out


def _compiled_heights(p, d, cloud, float32: bool) -> np.ndarray:
    index = VoxelIndex(np.asarray(cloud, dtype=np.float64))
    m = 1e-6
    T = np.eye(4)  # object frame = camera frame: the float32 transform by the identity is exact
    h, failed = S.rim_heights_object(index, T, p[None], S.seal_frames(d[None]), p[None], d[None], kernels.active(),
                                     rho=P.SEAL_RING_OUTER + m, ring_min=P.SEAL_RING_INNER - m,
                                     above=P.SEAL_INSIDE_HEIGHT - m, margin=m, float32=float32)
    assert not failed[0]
    return h[0]


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_ring_points_at_every_bin_edge_are_binned_by_the_rule(dtype, monkeypatch):
    cases = edge_suctions(dtype)
    # the frames of all paths are the literal one, bit for bit (the rest is about local and bins)
    for _, _, d, _ in cases[:50]:
        np.testing.assert_array_equal(S.seal_frames(d[None])[0], np.array(literal_frame(d)))
    want = [literal_heights(p, d, c) for _, p, d, c in cases]
    plain = [literal_heights(p, d, c, fused=False) for _, p, d, c in cases]
    # coverage: at every edge the points fall on both sides of it or on it
    for i in range(73):
        outcomes = {tuple(np.flatnonzero(np.isfinite(w)).tolist()) for (e, *_), w in zip(cases, want) if e == i}
        assert len(outcomes) >= 2, (i, outcomes)
    # teeth: the plain sum of products bins (or heights) some of them differently
    assert sum(not np.array_equal(a, b) for a, b in zip(want, plain)) > 0
    # numpy path, all suctions at once
    P_ = np.array([p for _, p, _, _ in cases])
    D = np.array([d for _, _, d, _ in cases])
    cloud = np.concatenate([c.astype(np.float64) for *_, c in cases])
    owner = np.arange(len(cases))
    heights, failed, ok = S.rim_heights(P_, D, cloud, owner)
    assert ok.all() and not failed.any()
    np.testing.assert_array_equal(heights, np.array(want))
    # compiled kernel, each ISA variant (the baseline one calls libm's fma)
    if kernels.active() is None:
        return
    for isa in ("default", "fma", "avx2"):
        monkeypatch.setenv("SUCTIONBOARD_KERNEL_ISA", isa)
        got = np.array([_compiled_heights(p, d, c, dtype == np.float32) for _, p, d, c in cases])
        np.testing.assert_array_equal(got, np.array(want), err_msg=isa)


def radius_suctions(dtype) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(which, p, unit d, cloud (1,3)) with the ring point's radius within a few ulps of 0.009
    or 0.011 (step 4), or a point at radius 0.0095 whose height is within a few ulps of 0.005
    (step 3's inside test)."""
    rng = np.random.default_rng(9 if dtype == np.float64 else 10)
    out = []
    for which, rad0, lz0 in (("inner", 0.009, None), ("outer", 0.011, None), ("inside", 0.0095, 0.005)):
        for k in range(-4, 5):
            for _ in range(6):
                rad = rad0 if lz0 is not None else rad0 + k * math.ulp(rad0)
                lz = float(rng.uniform(-0.003, 0.003)) if lz0 is None else lz0 + k * math.ulp(lz0)
                theta = float(rng.uniform(-math.pi, math.pi))
                d = rng.normal(size=3)
                d[2] = -abs(d[2]) - 0.3
                d /= np.linalg.norm(d)
                F = np.array(literal_frame(d))
                l_t = np.array([rad * math.cos(theta), rad * math.sin(theta), lz])
                q = (rng.uniform(-1e-3, 1e-3, size=3) + F @ l_t).astype(dtype)
                out.append((which, q.astype(np.float64) - F @ l_t, d, q.reshape(1, 3)))
    return out


@pytest.mark.parametrize("dtype", [np.float64, np.float32], ids=["float64", "float32"])
def test_ring_radii_and_inside_height_edges_follow_the_rule(dtype, monkeypatch):
    """Steps 3–4's strict radius and height tests on points within ulps of 0.009, 0.011 and of
    l_z = 0.005: both paths give the literal rule's profile and failure flag."""
    cases = radius_suctions(dtype)
    want = [literal_profile(p, d, c) for _, p, d, c in cases]
    for which in ("inner", "outer", "inside"):  # both outcomes occur at each edge
        got = {(bool(np.isfinite(h).any()), f) for (w, *_), (h, f) in zip(cases, want) if w == which}
        assert len(got) >= 2, (which, got)
    P_ = np.array([p for _, p, _, _ in cases])
    D = np.array([d for _, _, d, _ in cases])
    cloud = np.concatenate([c.astype(np.float64) for *_, c in cases])
    heights, failed, ok = S.rim_heights(P_, D, cloud, np.arange(len(cases)))
    np.testing.assert_array_equal(heights, np.array([h for h, _ in want]))
    np.testing.assert_array_equal(failed, np.array([f for _, f in want]))
    if kernels.active() is None:
        return
    for isa in ("default", "fma", "avx2"):
        monkeypatch.setenv("SUCTIONBOARD_KERNEL_ISA", isa)
        for (_, p, d, c), (h, f) in zip(cases, want):
            index = VoxelIndex(np.asarray(c, dtype=np.float64))
            m = 1e-6
            hh, ff = S.rim_heights_object(index, np.eye(4), p[None], S.seal_frames(d[None]), p[None], d[None],
                                          kernels.active(), rho=P.SEAL_RING_OUTER + m, ring_min=P.SEAL_RING_INNER - m,
                                          above=P.SEAL_INSIDE_HEIGHT - m, margin=m, float32=dtype == np.float32)
            assert bool(ff[0]) == f, isa
            if not f:
                np.testing.assert_array_equal(hh[0], h, err_msg=isa)
