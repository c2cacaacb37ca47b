"""Wrench-resistance score against gravity (PROTOCOL.md §4.6)."""

from __future__ import annotations

import numpy as np

from . import protocol as P
from .exact import official_gravity
from .fma import fma


def gravity_in_camera(table_to_camera: np.ndarray) -> np.ndarray:
    """The protocol's gravity vector in the camera frame (N), reproducing the official bug.

    It is the table-frame POINT (0, 0, −1) mapped into the camera frame (rotation AND
    translation), normalised, times 9.8 — not the rotated direction. ``table_to_camera`` (4,4) in
    the pose files' dtype: float32 files make every step float32 (PROTOCOL §4.6, see
    :func:`evaluator.exact.official_gravity`). Returns (3,) float64 (the exact values).
    """
    return official_gravity(table_to_camera).astype(np.float64)


def wrench_scores(points: np.ndarray, directions: np.ndarray, center: np.ndarray,
                  gravity: np.ndarray) -> np.ndarray:
    """Wrench score of each suction, (N,) float64 (NaN for degenerate directions).

    ``points`` (N,3), ``directions`` (N,3) raw (camera frame), ``center`` (3,) the object's
    mass centre (mean of its dense cloud, camera frame), ``gravity`` (3,) from
    :func:`gravity_in_camera`.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        # unit vectors as ``v / np.linalg.norm(v, axis=1, keepdims=True)`` computes them, and the
        # frame's z = x × y as ``np.cross`` does (a1·b2 − a2·b1, …), without their call overhead
        x = d / _row_norms(d)
        y = np.zeros_like(d)
        y[:, 0] = -d[:, 1]
        y[:, 1] = d[:, 0]
        y /= _row_norms(y)
        z = np.empty_like(d)
        z[:, 0] = x[:, 1] * y[:, 2] - x[:, 2] * y[:, 1]
        z[:, 1] = x[:, 2] * y[:, 0] - x[:, 0] * y[:, 2]
        z[:, 2] = x[:, 0] * y[:, 1] - x[:, 1] * y[:, 0]
        # c = (center − p) @ [x y z] and G = g @ [x y z] as the reference machine's product rounds
        # them, fma(v2, a2, fma(v1, a1, v0·a0)) per axis a (explicit: never the host's BLAS)
        rel = np.asarray(center, dtype=np.float64) - p
        g = np.asarray(gravity, dtype=np.float64)
        K = p.shape[0]
        A = np.concatenate([rel, rel, rel, np.broadcast_to(g, (K, 3)), np.broadcast_to(g, (K, 3)),
                            np.broadcast_to(g, (K, 3))])
        B = np.concatenate([x, y, z, x, y, z])
        cx, cy, cz, gx, gy, gz = np.split(dot3_rows(A, B), 6)
        tau_y = gx * cz - gz * cx
        tau_z = -gx * cy + gy * cx
        tau = np.maximum(np.abs(tau_y), np.abs(tau_z))
        tau[np.isnan(tau_y) | np.isnan(tau_z)] = np.nan
        return 1.0 - np.minimum(tau / P.WRENCH_LIMIT, 1.0)


def dot3_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise ``a_i · b_i`` of (K,3) float64 arrays as the FMA chain
    ``fma(a2, b2, fma(a1, b1, a0·b0))`` (the compiled ``dot3_rows`` when active)."""
    from . import kernels

    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    kernel = kernels.active()
    if kernel is None:
        return fma(a[:, 2], b[:, 2], fma(a[:, 1], b[:, 1], a[:, 0] * b[:, 0]))
    out = np.empty(a.shape[0])
    kernel.dot3_rows(a, b, out)
    return out


def _row_norms(v: np.ndarray) -> np.ndarray:
    """(K,1) Euclidean norms of the rows of ``v`` (K,3) float64, with ``np.linalg.norm``'s
    arithmetic (``sqrt`` of the row sum of squares)."""
    return np.sqrt(np.add.reduce(v * v, axis=1, keepdims=True))
