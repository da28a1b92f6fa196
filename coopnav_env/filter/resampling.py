"""Resampling of batched particle weights (paper eq. 2-3): pure functions ``weights (B, M) -> indexes (B, M)``.

Normalized log weights and the effective sample size that decides when to resample
(below a threshold; the paper's text says "greater than", a typo) live here too.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter import resample_kernels
from coopnav_env.filter.kinematics import FloatArray

IntArray = NDArray[np.int64]


def _cumulative(weights: FloatArray) -> FloatArray:
    cumulative = np.cumsum(weights, axis=-1)
    # Rounding can leave the last entry just below 1 and a draw of 0.99999 with no index.
    cumulative[..., -1] = 1.0
    return cumulative


def _search_rows(cumulative: FloatArray, positions: FloatArray) -> IntArray:
    """Row-wise ``searchsorted`` in one call: shift row b by b so rows do not overlap."""
    n_rows, m = cumulative.shape
    offsets = np.arange(n_rows, dtype=np.float64)[:, None]
    flat = np.searchsorted((cumulative + offsets).ravel(), (positions + offsets).ravel(), side="right")
    indexes = flat.reshape(n_rows, -1) - (np.arange(n_rows) * m)[:, None]
    return np.minimum(indexes, m - 1).astype(np.int64)


def systematic_resample(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """Low-variance resampling: one uniform offset per row, M evenly spaced pointers."""
    weights = np.atleast_2d(weights)
    n_rows, m = weights.shape
    positions = (np.arange(m)[None, :] + rng.random((n_rows, 1))) / m
    return _search_rows(_cumulative(weights), positions)


def stratified_resample(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform draw in each of the M strata of [0, 1)."""
    weights = np.atleast_2d(weights)
    n_rows, m = weights.shape
    positions = (np.arange(m)[None, :] + rng.random((n_rows, m))) / m
    return _search_rows(_cumulative(weights), positions)


def multinomial_resample(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """M independent draws from the weights (highest variance; for reference)."""
    weights = np.atleast_2d(weights)
    n_rows, m = weights.shape
    positions = np.sort(rng.random((n_rows, m)), axis=1)
    return _search_rows(_cumulative(weights), positions)


def sample_indexes(weights: FloatArray, count: int, rng: np.random.Generator) -> IntArray:
    """``count`` independent draws per row of ``weights (B, M)``, by weight: indexes ``(B, count)``."""
    weights = np.atleast_2d(weights)
    return _search_rows(_cumulative(weights), rng.random((weights.shape[0], count)))


RESAMPLERS: dict[str, Callable[[FloatArray, np.random.Generator], IntArray]] = {
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "multinomial": multinomial_resample,
}


def effective_sample_size(weights: FloatArray) -> FloatArray:
    """ESS by paper eq. 2-3: ``M / (1 + cv^2)``, ``cv^2 = (1/M) sum (M w_i - 1)^2``.

    For normalized weights this equals ``1 / sum(w_i^2)``: M for equal weights, 1
    when one particle carries all the weight.
    """
    weights = np.asarray(weights, dtype=np.float64)
    if resample_kernels.AVAILABLE and weights.ndim == 2 and weights.shape[1] > 0:  # one pass, no (B, M) temporaries
        ess = np.empty(weights.shape[0])
        resample_kernels.ess_rows(np.ascontiguousarray(weights), ess)
        return ess
    m = weights.shape[-1]
    spread = np.multiply(weights, m)  # (m w - 1)^2 in one buffer: the same operations as the expression
    spread -= 1.0
    np.square(spread, out=spread)
    cv2 = np.mean(spread, axis=-1)
    return m / (1.0 + cv2)


def normalize_log_weights(log_weights: FloatArray) -> FloatArray:
    """Shift rows so that ``sum(exp(row)) == 1`` (log-sum-exp, overflow free)."""
    peak = np.max(log_weights, axis=-1, keepdims=True)
    shifted = log_weights - peak
    return shifted - np.log(np.sum(np.exp(shifted), axis=-1, keepdims=True))
