"""Wrench-resistance score against gravity (PROTOCOL.md §4.6)."""

from __future__ import annotations

import numpy as np

from . import protocol as P
from .exact import official_gravity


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
        x = d / np.linalg.norm(d, axis=1, keepdims=True)
        y = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d))], axis=1)
        y = y / np.linalg.norm(y, axis=1, keepdims=True)
        z = np.cross(x, y)
        rel = np.asarray(center, dtype=np.float64) - p
        cx, cy, cz = (rel * x).sum(1), (rel * y).sum(1), (rel * z).sum(1)
        g = np.asarray(gravity, dtype=np.float64)
        gx, gy = x @ g, y @ g
        gz = z @ g
        tau_y = gx * cz - gz * cx
        tau_z = -gx * cy + gy * cx
        tau = np.maximum(np.abs(tau_y), np.abs(tau_z))
        tau = np.where(np.isnan(tau_y) | np.isnan(tau_z), np.nan, tau)
        return 1.0 - np.minimum(tau / P.WRENCH_LIMIT, 1.0)
