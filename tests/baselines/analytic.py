"""Analytically ray-cast RGB-D views (table plane, axis-aligned boxes, spheres) with exact normals.

Camera frame (x right, y down, z forward), metres. Used by the baseline tests and the speed bench.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AnalyticView:
    """depth (H,W) metres (0 = miss), label (H,W) int32 (0 table, k+1 object k), normals (H,W,3) unit,
    facing the camera, intrinsics (3,3)."""

    depth: np.ndarray
    label: np.ndarray
    normals: np.ndarray
    intrinsics: np.ndarray


def intrinsics_for(width: int, height: int, fov_x_deg: float = 69.0) -> np.ndarray:
    fx = width / 2 / np.tan(np.radians(fov_x_deg) / 2)
    return np.array([[fx, 0, width / 2 - 0.5], [0, fx, height / 2 - 0.5], [0, 0, 1.0]])


def render(width: int = 320, height: int = 240, *, table_normal=(0.0, -0.45, -1.0), table_depth: float = 0.75,
           boxes=(((-0.12, -0.04, 0.55), (-0.02, 0.06, 0.65)), ((0.03, 0.02, 0.6), (0.13, 0.1, 0.7))),
           spheres=(((0.05, -0.1, 0.6), 0.04),), noise: float = 0.0, seed: int = 0) -> AnalyticView:
    """Ray-cast a tilted table plane (through (0,0,table_depth)), boxes (lo, hi corners) and spheres (centre, r).

    Objects are labelled in order boxes then spheres: label 1, 2, ...; the table is 0. ``noise`` adds
    Gaussian depth noise (metres, std).
    """
    K = intrinsics_for(width, height)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)  # z = 1
    best_t = np.full(u.shape, np.inf)
    label = np.zeros(u.shape, dtype=np.int32)
    normals = np.zeros(u.shape + (3,))
    n_t = np.asarray(table_normal, dtype=np.float64)
    n_t /= np.linalg.norm(n_t)
    denom = rays @ n_t
    t = (np.array([0.0, 0.0, table_depth]) @ n_t) / denom
    hit = (t > 0) & np.isfinite(t)
    best_t[hit] = t[hit]
    normals[hit] = n_t
    for k, (lo, hi) in enumerate(boxes):
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = lo / rays, hi / rays
        tmin = np.minimum(t1, t2)
        t_near = tmin.max(axis=-1)
        t_far = np.maximum(t1, t2).min(axis=-1)
        hit = (t_near <= t_far) & (t_near > 0) & (t_near < best_t)
        axis = tmin.argmax(axis=-1)
        n = np.zeros(u.shape + (3,))
        np.put_along_axis(n, axis[..., None], -np.sign(np.take_along_axis(rays, axis[..., None], -1)), axis=-1)
        best_t[hit] = t_near[hit]
        normals[hit] = n[hit]
        label[hit] = k + 1
    for k, (centre, radius) in enumerate(spheres):
        c = np.asarray(centre, float)
        a = np.einsum("hwc,hwc->hw", rays, rays)
        b = -2 * rays @ c
        disc = b * b - 4 * a * (c @ c - radius ** 2)
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        hit = (disc > 0) & (t > 0) & (t < best_t)
        p = rays * t[..., None]
        best_t[hit] = t[hit]
        normals[hit] = ((p - c) / radius)[hit]
        label[hit] = len(boxes) + k + 1
    depth = np.where(np.isfinite(best_t), best_t, 0.0)  # rays have z = 1, so t is the depth
    if noise > 0:
        depth = np.where(depth > 0, depth + np.random.default_rng(seed).normal(0, noise, depth.shape), 0.0)
    return AnalyticView(depth=depth, label=label, normals=normals, intrinsics=K)
