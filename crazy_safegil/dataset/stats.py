"""Per-feature statistics the way LeRobot 0.7 computes and aggregates them.

Per episode (`episode_stats`): min, max, mean, std, count and the quantiles q01..q99 of
each feature, dimension by dimension, computed as lerobot.datasets.compute_stats does for
one batch: std from E[x^2] - E[x]^2, quantiles from a 5000-bin histogram spanning
[min, max]. Over episodes (`aggregate`): count-weighted mean and pooled variance, min of
minima, max of maxima, and for the quantiles LeRobot's envelope (the lowest q01..q50 and
the highest q90..q99 of the episodes), so LeRobot's edit and merge tools recompute the
same numbers from the episode table.

Rows with a non-finite value are left out (the writer stores none; a feature with no
finite row gets count 0 and neutral entries, +inf minima and -inf maxima, that drop out of
the aggregate), so a bad row cannot turn a whole statistic into NaN.
"""
from __future__ import annotations

import numpy as np

from crazy_safegil.dataset.schema import QUANTILE_KEYS, QUANTILES, STAT_KEYS

HISTOGRAM_BINS = 5000
_LOWER = tuple(k for k in QUANTILE_KEYS if int(k[1:]) <= 50)


def feature_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of one feature over the rows of one episode; `values` is [N] or [N, k]."""
    a = np.asarray(values, dtype=np.float64)
    a = a.reshape(len(a), -1)
    a = a[np.isfinite(a).all(axis=1)]
    n, k = a.shape
    if n == 0:
        inf = np.full(k, np.inf)
        out = {"min": inf, "max": -inf, "mean": np.zeros(k), "std": np.zeros(k)}
        out.update({q: (inf if q in _LOWER else -inf) for q in QUANTILE_KEYS})
    elif n == 1:
        out = {"min": a[0], "max": a[0], "mean": a[0], "std": np.zeros(k)}
        out.update({q: a[0] for q in QUANTILE_KEYS})
    else:
        lo, hi = a.min(axis=0), a.max(axis=0)
        mean = a.mean(axis=0)
        std = np.sqrt(np.maximum(0.0, (a ** 2).mean(axis=0) - mean ** 2))
        out = {"min": lo, "max": hi, "mean": mean, "std": std}
        qs = np.empty((len(QUANTILES), k))
        for j in range(k):
            hist, edges = _histogram(a[:, j], lo[j], hi[j])
            cum = np.cumsum(hist)
            qs[:, j] = [_histogram_quantile(cum, edges, q * n) for q in QUANTILES]
        out.update(dict(zip(QUANTILE_KEYS, qs)))
    out["count"] = np.array([n], dtype=np.int64)
    return {key: np.asarray(out[key]) for key in STAT_KEYS}


def _histogram(column: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """LeRobot's 5000-bin histogram over [lo - 1e-10, hi + 1e-10]: numpy's equal-width path, the
    same edges as LeRobot's linspace and the same counts. Where that span is too narrow for 5000
    distinct float64 edges (a constant column of magnitude above ~256, e.g. episode_index from
    episode 256 on, or a ToF zone that saw nothing all episode), numpy's equal-width path refuses,
    and LeRobot's own call, explicit linspace edges some of which repeat, is made instead."""
    edges = np.linspace(lo - 1e-10, hi + 1e-10, HISTOGRAM_BINS + 1)
    if (edges[1:] > edges[:-1]).all():
        return np.histogram(column, bins=HISTOGRAM_BINS, range=(lo - 1e-10, hi + 1e-10))
    return np.histogram(column, bins=edges)


def _histogram_quantile(cum: np.ndarray, edges: np.ndarray, target: float) -> float:
    i = int(np.searchsorted(cum, target))
    if i == 0:
        return float(edges[0])
    if i >= len(cum):
        return float(edges[-1])
    before = cum[i - 1]
    inside = cum[i] - before
    if inside == 0:
        return float(edges[i])
    return float(edges[i] + (target - before) / inside * (edges[i + 1] - edges[i]))


def aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One feature's statistics over several episodes (LeRobot's aggregate_feature_stats)."""
    counts = np.array([int(s["count"][0]) for s in per_episode], dtype=np.int64)
    total = int(counts.sum())
    means = np.stack([s["mean"] for s in per_episode])
    w = counts[:, None].astype(np.float64)
    mean = (means * w).sum(axis=0) / max(total, 1)
    var = ((np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2) * w).sum(axis=0) / max(total, 1)
    out = {"min": np.stack([s["min"] for s in per_episode]).min(axis=0),
           "max": np.stack([s["max"] for s in per_episode]).max(axis=0),
           "mean": mean, "std": np.sqrt(var), "count": np.array([total], dtype=np.int64)}
    for q in QUANTILE_KEYS:
        stacked = np.stack([s[q] for s in per_episode])
        out[q] = stacked.min(axis=0) if q in _LOWER else stacked.max(axis=0)
    return out
