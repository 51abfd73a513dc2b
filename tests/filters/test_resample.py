# ruff: noqa: NPY002  (the global RNG is touched only to compare with filterpy, then restored)
from __future__ import annotations

import numpy as np
import pytest
from filterpy.monte_carlo import systematic_resample as filterpy_systematic

from filters.resample import (
    effective_sample_size,
    normalize_log_weights,
    systematic_indices,
    systematic_resample,
)


@pytest.mark.parametrize(
    "weights",
    [
        np.full(1000, 0.999 / 1000),  # sums to slightly less than 1: filterpy raises
        np.full(1000, 1.001 / 1000),
        np.random.default_rng(0).random(1000) * 37.0,  # unnormalized
        np.r_[np.zeros(999), 1e-300],
        np.zeros(10),  # nothing: uniform
        np.array([np.nan, 1.0, np.inf, -2.0, 3.0]),
    ],
)
def test_never_raises_and_returns_valid_indices(weights: np.ndarray) -> None:
    idx = systematic_resample(weights, np.random.default_rng(1))
    assert idx.shape == weights.shape and idx.min() >= 0 and idx.max() < len(weights)
    w = np.where(np.isfinite(weights) & (weights > 0), weights, 0.0)
    if w.sum() > 0:
        assert np.all(w[idx] > 0)  # never picks a zero-weight particle


def test_filterpy_itself_raises_where_the_wrapper_does_not() -> None:
    w = np.full(1000, 0.999 / 1000)
    state = np.random.get_state()
    try:
        np.random.seed(3)
        with pytest.raises(IndexError):
            filterpy_systematic(w)
    finally:
        np.random.set_state(state)


def test_equals_filterpys_systematic_resample_for_the_same_offset() -> None:
    rng = np.random.default_rng(2)
    w = rng.random(500) ** 4
    w /= w.sum()
    state = np.random.get_state()  # filterpy draws its offset from the global RNG
    try:
        np.random.seed(7)
        want = filterpy_systematic(w)
        np.random.seed(7)
        offset = float(np.random.random())
    finally:
        np.random.set_state(state)
    np.testing.assert_array_equal(systematic_indices(w, offset), want)


def test_reproducible_under_a_seed_and_low_variance() -> None:
    w = np.random.default_rng(4).random(2000)
    a = systematic_resample(w, np.random.default_rng(9))
    b = systematic_resample(w, np.random.default_rng(9))
    c = systematic_resample(w, np.random.default_rng(10))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # systematic: every particle is copied floor(N w) or ceil(N w) times
    counts = np.bincount(a, minlength=len(w))
    expected = len(w) * w / w.sum()
    assert np.all(counts >= np.floor(expected) - 1e-9) and np.all(counts <= np.ceil(expected))


def test_global_rng_is_not_used() -> None:
    state = np.random.get_state()
    systematic_resample(np.ones(100), np.random.default_rng(0))
    after = np.random.get_state()
    np.testing.assert_equal(after, state)


def test_log_weight_helpers() -> None:
    lw = normalize_log_weights([0.0, np.log(3.0), np.nan, -np.inf])
    np.testing.assert_allclose(np.exp(lw), [0.25, 0.75, 0.0, 0.0])
    assert effective_sample_size(np.zeros(100)) == pytest.approx(100.0)
    assert effective_sample_size([0.0, -1e9, -1e9]) == pytest.approx(1.0)
