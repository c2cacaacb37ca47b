"""Precision@k of one view (PROTOCOL.md §4.7)."""

from __future__ import annotations

import numpy as np

from . import protocol as P
from .nms import order_by_score


def precision_at_k(scores: np.ndarray, quality: np.ndarray, top_k: int = P.TOP_K,
                   thresholds: tuple[float, ...] = P.THRESHOLDS) -> np.ndarray:
    """P@k for k = 1…top_k and each threshold, (top_k, len(thresholds)) float64.

    ``scores`` (n,) predicted scores of the kept rows; ``quality`` (n,) seal × wrench (NaN = failure).
    Rows are ranked by score (stable); fewer than k rows count as failures. Raises ``ValueError``
    when ``scores`` and ``quality`` are not 1-D arrays of the same length (as scikit-learn's metrics do).
    """
    scores, quality = np.asarray(scores), np.asarray(quality)
    if scores.ndim != 1 or quality.ndim != 1 or scores.shape[0] != quality.shape[0]:
        raise ValueError(f"scores and quality must be 1-D arrays of one length, got shapes "
                         f"{scores.shape} and {quality.shape}")
    if top_k < 1:
        raise ValueError(f"top_k must be at least 1, got {top_k}")
    out = np.zeros((top_k, len(thresholds)), dtype=np.float64)
    n = len(scores)
    if n == 0:
        return out
    q = np.asarray(quality, dtype=np.float64)[order_by_score(scores)][:top_k]
    with np.errstate(invalid="ignore"):
        good = q[:, None] >= np.asarray(thresholds, dtype=np.float64)[None, :]  # (k', T), NaN fails
    cum = np.cumsum(good, axis=0, dtype=np.int64)  # successes among the first k rows, per threshold
    counts = np.empty((top_k, len(thresholds)), dtype=np.int64)
    counts[: cum.shape[0]] = cum
    counts[cum.shape[0]:] = cum[-1]
    np.divide(counts, np.arange(1, top_k + 1, dtype=np.float64)[:, None], out=out)
    return out
