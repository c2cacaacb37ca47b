"""Aggregation of precision@k results into the protocol's metrics (PROTOCOL.md §5), and
bootstrap confidence intervals over scenes."""

from __future__ import annotations

import numpy as np

from . import protocol as P


def metrics(res: np.ndarray) -> dict[str, float]:
    """The ten named metrics of a result array (..., 50, 4) (any set of views).

    Raises ``ValueError`` unless the last two axes are (top-k, thresholds) = (50, 4).
    """
    res = np.asarray(res, dtype=np.float64)
    if res.ndim < 2 or res.shape[-2:] != (P.TOP_K, len(P.THRESHOLDS)):
        if res.size == 0:
            return {name: float("nan") for name in P.METRIC_NAMES}
        raise ValueError(f"a result array ends in ({P.TOP_K}, {len(P.THRESHOLDS)}) (top-k x thresholds), "
                         f"got shape {res.shape}")
    if res.size == 0:
        return {name: float("nan") for name in P.METRIC_NAMES}
    out = {"AP": float(np.mean(res[..., : P.TOP_K, :]))}
    for ti, t in enumerate(P.THRESHOLDS):
        out[f"AP_{t}"] = float(np.mean(res[..., : P.TOP_K, ti]))
    out["AP_top1"] = float(np.mean(res[..., :1, :]))
    for ti, t in enumerate(P.THRESHOLDS):
        out[f"AP_top1_{t}"] = float(np.mean(res[..., :1, ti]))
    return {name: out[name] for name in P.METRIC_NAMES}


def bootstrap_ci(res: np.ndarray, n_boot: int = 1000, seed: int = 0, alpha: float = 0.05) -> dict[str, list[float]]:
    """Percentile bootstrap CI of each metric, resampling SCENES with replacement.

    ``res`` (S,V,50,4). Seeded and reproducible. With one scene the interval collapses to the value.
    """
    res = np.asarray(res, dtype=np.float64)
    S = res.shape[0]
    if S == 0 or n_boot <= 0:
        return {name: [float("nan"), float("nan")] for name in P.METRIC_NAMES}
    # every scene of a stack has the same number of views, so the pooled mean over a resample is
    # the mean of its scenes' metrics
    per_scene = np.array([_metric_vector(res[i]) for i in range(S)])  # (S, 10)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, S, size=(n_boot, S))
    boot = per_scene[draws].mean(axis=1)  # (n_boot, 10)
    lo = np.quantile(boot, alpha / 2, axis=0)
    hi = np.quantile(boot, 1 - alpha / 2, axis=0)
    return {name: [float(lo[i]), float(hi[i])] for i, name in enumerate(P.METRIC_NAMES)}


def _metric_vector(res: np.ndarray) -> list[float]:
    m = metrics(res)
    return [m[name] for name in P.METRIC_NAMES]


def paired_difference(res_a: np.ndarray, res_b: np.ndarray, n_boot: int = 1000, seed: int = 0,
                      alpha: float = 0.05) -> dict[str, dict[str, float]]:
    """ΔMetric = A − B on the same scenes, with a paired bootstrap CI over scenes and the share
    of bootstrap draws where A beats B. ``res_a``/``res_b`` (S,V,50,4) over identical scenes."""
    a = np.asarray(res_a, dtype=np.float64)
    b = np.asarray(res_b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"result shapes differ: {a.shape} vs {b.shape}")
    S = a.shape[0]
    da = np.array([_metric_vector(a[i]) for i in range(S)])
    db = np.array([_metric_vector(b[i]) for i in range(S)])
    diff = da - db
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, S, size=(n_boot, S))
    boot = diff[draws].mean(axis=1)
    lo = np.quantile(boot, alpha / 2, axis=0)
    hi = np.quantile(boot, 1 - alpha / 2, axis=0)
    ma, mb = metrics(a), metrics(b)
    return {
        name: {"A": ma[name], "B": mb[name], "delta": ma[name] - mb[name], "ci": [float(lo[i]), float(hi[i])],
               "p_A_better": float((boot[:, i] > 0).mean())}
        for i, name in enumerate(P.METRIC_NAMES)
    }
