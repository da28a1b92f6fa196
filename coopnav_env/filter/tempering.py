"""Likelihood tempering bounded by the conditional effective sample size.

A likelihood that is sharp against the particle cloud (a sensor's own sigma, a cloud a few
decimetres wide) leaves a handful of particles with weight: the filter collapses onto them and
loses the diversity it needs for the next measurement. Inflating the likelihood's sigma for ever
avoids that but throws information away at every step, also once the cloud is narrow, and makes a
short chain near the beacon pessimistic (docs/experiments.md, rounds 6-8 and 14).

Here each update's log likelihood ``L`` of a filter is multiplied by the largest exponent
``lambda`` in [0, 1] whose conditional effective sample size (Zhou, Johansen and Aston, 2016)

    CESS(lambda) = (sum_i W_i g_i)^2 / sum_i W_i g_i^2,   g_i = exp(lambda L_i),

stays at least ``min_fraction`` (``W``: the normalized prior weights of the particles the
likelihood allows). ``lambda = 1`` whenever the full likelihood already keeps that share, so a
narrow cloud gets the exact update. ``L * lambda`` is a Gaussian likelihood with its covariance
divided by ``lambda``: information is dropped, never invented, so the filter can only become more
conservative than the exact one in that step. This is one stage of the progressive correction of
Musso, Oudjane and Le Gland (2001) with its remaining stages left to the following measurements.

Two kinds of update are exempt, by their callers: an intersection round (``ParticleFilter.update(temper=
False)``: its widening made room for the whole likelihood, and a tempered one would leave the cloud widened,
round after round) and the anchor sessions' increments (``temper_rows(untempered=...)``: a session already
counts the teammate's error once). A pair whose product was tempered links only once its exponents sum to 1
(``filter.provenance``), so the teammate's belief is multiplied in once in all.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter import fast_math, kernels
from coopnav_env.filter.kinematics import FloatArray

MAX_ITERATIONS = 100
"""Cap on the root finder's iterations per row (it typically needs 5-15)."""

EXPONENT_TOLERANCE = 1e-9
"""The exponent is bracketed to within this [-]; the lower end of the bracket is returned, so the bound holds."""


def _share(prior: np.ndarray, shifted: np.ndarray, exponent: float, total: float, buffer: np.ndarray) -> float:
    # (sum p g)^2 / (total * sum p g^2), g = exp(exponent * shifted), total = sum p: the CESS share for prior p.
    # The exponentials in a branch-free loop of their own (an impossible particle has p = 0, shifted = 0), which
    # vectorizes (fast_math.exp); the sums then in order.
    for m in range(prior.shape[0]):
        buffer[m] = fast_math.exp(exponent * shifted[m])
    first = second = 0.0
    for m in range(prior.shape[0]):
        weighted = prior[m] * buffer[m]
        first += weighted
        second += weighted * buffer[m]
    if second <= 0.0:
        return 0.0
    return first * first / (total * second)


def _prepare_row(log_weights: np.ndarray, log_likelihood: np.ndarray, prior: np.ndarray, shifted: np.ndarray) -> float:
    # The possible particles' prior weights (max 1; 0 for an impossible one) and log likelihood minus its maximum;
    # returns the prior's sum.
    n_particles = log_weights.shape[0]
    best_likelihood = weight_peak = -math.inf
    for m in range(n_particles):
        if math.isfinite(log_likelihood[m]):
            best_likelihood = max(best_likelihood, log_likelihood[m])
        weight_peak = max(weight_peak, log_weights[m])
    total = 0.0
    for m in range(n_particles):
        possible = math.isfinite(log_likelihood[m]) and math.isfinite(log_weights[m])
        prior[m] = math.exp(log_weights[m] - weight_peak) if possible else 0.0
        shifted[m] = log_likelihood[m] - best_likelihood if possible else 0.0
        total += prior[m]
    return total


def _exponents_rows(
    log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, min_fraction: float, out: np.ndarray
) -> None:
    # Per listed row: 1 if the full likelihood keeps min_fraction, else the root of share - min_fraction in (0, 1)
    # by regula falsi with the Illinois modification (the share falls monotonically with the exponent).
    n_particles = log_weights.shape[1]
    prior = np.empty(n_particles)
    shifted = np.empty(n_particles)
    buffer = np.empty(n_particles)
    for r in range(rows.shape[0]):
        b = rows[r]
        total = _prepare_row(log_weights[b], log_likelihood[b], prior, shifted)
        high_value = _share(prior, shifted, 1.0, total, buffer) - min_fraction
        if high_value >= 0.0:
            out[r] = 1.0
            continue
        low, high, low_value = 0.0, 1.0, 1.0 - min_fraction
        side = 0
        for _ in range(MAX_ITERATIONS):
            if high - low <= EXPONENT_TOLERANCE:
                break
            middle = (low * high_value - high * low_value) / (high_value - low_value)
            if not low < middle < high:
                middle = 0.5 * (low + high)
            value = _share(prior, shifted, middle, total, buffer) - min_fraction
            if value >= 0.0:
                low, low_value = middle, value
                if side == 1:
                    high_value *= 0.5
                side = 1
            else:
                high, high_value = middle, value
                if side == -1:
                    low_value *= 0.5
                side = -1
        out[r] = low


_exponents_kernel: Any = _exponents_rows
if kernels.AVAILABLE:
    import numba

    _share = numba.njit(cache=True, inline="always", error_model="numpy")(_share)
    _prepare_row = numba.njit(cache=True, inline="always", error_model="numpy")(_prepare_row)
    _exponents_kernel = numba.njit(cache=True, error_model="numpy")(_exponents_rows)


def conditional_ess_fraction(log_weights: FloatArray, log_likelihood: FloatArray, exponents: FloatArray) -> FloatArray:
    """The conditional ESS share ``CESS / M`` in [0, 1] of each row at ``exponents (R,)``.

    Args:
        log_weights: ``(R, M)`` prior log weights (normalized or not).
        log_likelihood: ``(R, M)``; ``-inf`` marks an impossible particle (left out of both sums).
        exponents: ``(R,)`` tempering exponents.

    Returns:
        ``(R,)``: 1 when the tempered likelihood is flat over the possible particles, ``1/K`` when
        one particle of ``K`` equally weighted ones takes all the weight, 0 when none is possible.
    """
    possible = np.isfinite(log_likelihood) & np.isfinite(log_weights)
    shifted = np.where(possible, log_likelihood, -np.inf)
    shifted = np.where(possible, shifted - shifted.max(axis=1, keepdims=True), 0.0)
    prior = np.where(possible, np.exp(log_weights - log_weights.max(axis=1, keepdims=True)), 0.0)
    tempered = np.exp(exponents[:, None] * shifted)
    first, second = np.sum(prior * tempered, axis=1), np.sum(prior * tempered**2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(second > 0, first**2 / (prior.sum(axis=1) * second), 0.0)


def tempering_exponents(log_weights: FloatArray, log_likelihood: FloatArray, min_fraction: float) -> FloatArray:
    """The largest exponent in [0, 1] of each row whose ``CESS / M`` share stays >= ``min_fraction``.

    Args:
        log_weights: ``(R, M)`` prior log weights.
        log_likelihood: ``(R, M)`` finite or ``-inf``, no NaN.
        min_fraction: in (0, 1].

    Returns:
        ``(R,)`` exponents; 1 where the full likelihood keeps the share, else the lower end of a bracket
        narrower than :data:`EXPONENT_TOLERANCE` around the root (the share falls as the exponent grows).
    """
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction must be in (0, 1], got {min_fraction!r}")
    log_weights = np.ascontiguousarray(log_weights, dtype=np.float64)
    log_likelihood = np.ascontiguousarray(log_likelihood, dtype=np.float64)
    exponents = np.empty(len(log_weights))
    _exponents_kernel(log_weights, log_likelihood, np.arange(len(log_weights)), float(min_fraction), exponents)
    return exponents


def temper_rows(
    log_weights: FloatArray, log_likelihood: FloatArray, rows: NDArray[np.int64], min_fraction: float,
    untempered: FloatArray | None = None,
) -> FloatArray:
    """Scale ``log_likelihood[rows]`` in place by each row's :func:`tempering_exponents`; returns them ``(len(rows),)``.

    ``untempered`` (same shape, or None): a part of ``log_likelihood`` that keeps its full weight (the anchor
    sessions' increments): the exponent is found for, and applied to, the rest only. Impossible particles
    (``-inf``) stay impossible: an exponent of 0 keeps only what the likelihood rules out.
    """
    if len(rows) == 0:
        return np.ones(0)
    chosen = log_likelihood[rows]
    kept = None if untempered is None else np.where(np.isfinite(untempered[rows]), untempered[rows], 0.0)
    tempered_part = chosen if kept is None else chosen - kept
    exponents = tempering_exponents(log_weights[rows], tempered_part, min_fraction)
    possible = np.isfinite(chosen)
    scaled = np.multiply(tempered_part, exponents[:, None], out=np.full_like(chosen, -np.inf), where=possible)
    log_likelihood[rows] = scaled if kept is None else scaled + kept
    return exponents
