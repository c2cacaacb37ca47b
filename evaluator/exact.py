"""The official arithmetic, operation by operation, where the fast pipeline's shortcuts could
round differently (PROTOCOL.md §2.2, §4.5, §4.6, §7).

- :func:`transform_f32` — a float32 cloud times a float32 pose, each coordinate the fused
  multiply-add chain of the reference machine's matrix product, bit for bit on any CPU.
- :func:`official_center` — the wrench centre: the column-wise mean of the cloud *after* it is
  transformed to the camera frame, in its stored dtype, summed as numpy 1.23 sums (pairwise within
  blocks of :data:`REDUCE_BLOCK` elements, the blocks accumulated in order).
- :func:`official_gravity` — the gravity "point" quirk in the pose files' dtype.
- :func:`official_seal_at` / :func:`official_wrench` — the seal (local coordinates as the FMA
  chain of §4.5 step 2, ``lstsq`` fit) and the wrench of one suction in the official order.
- :func:`seal_rounding`, :func:`center_rounding`, :func:`quality_margin` — stated bounds on how far
  the fast pipeline's values can be from the official ones; :func:`evaluator.scene.score_view`
  re-checks the suctions whose quality lies within the margin of a threshold with the functions
  above, and counts them (docs/EXACTNESS.md).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator

import numpy as np

from . import protocol as P
from .fma import fma

_EPS = float(np.finfo(np.float64).eps)
#: numpy 1.23 (the official run) reduces a column in buffered blocks of this many elements:
#: pairwise summation within a block, then the block sums added in order
REDUCE_BLOCK = 8192


# --------------------------------------------------------------------------- float32 transform
def _round_to_odd_f32(s: np.ndarray, err: np.ndarray) -> np.ndarray:
    """float32 of ``s + err`` rounded once (``s`` float64, ``err`` the exact remainder of a sum):
    round ``s`` to odd in float64 (53 ≥ 24 + 2 bits), then to nearest float32."""
    bits = s.view(np.int64)
    inexact_even = (err != 0) & ((bits & 1) == 0)
    if inexact_even.any():
        toward = np.where(err > 0, np.inf, -np.inf)
        s = np.where(inexact_even, np.nextafter(s, toward), s)
    return s.astype(np.float32)


def fma_f32(a: np.ndarray | float, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``fmaf(a, b, c)``: ``a·b + c`` rounded once to float32 (all float32-valued)."""
    p = np.float64(a) * np.asarray(b, dtype=np.float64)  # exact: 24 × 24 bits fit in 53
    c64 = np.asarray(c, dtype=np.float64)
    s = p + c64
    bb = s - p  # TwoSum: s + err == p + c exactly
    err = (p - (s - bb)) + (c64 - bb)
    return _round_to_odd_f32(s, err)


def transform_f32(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``[P, 1] @ T.T`` (first three columns) for float32 points and a float32 pose, as the
    reference machine's float32 product rounds it (PROTOCOL §2.2): coordinate ``i`` is
    ``t_i0·x → fma(t_i1, y) → fma(t_i2, z) → + t_i3``, each step rounded to float32.
    ``points`` (N,3) float32-valued (any float dtype), ``T`` (4,4). Returns (N,3) float32."""
    Pt = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    T32 = np.asarray(T, dtype=np.float32)
    out = np.empty(Pt.shape, dtype=np.float32)
    for i in range(3):
        acc = Pt[:, 0] * T32[i, 0]  # float32 product, rounded once
        acc = fma_f32(T32[i, 1], Pt[:, 1], acc)
        acc = fma_f32(T32[i, 2], Pt[:, 2], acc)
        out[:, i] = acc + T32[i, 3]  # float32 sum, rounded once
    return out


# --------------------------------------------------------------------------- centre, gravity
def official_column_sum(col: np.ndarray) -> np.generic:
    """Sum of a 1-D array in its dtype as numpy 1.23's ``add.reduce`` of a column does it."""
    col = np.ascontiguousarray(col)
    if col.shape[0] <= REDUCE_BLOCK:
        return np.add.reduce(col)
    total = np.add.reduce(col[:REDUCE_BLOCK])
    for start in range(REDUCE_BLOCK, col.shape[0], REDUCE_BLOCK):
        total = (total + np.add.reduce(col[start : start + REDUCE_BLOCK])).astype(col.dtype)
    return total


def transform_f64(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``[P, 1] @ T.T`` (first three columns) in float64 as the reference machine's matrix product
    rounds it (the compiled kernels' ``to_camera``): coordinate ``i`` is ``fma(z, t_i2, fma(y, t_i1,
    x·t_i0)) + t_i3``, computed explicitly (:func:`evaluator.fma.fma`), never by the host's BLAS.
    (M,3) float64, column-contiguous."""
    Pt = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T64 = np.asarray(T, dtype=np.float64)
    out = np.empty((3, Pt.shape[0]))
    for i in range(3):
        out[i] = fma(Pt[:, 2], T64[i, 2], fma(Pt[:, 1], T64[i, 1], Pt[:, 0] * T64[i, 0])) + T64[i, 3]
    return out.T


def official_cloud(stored: np.ndarray, T: np.ndarray) -> np.ndarray:
    """A stored cloud (M,3) (object frame, stored dtype and order) in the camera frame as the
    official ``transform_points`` computes it on the reference machine (``T @ [P, 1]ᵀ``): float32
    cloud and pose → the float32 FMA chain (:func:`transform_f32`), else the float64 one
    (:func:`transform_f64`); explicit products, whatever the host's BLAS. (M,3), column-contiguous."""
    if stored.dtype == np.float32 and np.asarray(T).dtype == np.float32:
        return np.asfortranarray(transform_f32(stored, T))
    return transform_f64(stored, T)


def center_of(cloud: np.ndarray) -> np.ndarray:
    """The official ``cloud.mean(axis=0)`` of a camera-frame cloud from :func:`official_cloud`:
    per column, in the cloud's dtype, :func:`official_column_sum` divided by M. (3,)."""
    if cloud.shape[0] == 0:
        return np.full(3, np.nan)
    m = cloud.dtype.type(cloud.shape[0])
    return np.array([official_column_sum(cloud[:, i]) / m for i in range(3)], dtype=cloud.dtype)


def official_center(stored: np.ndarray, T: np.ndarray) -> np.ndarray:
    """The wrench centre (PROTOCOL §4.6): the stored cloud (M,3) (object frame, stored dtype and
    order) transformed by ``T`` (4,4), then the mean of each coordinate column, in the cloud's
    dtype. Returns (3,) float32 or float64 (camera frame, metres). A float32 cloud with a float32
    pose goes through the compiled kernel when it is built (same bits, without the whole
    transformed cloud in memory)."""
    from . import kernels

    kernel = kernels.active()
    if kernel is not None and stored.dtype == np.float32 and np.asarray(T).dtype == np.float32 and stored.shape[0]:
        out = np.empty(3)
        kernel.center_f32(np.ascontiguousarray(stored), np.ascontiguousarray(T, dtype=np.float64), REDUCE_BLOCK, out)
        return out.astype(np.float32)
    return center_of(official_cloud(stored, T))




def official_gravity(table_to_camera: np.ndarray) -> np.ndarray:
    """Gravity in the camera frame (N), the official way (PROTOCOL §4.6): the float32 table-frame
    point (0, 0, −1) through ``table_to_camera`` (4,4) — float32 throughout when the pose files are
    float32, float64 otherwise — normalised, times 9.8. Returns (3,) in that dtype."""
    T = np.asarray(table_to_camera)
    dt = np.result_type(T.dtype, np.float32)
    # T @ (0, 0, −1, 1)ᵀ: the products by 0 and ±1 are exact, so any order gives t3 − t2 rounded once
    g = (T[:3, 3].astype(dt) - T[:3, 2].astype(dt)).astype(dt)
    g = g / _norm3(g)
    return (g * dt.type(P.GRAVITY)).astype(dt)


def _norm3(v: np.ndarray) -> np.generic:
    """``np.linalg.norm`` of a 3-vector in its dtype as the official run's ``dot`` rounds it
    (OpenBLAS ``sdot``/``ddot`` for three elements), written out so that no BLAS kernel of the
    host decides it: float64 — the squares summed in order; float32 — each square rounded to
    float32, summed in float64, the sum rounded to float32, then a float32 square root. (Both
    reproduce the official gravity of every view of the golden cases; a plain float32 sum or an
    FMA chain does not.)"""
    if v.dtype == np.float32:
        sq = [float(np.float32(x * x)) for x in v.tolist()]
        return np.sqrt(np.float32((sq[0] + sq[1]) + sq[2]))
    x0, x1, x2 = (float(x) for x in v)
    return np.float64(math.sqrt((x0 * x0 + x1 * x1) + x2 * x2))


# --------------------------------------------------------------------------- seal, wrench
def _official_rim() -> tuple[list[np.ndarray], list[float]]:
    n = P.SEAL_BINS
    verts = []
    for i in range(n):
        radian = 2 * np.pi * i / n - np.pi
        verts.append(np.array([P.SEAL_RADIUS * np.cos(radian + np.pi / n),
                               P.SEAL_RADIUS * np.sin(radian + np.pi / n), 0.0]))
    ideal = [np.linalg.norm(verts[j] - verts[j - 1]) for j in range(1, n)] + [np.linalg.norm(verts[0] - verts[-1])]
    return verts, ideal


_RIM_VERTS, _IDEAL = _official_rim()
_EDGES = [2 * np.pi * i / P.SEAL_BINS - np.pi for i in range(P.SEAL_BINS)] + [np.pi]
#: :func:`official_seal_at` keeps the points within this distance (m) of the approach line
_LINE_CROP = 0.012


def official_seal(heights: np.ndarray) -> float:
    """Seal score from one suction's rim profile ``heights`` (72,) (highest ring z per bin minus
    10, ``-inf`` for an empty bin), in the official order (PROTOCOL §4.5 steps 6–8): per-edge
    norms, ``min`` of the ratios, then a least-squares fit (``np.linalg.lstsq``) of the vertex
    heights against a design matrix with zero x/y columns."""
    h = np.asarray(heights, dtype=np.float64)
    if h.shape[0] != P.SEAL_BINS or np.isneginf(h).any() or np.isnan(h).any():
        return 0.0
    real = [np.array([v[0], v[1], z]) for v, z in zip(_RIM_VERTS, h)]
    lengths = [np.linalg.norm(real[j] - real[j - 1]) for j in range(1, len(real))]
    lengths.append(np.linalg.norm(real[0] - real[-1]))
    deform = min(i / r for i, r in zip(_IDEAL, lengths))
    vertices = np.vstack(real)
    A = np.hstack((np.zeros((vertices.shape[0], 2), dtype=np.float32), np.ones((vertices.shape[0], 1))))
    b = vertices[:, 2]
    w = np.linalg.lstsq(A, b, rcond=-1)[0]
    s = (1.0 / A.shape[0]) * np.square(np.linalg.norm(np.dot(A, w) - b)) * P.SEAL_FIT_SCALE
    return float(np.exp(-s) * deform)


def official_seal_at(point: np.ndarray, direction: np.ndarray, cloud: np.ndarray) -> float:
    """Seal score of one suction against an object's camera-frame cloud (from
    :func:`official_cloud`), every step in the official order (PROTOCOL §4.5): the frame, the
    local coordinates ``(cloud − p) · [x y z]`` as the FMA chain of step 2, the inside and ring tests,
    ``arctan2`` bins, then :func:`official_seal`. Only points within 12 mm of the approach line
    are kept first (the tests read nothing beyond 11 mm); each kept point's arithmetic is the
    official one."""
    p = np.asarray(point, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = d / np.linalg.norm(d)
        y = np.array((z[1], -z[0], 0), dtype=np.float64)
        y = y / np.linalg.norm(y)
        x = np.cross(y, z)
        x = x / np.linalg.norm(x)
    if not (np.isfinite(x).all() and np.isfinite(y).all() and np.isfinite(z).all()):
        return 0.0
    c64 = np.asarray(cloud, dtype=np.float64)
    rel = c64 - p
    along = (rel[:, 0] * z[0] + rel[:, 1] * z[1]) + rel[:, 2] * z[2]
    near = ((rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1]) + rel[:, 2] * rel[:, 2]) - along * along < _LINE_CROP ** 2
    r = cloud[near] - p[np.newaxis, :]
    F = np.concatenate((x[:, None], y[:, None], z[:, None]), axis=-1)
    local = np.empty(r.shape)
    for c in range(3):  # PROTOCOL §4.5 step 2: l_c = fma(r_z, F[2,c], fma(r_y, F[1,c], r_x·F[0,c]))
        local[:, c] = fma(r[:, 2], F[2, c], fma(r[:, 1], F[1, c], r[:, 0] * F[0, c]))
    dist = np.linalg.norm(local[:, 0:2], axis=-1)
    if np.any((local[:, 2] > P.SEAL_INSIDE_HEIGHT) & (dist < P.SEAL_RADIUS)):
        return 0.0
    ring = local[np.where((dist > P.SEAL_RING_INNER) & (dist < P.SEAL_RING_OUTER))[0]]
    if ring.shape[0] == 0:
        return 0.0
    ring[:, 2] -= P.SEAL_Z_OFFSET
    theta = np.arctan2(ring[:, 1], ring[:, 0])
    heights = np.empty(P.SEAL_BINS)
    for j in range(1, P.SEAL_BINS + 1):
        in_bin = ring[np.where((theta > _EDGES[j - 1]) & (theta < _EDGES[j]))]
        if in_bin.shape[0] == 0:
            return 0.0
        heights[j - 1] = in_bin[:, 2].max()
    return official_seal(heights)


def row_times_frame(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``v @ R`` of a 3-vector and a (3,3) frame as the reference machine's product rounds it:
    ``fma(v2, R[2,c], fma(v1, R[1,c], v0·R[0,c]))`` per column (float64), not the host's BLAS."""
    v = np.asarray(v, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    return fma(v[2], R[2], fma(v[1], R[1], v[0] * R[0]))


def official_wrench(point: np.ndarray, direction: np.ndarray, center: np.ndarray, gravity: np.ndarray) -> float:
    """Wrench score of one suction in the official order (PROTOCOL §4.6): ``point``/``direction``
    (3,) camera frame, ``center`` from :func:`official_center`, ``gravity`` from
    :func:`official_gravity`. NaN for a degenerate direction."""
    d = np.asarray(direction, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = d / np.linalg.norm(d)
        ay = np.array([-d[1], d[0], 0.0])
        ay = ay / np.linalg.norm(ay)
        az = np.cross(ax, ay)
        R = np.c_[ax, np.c_[ay, az]]
        coord = row_times_frame(center - np.asarray(point, dtype=np.float64), R)
        gp = row_times_frame(np.asarray(gravity, dtype=np.float64), R)
        ty = gp[0] * coord[2] - gp[2] * coord[0]
        tz = -gp[0] * coord[1] + gp[1] * coord[0]
    if math.isnan(ty) or math.isnan(tz):
        return float("nan")
    return float(1 - min(max(abs(tz), abs(ty)) / P.WRENCH_LIMIT, 1))


# --------------------------------------------------------------------------- the margin
#: The fast pipeline's rim heights equal the official ones up to the rounding of the local
#: coordinates (our sums of products vs the official matrix product: a few ulps of a ~1e-2 m
#: coordinate), which the "− 10" of PROTOCOL §4.5 step 4 turns into at most one ulp of the height
#: (|h| ≈ 10): bound HEIGHT_ULPS ulps, ×2 for safety.
HEIGHT_ULPS = 2
#: the seal formula itself (closed form vs per-edge norms and lstsq, same heights): each rim edge
#: length is a 3-term norm (≤ 3 ulp apart between the two orders), so deform's ratios differ by
#: ≤ 8 ulp relative; the fit's s by ≤ 80 ulp relative (a 72-term sum of squares in two orders; the
#: fitted constant's own error enters s only squared), so |Δ exp(−s)| ≤ 80 ulp · s·exp(−s) ≤ 80/e
#: ulp; exp itself ≤ 2 ulp. Sum < 100 ulp; ×2 for safety.
SEAL_FORMULA_ROUNDING = 200 * _EPS
#: |Δ coordinate| of the fast centre (transform of the pairwise object-frame mean) against the
#: official one, per unit of the object's coordinate scale S (see :func:`center_rounding`):
#: object-frame pairwise mean ≤ 18 ulp, the transform of it ≤ 4 ulp, the official per-point
#: transform ≤ 4 ulp, its blockwise pairwise mean ≤ 14 ulp + one per block; ×2 for safety
CENTER_ROUNDING_ULPS = 80
#: the wrench arithmetic itself (our vectorised sums vs the official matrix products), in ulps of
#: |G|·‖center − p‖ per torque component
WRENCH_ARITH_ULPS = 16
#: re-check suctions whose quality is within this many bounds of a threshold
SAFETY_FACTOR = 4.0
_IDEAL_MIN = float(min(_IDEAL))


def center_rounding(scale: float, n_points: int) -> float:
    """Bound (m, Euclidean) on the fast centre's distance from the official float64 centre, for an
    object whose camera-frame coordinates are bounded by ``scale`` (m) and whose cloud has
    ``n_points`` points."""
    ulps = CENTER_ROUNDING_ULPS + 2 * (n_points // REDUCE_BLOCK + 1)
    return math.sqrt(3.0) * ulps * _EPS * scale


def seal_rounding(heights: np.ndarray, seal: np.ndarray) -> np.ndarray:
    """Bound on |fast seal − official seal| per suction, (K,), from its rim profile (K,72).

    Each height may be off by :data:`HEIGHT_ULPS` ulps ``u``. A height error ``δ`` changes an edge
    length by at most ``δ`` (so ``deform`` by ≤ ``2δ/ℓ_min`` relative, ``ℓ_min`` the shortest ideal
    edge, since every real edge is at least as long as its ideal one) and ``s`` by at most
    ``1e5·(2·max|h − mean|·δ + δ²)``; ``exp`` turns ``Δs`` into ``≤ Δs`` relative. Plus the
    formula's own rounding (:data:`SEAL_FORMULA_ROUNDING`)."""
    h = np.asarray(heights, dtype=np.float64)
    seal = np.abs(np.asarray(seal, dtype=np.float64))
    out = np.full(h.shape[0], SEAL_FORMULA_ROUNDING)
    ok = np.isfinite(h).all(axis=1)  # an incomplete profile scores 0 on both sides
    if ok.any():
        hv = h[ok]
        spread = np.abs(hv - hv.mean(axis=1, keepdims=True)).max(axis=1)
        u = HEIGHT_ULPS * np.spacing(np.maximum(np.abs(hv).max(axis=1), 1.0))
        out[ok] += seal[ok] * (2 * u / _IDEAL_MIN + P.SEAL_FIT_SCALE * (2 * spread * u + u * u))
    return out


def quality_margin(seal: np.ndarray, wrench: np.ndarray, dist: np.ndarray, center_err: np.ndarray,
                   seal_err: np.ndarray | float = SEAL_FORMULA_ROUNDING) -> np.ndarray:
    """Per suction, :data:`SAFETY_FACTOR` × a bound on |fast quality − official quality|.

    ``seal``/``wrench`` (K,) the fast scores, ``dist`` (K,) ‖center − p‖ (m), ``center_err`` (K,)
    the bound on the fast centre's error (m; 0 where the centre is computed officially),
    ``seal_err`` the bound on the seal's (:func:`seal_rounding`). The wrench bound: τ moves by
    ≤ 2·|G|·(center error + arithmetic rounding), divided by the limit."""
    g = P.GRAVITY * (1 + 1e-6)
    d_tau = 2 * g * (center_err + WRENCH_ARITH_ULPS * _EPS * dist)
    d_w = d_tau / P.WRENCH_LIMIT + 4 * _EPS
    s, w = np.abs(seal), np.abs(wrench)
    d_q = seal_err * w + s * d_w + seal_err * d_w + 2 * _EPS
    return SAFETY_FACTOR * d_q


def margin_bound(heights: np.ndarray, dist: np.ndarray, center_err: np.ndarray) -> float:
    """An upper bound on every :func:`quality_margin` of a view's suctions with complete rim
    profiles (K,72), from scalar maxima: seal and wrench ≤ 1, the largest height magnitude and
    spread, distance (K,) and centre error (K,). Plain float arithmetic (it runs for every view)."""
    h = heights
    if h.size == 0:
        return 0.0
    lo, hi = float(h.min()), float(h.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return math.inf
    top, spread = max(abs(lo), abs(hi)), hi - lo
    u = HEIGHT_ULPS * math.ulp(max(top, 1.0))
    seal_err = 2 * u / _IDEAL_MIN + P.SEAL_FIT_SCALE * (2 * spread * u + u * u) + SEAL_FORMULA_ROUNDING
    d, e = float(np.max(dist)), float(np.max(center_err))
    if not math.isfinite(d):
        return math.inf
    d_w = 2 * P.GRAVITY * (1 + 1e-6) * (e + WRENCH_ARITH_ULPS * _EPS * d) / P.WRENCH_LIMIT + 4 * _EPS
    return SAFETY_FACTOR * (seal_err + d_w + seal_err * d_w + 2 * _EPS) * (1 + 1e-6)


def near_threshold(quality: np.ndarray, margin: np.ndarray) -> np.ndarray:
    """(K,) bool: the quality lies within ``margin`` of one of the protocol thresholds."""
    q = np.asarray(quality, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        gap = np.min(np.abs(q[:, None] - np.asarray(P.THRESHOLDS)[None, :]), axis=1)
        return gap <= margin


_recheck = True


def recheck_enabled() -> bool:
    """Whether :func:`evaluator.scene.score_view` re-checks knife edges (always, outside tests)."""
    return _recheck


@contextlib.contextmanager
def recheck_disabled() -> Iterator[None]:
    """Within the block the fast pipeline's values decide every suction (tests and benchmarks
    use it to show what the re-check changes)."""
    global _recheck
    before, _recheck = _recheck, False
    try:
        yield
    finally:
        _recheck = before
