"""Precision@k of one view (PROTOCOL.md §4.7)."""

from __future__ import annotations

import numpy as np

from . import protocol as P
from .nms import order_by_score


def precision_at_k(scores: np.ndarray, quality: np.ndarray, top_k: int = P.TOP_K,
                   thresholds: tuple[float, ...] = P.THRESHOLDS) -> np.ndarray:
    """P@k for k = 1…top_k and each threshold, (top_k, len(thresholds)) float64.

    ``scores`` (n,) predicted scores of the kept rows; ``quality`` (n,) seal × wrench (NaN = failure).
    Rows are ranked by score (stable); fewer than k rows count as failures.
    """
    out = np.zeros((top_k, len(thresholds)), dtype=np.float64)
    n = len(scores)
    if n == 0:
        return out
    q = np.asarray(quality, dtype=np.float64)[order_by_score(scores)][:top_k]
    k = np.arange(1, top_k + 1, dtype=np.float64)
    for ti, t in enumerate(thresholds):
        with np.errstate(invalid="ignore"):
            good = (q >= t).astype(np.int64)
        cum = np.cumsum(good)
        counts = np.empty(top_k, dtype=np.int64)
        counts[: len(cum)] = cum
        counts[len(cum):] = cum[-1]
        out[:, ti] = counts / k
    return out
