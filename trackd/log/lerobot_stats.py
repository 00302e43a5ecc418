"""Feature statistics for ``meta/stats.json`` and the episodes' ``stats/...`` columns, computed
as LeRobot computes them (``lerobot.datasets.compute_stats`` of lerobot 0.4.4), without LeRobot.

Per feature: ``min``, ``max``, ``mean``, ``std``, ``count`` and the quantiles ``q01`` … ``q99``;
per episode from its frames (the quantiles from a 5000-bin histogram between the minimum and the
maximum, interpolated within the bin), then over the dataset as LeRobot aggregates them (means
and variances weighted by count, the extremes of the extremes, the quantiles averaged by count).

One difference, on purpose: a value that is not finite (the sonar's NaN when it heard no echo)
is left out of its column's statistics, where LeRobot's would turn the whole column into NaN.
``count`` stays the number of frames; a column with no finite value at all has NaN statistics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
HISTOGRAM_BINS = 5000
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)


def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
    # lerobot's RunningQuantileStats._compute_single_quantile, for one column.
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumsum):
        return float(edges[-1])
    before = cumsum[idx - 1]
    inside = cumsum[idx] - before
    if inside == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx]))


def _column_stats(values: np.ndarray) -> dict[str, Any]:
    """Statistics of one column's finite values (a 1-D array, in its own dtype)."""
    n = values.shape[0]
    if n == 0:
        nan = float("nan")
        return {"min": nan, "max": nan, "mean": nan, "std": nan, "n": 0, **{q: nan for q in QUANTILE_KEYS}}
    lo, hi = values.min(), values.max()
    mean = values.mean()
    if n < 2:  # lerobot's _compute_basic_stats: too few for a histogram, quantiles = mean
        out = {"min": lo, "max": hi, "mean": mean, "std": values.std(), "n": n}
        return {**out, **{q: mean for q in QUANTILE_KEYS}}
    mean_sq = (values**2).mean()
    std = np.sqrt(np.maximum(0, mean_sq - mean**2))
    edges = np.linspace(lo - 1e-10, hi + 1e-10, HISTOGRAM_BINS + 1)
    hist, _ = np.histogram(values, bins=edges)
    out = {"min": lo, "max": hi, "mean": mean, "std": std, "n": n}
    for key, q in zip(QUANTILE_KEYS, QUANTILES):
        out[key] = _quantile(hist.astype(np.float64), edges, q * n)
    return out


def episode_stats(array: np.ndarray) -> dict[str, Any]:
    """One feature's statistics over one episode: ``array`` is (frames,) for a feature of shape
    (1,), else (frames, width). Values are lists (width entries; one for a (1,) feature), plus
    ``_finite``: each column's count of finite values, which the aggregation weighs by."""
    frames = array.shape[0]
    columns = array.reshape(frames, -1)
    numeric = np.issubdtype(columns.dtype, np.floating)
    per_column = [_column_stats(c[np.isfinite(c)] if numeric else c) for c in columns.T]
    out: dict[str, Any] = {key: [_plain(col[key]) for col in per_column] for key in STAT_KEYS if key != "count"}
    out["count"] = [frames]
    out["_finite"] = [col["n"] for col in per_column]
    return out


def aggregate(per_episode: list[dict[str, Any]]) -> dict[str, Any]:
    """The dataset's statistics of one feature from its episodes' (lerobot's aggregate_feature_stats,
    each column weighted by its finite count)."""
    width = len(per_episode[0]["mean"])
    out: dict[str, Any] = {key: [] for key in STAT_KEYS if key != "count"}
    for i in range(width):
        weights = np.array([s["_finite"][i] for s in per_episode], dtype=np.float64)
        used = weights > 0
        total = weights.sum()
        if not used.any():
            for key in out:
                out[key].append(float("nan"))
            continue
        w = weights[used]

        def column(key: str, w: np.ndarray = w, used: np.ndarray = used) -> np.ndarray:
            return np.array([s[key][i] for s, u in zip(per_episode, used) if u], dtype=np.float64)

        means = column("mean")
        mean = float((means * w).sum() / total)
        variance = float(((column("std") ** 2 + (means - mean) ** 2) * w).sum() / total)
        mins, maxs = [np.array([s[k][i] for s, u in zip(per_episode, used) if u]) for k in ("min", "max")]
        out["min"].append(_plain(mins.min()))
        out["max"].append(_plain(maxs.max()))
        out["mean"].append(mean)
        out["std"].append(float(np.sqrt(variance)))
        for key in QUANTILE_KEYS:
            out[key].append(float((column(key) * w).sum() / total))
    out["count"] = [int(sum(s["count"][0] for s in per_episode))]
    return out


def public(stats: dict[str, Any]) -> dict[str, Any]:
    """``stats`` without the bookkeeping the aggregation needs, keys in LeRobot's order."""
    return {key: stats[key] for key in STAT_KEYS}


def _plain(value: Any) -> Any:
    """A numpy scalar as the Python number JSON and parquet write (ints stay ints)."""
    if isinstance(value, np.integer):
        return int(value)
    return float(value)
