"""Small geometric helpers with the exact arithmetic the protocol prescribes (PROTOCOL.md §2)."""

from __future__ import annotations

import numpy as np

from .fma import fma, matmul

_EPS = np.finfo(np.float64).eps


def transform_points(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a 4×4 transform the official way: ``[P, 1] @ T.T``, first three columns.

    ``points`` (N,3) in the source frame (metres); ``T`` (4,4) source → target, any float dtype
    (a float32 ``T`` times float64 points gives float64). Returns (N,3) float64 in the target frame.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T, dtype=np.float64)
    # rounded as the reference machine's product (FMA chain, then the translation), not by the
    # host's BLAS: the compiled kernels' to_camera
    out = np.empty((P.shape[0], 3))
    for i in range(3):
        out[:, i] = fma(P[:, 2], T[i, 2], fma(P[:, 1], T[i, 1], P[:, 0] * T[i, 0])) + T[i, 3]
    return out


def quat2mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (not necessarily unit) quaternion ``(w, x, y, z)``, float64 (3,3)."""
    w, x, y, z = (float(v) for v in q)
    n = w * w + x * x + y * y + z * z
    if n < _EPS:
        return np.eye(3)
    s = 2.0 / n
    X, Y, Z = x * s, y * s, z * s
    wX, wY, wZ = w * X, w * Y, w * Z
    xX, xY, xZ = x * X, x * Y, x * Z
    yY, yZ, zZ = y * Y, y * Z, z * Z
    return np.array(
        [
            [1.0 - (yY + zZ), xY - wZ, xZ + wY],
            [xY + wZ, 1.0 - (xX + zZ), yZ - wX],
            [xZ - wY, yZ + wX, 1.0 - (xX + yY)],
        ]
    )


def mat2euler_sxyz(M: np.ndarray) -> tuple[float, float, float]:
    """Static-frame x-y-z Euler angles (radians) of a rotation matrix (PROTOCOL §2.1 step 3)."""
    M = np.asarray(M, dtype=np.float64)
    cy = np.sqrt(M[0, 0] * M[0, 0] + M[1, 0] * M[1, 0])
    if cy > 4.0 * _EPS:
        ax = np.arctan2(M[2, 1], M[2, 2])
        ay = np.arctan2(-M[2, 0], cy)
        az = np.arctan2(M[1, 0], M[0, 0])
    else:
        ax = np.arctan2(-M[1, 2], M[1, 1])
        ay = np.arctan2(-M[2, 0], cy)
        az = 0.0
    return float(ax), float(ay), float(az)


def euler2mat_sxyz(ax: float, ay: float, az: float) -> np.ndarray:
    """``Rz(az) · Ry(ay) · Rx(ax)`` as float64 (3,3)."""
    cx, sx = np.cos(ax), np.sin(ax)
    cy, sy = np.cos(ay), np.sin(ay)
    cz, sz = np.cos(az), np.sin(az)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    # the products as the reference machine's BLAS rounds them (FMA chains), not the host's
    return matmul(matmul(Rz, Ry), Rx)


def pose_from_annotation(position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Decode one XML object pose into the float32 4×4 object→camera matrix (PROTOCOL §2.1).

    ``position`` (3,) metres, camera frame; ``quaternion`` ``(w, x, y, z)`` as written in the XML.
    The quaternion goes through Euler angles in degrees and back, as the official loader does.
    """
    ax, ay, az = mat2euler_sxyz(quat2mat(quaternion))
    deg = [a * 180 / np.pi for a in (ax, ay, az)]
    rad = [d / 180.0 * np.pi for d in deg]
    R = euler2mat_sxyz(*rad)
    pose = np.zeros((4, 4), dtype=np.float32)
    pose[:3, :3] = R
    pose[:3, 3] = np.asarray(position, dtype=np.float64)
    pose[3, 3] = 1.0
    return pose


def voxel_down_sample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Voxel-grid down-sampling as open3d's ``voxel_down_sample`` (PROTOCOL §3).

    ``points`` (N,3) metres. Each voxel's output is the mean of its points (sequential float64 sum
    in input order, divided by the count). Output order: sorted by voxel key (order is irrelevant
    to the protocol). Returns (M,3) float64.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.shape[0] == 0:
        return P.reshape(0, 3)
    vmin = P.min(axis=0) - voxel_size * 0.5
    keys = np.floor((P - vmin) / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    out = np.empty((counts.shape[0], 3), dtype=np.float64)
    for axis in range(3):
        # bincount accumulates sequentially in input order, like open3d's per-voxel sum.
        out[:, axis] = np.bincount(inverse, weights=P[:, axis], minlength=counts.shape[0]) / counts
    return out


def table_grid() -> np.ndarray:
    """The protocol's table point grid in the table frame (PROTOCOL §3): (50000,3) float64, metres.

    Order: x-major, then y, then z (index = (ix·100 + iy)·5 + iz).
    """
    from . import protocol as P

    xs = np.linspace(P.TABLE_X[0], P.TABLE_X[1], P.TABLE_X[2]) + P.TABLE_X[3]
    ys = np.linspace(P.TABLE_Y[0], P.TABLE_Y[1], P.TABLE_Y[2]) + P.TABLE_Y[3]
    zs = np.linspace(P.TABLE_Z[0], P.TABLE_Z[1], P.TABLE_Z[2]) + P.TABLE_Z[3]
    gx, gy, gz = np.meshgrid(xs, ys, zs, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
