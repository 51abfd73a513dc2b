"""Importance weights and resampling for particle sets: normalized log weights, Kish's
effective sample size, systematic resampling (filterpy's scheme, vectorized and robust to
weights that do not sum to 1)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


def normalize_log_weights(log_w: ArrayLike) -> F64:
    """Log weights shifted so that their exponentials sum to 1 (NaN -> -inf)."""
    lw = np.nan_to_num(np.asarray(log_w, np.float64), nan=-np.inf, posinf=-np.inf)
    m = float(np.max(lw))
    if not np.isfinite(m):
        return np.full(lw.shape, -np.log(len(lw)))
    return lw - (m + np.log(np.sum(np.exp(lw - m))))


def effective_sample_size(log_w: ArrayLike) -> float:
    """Kish's ESS ``1 / sum(w^2)`` of normalized log weights."""
    w = np.exp(normalize_log_weights(log_w))
    return float(1.0 / np.sum(w * w))


def systematic_indices(weights: ArrayLike, offset: float) -> NDArray[np.intp]:
    """filterpy's ``systematic_resample`` with its random offset in [0, 1) given:
    positions ``(offset + arange(N)) / N`` searched in the cumulative sum of the
    weights. The weights are normalized (negative or non-finite ones count as 0, all-zero
    becomes uniform) and the cumulative sum is pinned to exactly 1, so unlike filterpy it
    never raises IndexError on weights that do not sum to 1. Vectorized (filterpy loops in
    Python: 3 ms for 10,000 particles)."""
    w = np.asarray(weights, np.float64).reshape(-1)
    n = len(w)
    w = np.where(np.isfinite(w) & (w > 0), w, 0.0)
    total = float(w.sum())
    if not total > 0 or not np.isfinite(total):
        w, total = np.ones(n), float(n)
    cumulative = np.cumsum(w / total)
    cumulative[-1] = 1.0
    positions = (offset + np.arange(n)) / n
    return np.minimum(np.searchsorted(cumulative, positions, side="right"), n - 1)


def systematic_resample(weights: ArrayLike, rng: np.random.Generator) -> NDArray[np.intp]:
    """Systematic resampling indices ``[N]``, the random offset drawn from ``rng``."""
    return systematic_indices(weights, float(rng.random()))
