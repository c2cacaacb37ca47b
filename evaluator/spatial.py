"""Candidate search around approach lines in an object's dense cloud (object frame, metres).

The dense cloud is bucketed into small voxels stored contiguously (CSR); a KD-tree over the
voxel centres finds the voxels near a line, and whole voxels are gathered with numpy — so a
query returns arrays, never Python lists of point indices. Results are supersets: the caller
filters exactly afterwards.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


#: upper bound on the cells of a VoxelIndex's regular grid (its CSR offsets cost 8 bytes a cell)
MAX_CELLS = 1 << 21


class VoxelIndex:
    """Points (M,3) bucketed into cubic voxels of ``cell`` metres.

    The points are stored in voxel order, as one contiguous array per coordinate (``xyz``,
    (3,M)); ``points`` is an (M,3) view of it. ``starts``/``counts`` give each voxel's slice;
    ``tree`` is a KD-tree over voxel centres.
    """

    def __init__(self, points: np.ndarray, cell: float = 0.004) -> None:
        P = np.asarray(points, dtype=np.float64)
        if len(P):  # keep the regular grid (see ``offsets``) within MAX_CELLS cells
            extent = np.ptp(P, axis=0) + cell
            cell = max(cell, float(np.cbrt(np.prod(extent) / MAX_CELLS)) * 1.01)
        self.cell = cell
        self.center = P.mean(axis=0) if len(P) else np.zeros(3)
        self.radius = float(np.sqrt(((P - self.center) ** 2).sum(1).max())) if len(P) else 0.0
        lo = P.min(axis=0) if len(P) else np.zeros(3)
        keys = np.floor((P - lo) / cell).astype(np.int64)
        dims = keys.max(axis=0) + 1 if len(P) else np.ones(3, np.int64)
        lin = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
        order = np.argsort(lin, kind="stable")
        self.xyz = np.ascontiguousarray(P[order].T)
        uniq, self.starts, self.counts = np.unique(lin[order], return_index=True, return_counts=True)
        self.lo = np.asarray(lo, dtype=np.float64)
        self.dims = np.asarray(dims, dtype=np.int64)
        self.cell_ids = uniq
        self._offsets: np.ndarray | None = None
        k = np.stack([uniq // (dims[1] * dims[2]), (uniq // dims[2]) % dims[1], uniq % dims[2]], axis=1)
        self.centres = (k + 0.5) * cell + lo
        self._tree: cKDTree | None = None
        self.half_diag = cell * np.sqrt(3) / 2

    #: the arrays :meth:`to_arrays` stores and :meth:`from_arrays` takes back
    _ARRAYS = ("xyz", "starts", "counts", "cell_ids", "centres", "offsets", "lo", "dims")

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict]:
        """Flat arrays and scalars (JSON-able) that rebuild this index with :meth:`from_arrays`
        (for :mod:`evaluator.index_cache`); the CSR ``offsets`` are built here if not yet."""
        arrays = {name: getattr(self, name) for name in self._ARRAYS if name != "offsets"}
        arrays["offsets"] = self.offsets
        scalars = {"cell": self.cell, "center": self.center.tolist(), "radius": self.radius}
        return arrays, scalars

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], scalars: dict) -> VoxelIndex:
        """The index :meth:`to_arrays` described, on those arrays as given (e.g. read-only
        memory maps: nothing is copied)."""
        self = cls.__new__(cls)
        self.xyz = arrays["xyz"]
        self.starts, self.counts = arrays["starts"], arrays["counts"]
        self.cell_ids, self.centres = arrays["cell_ids"], arrays["centres"]
        self._offsets = arrays["offsets"]
        self.lo, self.dims = arrays["lo"], arrays["dims"]
        self.cell = float(scalars["cell"])
        self.center = np.asarray(scalars["center"], dtype=np.float64)
        self.radius = float(scalars["radius"])
        self.half_diag = self.cell * np.sqrt(3) / 2
        self._tree = None
        return self

    @property
    def tree(self) -> cKDTree:
        """KD-tree over the occupied voxels' centres (built on first use; the numpy path's)."""
        if self._tree is None:
            self._tree = cKDTree(self.centres)
        return self._tree

    @property
    def offsets(self) -> np.ndarray:
        """CSR offsets over the whole regular grid, (prod(dims)+1,) int64: the points of the cell
        with linear id ``(ix·ny + iy)·nz + iz`` are ``offsets[id]:offsets[id+1]`` (built lazily)."""
        if self._offsets is None:
            n = int(np.prod(self.dims))
            per_cell = np.zeros(n, dtype=np.int64)
            per_cell[self.cell_ids] = self.counts
            off = np.zeros(n + 1, dtype=np.int64)
            np.cumsum(per_cell, out=off[1:])
            self._offsets = off
        return self._offsets

    @property
    def points(self) -> np.ndarray:
        """(M,3) view of the stored points (voxel order)."""
        return self.xyz.T

    def transform(self, idx: np.ndarray, T: np.ndarray, float32: bool = False) -> np.ndarray:
        """Points ``idx`` mapped by the 4×4 ``T`` the official way (``[P, 1] @ T.T``), (k,3)
        float64. ``float32``: the cloud is stored as float32 and ``T`` is float32, so the product is
        float32 (:func:`evaluator.exact.transform_f32`), returned widened to float64."""
        if float32:
            from .exact import transform_f32

            return transform_f32(self.points[idx], T).astype(np.float64)
        # rounded as the reference machine's product (FMA chain, then the translation: the
        # compiled kernels' to_camera), never by the host's BLAS
        from .fma import fma

        x, y, z = self.xyz[0][idx], self.xyz[1][idx], self.xyz[2][idx]
        T = np.asarray(T, dtype=np.float64)
        out = np.empty((idx.size, 3))
        for i in range(3):
            out[:, i] = fma(z, T[i, 2], fma(y, T[i, 1], x * T[i, 0])) + T[i, 3]
        return out

    def gather(self, voxels: np.ndarray) -> np.ndarray:
        """Indices into ``self.points`` of every point of the given voxels."""
        counts = self.counts[voxels]
        total = int(counts.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64)
        offsets = np.repeat(self.starts[voxels] - np.cumsum(counts) + counts, counts)
        return offsets + np.arange(total)

    def near_lines(self, points: np.ndarray, dirs: np.ndarray, rho: float,
                   t_min: float | None = None, t_max: float | None = None,
                   ring_min: float | None = None, above: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Points within ``rho`` of each line ``points[k] + t·dirs[k]`` (``dirs`` unit), filtered
        exactly in this (object) frame. With ``t_min``/``t_max``, only the part of the line with
        ``t_min ≤ t ≤ t_max`` is guaranteed to be covered (points a little outside it may be
        included too). With ``ring_min``, points closer than ``ring_min`` to the line are dropped
        unless they lie more than ``above`` along it (the seal test only looks at its rim ring and
        at points high inside the cup).

        Returns ``(idx, owner)``: indices into ``self.points`` and the line each belongs to,
        grouped by line in increasing order.
        """
        empty = np.zeros(0, np.int64), np.zeros(0, np.int64)
        reach = self.radius + rho + self.half_diag
        rel = self.center - points
        t_c = rel[:, 0] * dirs[:, 0] + rel[:, 1] * dirs[:, 1] + rel[:, 2] * dirs[:, 2]
        h2 = rel[:, 0] * rel[:, 0] + rel[:, 1] * rel[:, 1] + rel[:, 2] * rel[:, 2] - t_c * t_c
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(t_c) & (h2 <= reach * reach)
        half = np.sqrt(np.maximum(reach * reach - np.where(ok, h2, 0.0), 0.0))
        t0, t1 = t_c - half, t_c + half
        if t_min is not None:
            t0 = np.maximum(t0, t_min)
        if t_max is not None:
            t1 = np.minimum(t1, t_max)
        ok &= t0 <= t1
        ks = np.flatnonzero(ok)
        if ks.size == 0:
            return empty
        r_vox = rho + self.half_diag
        step = 1.2 * r_vox
        ball = float(np.hypot(r_vox, step / 2)) + 1e-6
        n = (np.ceil((t1[ks] - t0[ks]) / step).astype(np.int64) + 1)
        O = np.repeat(ks, n)
        first = np.repeat(np.cumsum(n) - n, n)
        frac = (np.arange(O.size) - first) / np.maximum(np.repeat(n, n) - 1, 1)
        ts = t0[O] + frac * (t1[O] - t0[O])
        C = points[O] + ts[:, None] * dirs[O]
        hits = self.tree.query_ball_point(C, ball, return_sorted=False)
        lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
        total = int(lens.sum())
        if total == 0:
            return empty
        vox = np.fromiter((v for h in hits for v in h), dtype=np.int64, count=total)
        vown = np.repeat(O, lens)
        # one entry per (line, voxel) pair
        base = len(self.counts) + 1
        pair = np.unique(vown * base + vox)
        vown, vox = pair // base, pair % base
        # keep the voxels whose centre is within rho + half-diagonal of the line (the sphere
        # queries overshoot) before touching their points
        V = self.centres[vox] - points[vown]
        dv = dirs[vown]
        va = V[:, 0] * dv[:, 0] + V[:, 1] * dv[:, 1] + V[:, 2] * dv[:, 2]
        vd2 = V[:, 0] * V[:, 0] + V[:, 1] * V[:, 1] + V[:, 2] * V[:, 2] - va * va
        close = vd2 <= r_vox * r_vox
        if t_min is not None:
            close &= va >= t_min - self.half_diag
        if t_max is not None:
            close &= va <= t_max + self.half_diag
        vown, vox = vown[close], vox[close]
        idx = self.gather(vox)
        cnt = self.counts[vox]
        owner = np.repeat(vown, cnt)
        # column-wise arithmetic; per-line values are repeated (lines are grouped) rather than
        # fancy-indexed
        qx = self.xyz[0][idx] - np.repeat(points[vown, 0], cnt)
        qy = self.xyz[1][idx] - np.repeat(points[vown, 1], cnt)
        qz = self.xyz[2][idx] - np.repeat(points[vown, 2], cnt)
        dv = dirs[vown]
        along = qx * np.repeat(dv[:, 0], cnt) + qy * np.repeat(dv[:, 1], cnt) + qz * np.repeat(dv[:, 2], cnt)
        d2 = qx * qx + qy * qy + qz * qz - along * along
        keep = d2 < rho * rho
        if ring_min is not None:
            keep &= (d2 > ring_min * ring_min) | (along > above)
        return idx[keep], owner[keep]
