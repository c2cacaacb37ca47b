"""Candidate search around approach lines in an object's dense cloud (object frame, metres).

The dense cloud is bucketed into small voxels stored contiguously (CSR); a KD-tree over the
voxel centres finds the voxels near a line, and whole voxels are gathered with numpy — so a
query returns arrays, never Python lists of point indices. Results are supersets: the caller
filters exactly afterwards.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class VoxelIndex:
    """Points (M,3) bucketed into cubic voxels of ``cell`` metres.

    ``points`` are stored in voxel order (``self.points``); ``starts``/``counts`` give each
    voxel's slice; ``tree`` is a KD-tree over voxel centres.
    """

    def __init__(self, points: np.ndarray, cell: float = 0.004) -> None:
        P = np.asarray(points, dtype=np.float64)
        self.cell = cell
        self.center = P.mean(axis=0) if len(P) else np.zeros(3)
        self.radius = float(np.sqrt(((P - self.center) ** 2).sum(1).max())) if len(P) else 0.0
        lo = P.min(axis=0) if len(P) else np.zeros(3)
        keys = np.floor((P - lo) / cell).astype(np.int64)
        dims = keys.max(axis=0) + 1 if len(P) else np.ones(3, np.int64)
        lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        order = np.argsort(lin, kind="stable")
        self.points = P[order]
        self.xyz = np.ascontiguousarray(self.points.T)
        uniq, self.starts, self.counts = np.unique(lin[order], return_index=True, return_counts=True)
        k = np.stack([uniq // (dims[1] * dims[2]), (uniq // dims[2]) % dims[1], uniq % dims[2]], axis=1)
        self.tree = cKDTree((k + 0.5) * cell + lo)
        self.half_diag = cell * np.sqrt(3) / 2

    def gather(self, voxels: np.ndarray) -> np.ndarray:
        """Indices into ``self.points`` of every point of the given voxels."""
        counts = self.counts[voxels]
        total = int(counts.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64)
        offsets = np.repeat(self.starts[voxels] - np.cumsum(counts) + counts, counts)
        return offsets + np.arange(total)

    def near_lines(self, points: np.ndarray, dirs: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray]:
        """Points within ``rho`` of each line ``points[k] + t·dirs[k]`` (``dirs`` unit), filtered
        exactly in this (object) frame.

        Returns ``(idx, owner)``: indices into ``self.points`` and the line each belongs to.
        """
        reach = self.radius + rho + self.half_diag
        rel = self.center - points
        t_c = (rel * dirs).sum(1)
        h2 = (rel * rel).sum(1) - t_c * t_c
        ok = np.isfinite(t_c) & (h2 <= reach * reach)
        half = np.sqrt(np.maximum(reach * reach - h2, 0.0))
        r_vox = rho + self.half_diag
        step = 1.2 * r_vox
        ball = float(np.hypot(r_vox, step / 2)) + 1e-6
        centres, owners = [], []
        for k in np.flatnonzero(ok):
            n = int(np.ceil(2 * half[k] / step)) + 1
            ts = np.linspace(t_c[k] - half[k], t_c[k] + half[k], n)
            centres.append(points[k] + ts[:, None] * dirs[k])
            owners.append(np.full(n, k))
        if not centres:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        C = np.concatenate(centres)
        O = np.concatenate(owners)
        hits = self.tree.query_ball_point(C, ball, return_sorted=False)
        lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
        if lens.sum() == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        vox = np.fromiter((v for h in hits for v in h), dtype=np.int64, count=int(lens.sum()))
        vown = np.repeat(O, lens)
        # one voxel per (line, voxel) pair
        pair = np.unique(vown * (len(self.counts) + 1) + vox)
        vown, vox = pair // (len(self.counts) + 1), pair % (len(self.counts) + 1)
        idx = self.gather(vox)
        owner = np.repeat(vown, self.counts[vox])
        # column-wise arithmetic on the structure-of-arrays copy (faster than (M,3) reductions)
        qx = self.xyz[0][idx] - points[owner, 0]
        qy = self.xyz[1][idx] - points[owner, 1]
        qz = self.xyz[2][idx] - points[owner, 2]
        along = qx * dirs[owner, 0] + qy * dirs[owner, 1] + qz * dirs[owner, 2]
        d2 = qx * qx + qy * qy + qz * qz - along * along
        keep = d2 < rho * rho
        return idx[keep], owner[keep]
