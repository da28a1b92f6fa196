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


def _log_share(prior: np.ndarray, shifted: np.ndarray, exponent: float, total: float, buffer: np.ndarray) -> tuple[float, float]:
    # log CESS share h = log((sum p g)^2 / (total * sum p g^2)), g = exp(exponent * shifted), total = sum p, and its
    # slope dh/d(exponent) = 2 sum(p g s) / sum(p g) - 2 sum(p g^2 s) / sum(p g^2), for a Newton step. The
    # exponentials in a branch-free loop of their own (an impossible particle has p = 0, shifted = 0), which
    # vectorizes (fast_math.exp). Each sum runs in four interleaved lanes (particles m = l mod 4), added up at the end:
    # four independent chains of additions instead of one, in a fixed order whatever the vector width.
    # (-inf, nan) when every weighted g underflows.
    n_particles = prior.shape[0]
    for m in range(n_particles):
        buffer[m] = fast_math.exp(exponent * shifted[m])
    f0 = f1 = f2 = f3 = q0 = q1 = q2 = q3 = fs0 = fs1 = fs2 = fs3 = qs0 = qs1 = qs2 = qs3 = 0.0
    whole = n_particles - n_particles % 4
    for m in range(0, whole, 4):
        g0, g1, g2, g3 = buffer[m], buffer[m + 1], buffer[m + 2], buffer[m + 3]
        s0, s1, s2, s3 = shifted[m], shifted[m + 1], shifted[m + 2], shifted[m + 3]
        w0, w1, w2, w3 = prior[m] * g0, prior[m + 1] * g1, prior[m + 2] * g2, prior[m + 3] * g3
        v0, v1, v2, v3 = w0 * g0, w1 * g1, w2 * g2, w3 * g3
        f0, f1, f2, f3 = f0 + w0, f1 + w1, f2 + w2, f3 + w3
        q0, q1, q2, q3 = q0 + v0, q1 + v1, q2 + v2, q3 + v3
        fs0, fs1, fs2, fs3 = fs0 + w0 * s0, fs1 + w1 * s1, fs2 + w2 * s2, fs3 + w3 * s3
        qs0, qs1, qs2, qs3 = qs0 + v0 * s0, qs1 + v1 * s1, qs2 + v2 * s2, qs3 + v3 * s3
    for m in range(whole, n_particles):
        w0 = prior[m] * buffer[m]
        v0 = w0 * buffer[m]
        f0, q0, fs0, qs0 = f0 + w0, q0 + v0, fs0 + w0 * shifted[m], qs0 + v0 * shifted[m]
    first, second = (f0 + f1) + (f2 + f3), (q0 + q1) + (q2 + q3)
    first_slope, second_slope = (fs0 + fs1) + (fs2 + fs3), (qs0 + qs1) + (qs2 + qs3)
    if first <= 0.0 or second <= 0.0:
        return -math.inf, math.nan
    return math.log(first * first / (total * second)), 2.0 * (first_slope / first - second_slope / second)


def _prepare_row(log_weights: np.ndarray, log_likelihood: np.ndarray, prior: np.ndarray, shifted: np.ndarray) -> float:
    # The possible particles' prior weights (max 1; 0 for an impossible one) and log likelihood minus its maximum;
    # returns the prior's sum (in four lanes, as _log_share's). Branch-free loops (a NaN is refused by the
    # callers), so they vectorize.
    n_particles = log_weights.shape[0]
    best_likelihood = weight_peak = -math.inf
    for m in range(n_particles):
        best_likelihood = log_likelihood[m] if log_likelihood[m] > best_likelihood else best_likelihood
        weight_peak = log_weights[m] if log_weights[m] > weight_peak else weight_peak
    for m in range(n_particles):
        possible = (log_likelihood[m] > -math.inf) & (log_weights[m] > -math.inf)
        prior[m] = fast_math.exp(log_weights[m] - weight_peak) if possible else 0.0
        shifted[m] = log_likelihood[m] - best_likelihood if possible else 0.0
    t0 = t1 = t2 = t3 = 0.0
    whole = n_particles - n_particles % 4
    for m in range(0, whole, 4):
        t0, t1, t2, t3 = t0 + prior[m], t1 + prior[m + 1], t2 + prior[m + 2], t3 + prior[m + 3]
    for m in range(whole, n_particles):
        t0 += prior[m]
    return (t0 + t1) + (t2 + t3)


def _row_exponent(
    log_weights: np.ndarray, log_likelihood: np.ndarray, log_fraction: float, prior: np.ndarray, shifted: np.ndarray,
    buffer: np.ndarray,
) -> float:
    # One row's exponent: 1 if the full likelihood keeps the share exp(log_fraction), else the root of h = log share -
    # log_fraction in (0, 1) (h falls monotonically with the exponent). Safeguarded Newton on h: each step from the
    # latest point, inside the bracket [low, high] (h(low) >= 0 > h(high)) or else regula falsi between its ends; a
    # step shorter than the tolerance is pushed to the other side of the root by one tolerance, so the bracket closes
    # there. The lower end is returned: the bound holds. About 6 evaluations a row where regula falsi took 9.
    total = _prepare_row(log_weights, log_likelihood, prior, shifted)
    if total <= 0.0:  # no possible particle: every exponent leaves the same row, the root finder would bisect to 0
        return 0.0
    value, slope = _log_share(prior, shifted, 1.0, total, buffer)
    value -= log_fraction
    if value >= 0.0:
        return 1.0
    low, high, low_value, high_value = 0.0, 1.0, -log_fraction, value
    point, point_value = 1.0, value
    for _ in range(MAX_ITERATIONS):
        if high - low <= EXPONENT_TOLERANCE:
            break
        step = -point_value / slope if slope < 0.0 else math.nan
        if abs(step) < 0.5 * EXPONENT_TOLERANCE:
            step = EXPONENT_TOLERANCE if point_value >= 0.0 else -EXPONENT_TOLERANCE
        candidate = point + step
        if not low < candidate < high:
            candidate = (low * high_value - high * low_value) / (high_value - low_value)
            if not low < candidate < high:
                candidate = 0.5 * (low + high)
        value, slope = _log_share(prior, shifted, candidate, total, buffer)
        value -= log_fraction
        point, point_value = candidate, value
        if value >= 0.0:
            low, low_value = candidate, value
        else:
            high, high_value = candidate, value
    return low


def _exponents_rows(
    log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, min_fraction: float, out: np.ndarray
) -> None:
    # _row_exponent of each listed row into out (len(rows),).
    n_particles = log_weights.shape[1]
    prior, shifted, buffer = np.empty(n_particles), np.empty(n_particles), np.empty(n_particles)
    log_fraction = math.log(min_fraction)
    for r in range(rows.shape[0]):
        out[r] = _row_exponent(log_weights[rows[r]], log_likelihood[rows[r]], log_fraction, prior, shifted, buffer)


def _temper_rows_in_place(
    log_weights: np.ndarray, log_likelihood: np.ndarray, rows: np.ndarray, min_fraction: float,
    untempered: np.ndarray, out: np.ndarray,
) -> None:
    # temper_rows without a copy: per listed row b, the part of log_likelihood[b] that is tempered (minus untempered's
    # finite entries; untempered of zero rows: none) gets _row_exponent's exponent, then the kept part is added back.
    n_particles = log_weights.shape[1]
    prior, shifted, buffer = np.empty(n_particles), np.empty(n_particles), np.empty(n_particles)
    part = np.empty(n_particles)
    log_fraction = math.log(min_fraction)
    split = untempered.shape[0] > 0
    for r in range(rows.shape[0]):
        b = rows[r]
        row = log_likelihood[b]
        if split:
            for m in range(n_particles):
                kept = untempered[b, m] if math.isfinite(untempered[b, m]) else 0.0
                part[m] = row[m] - kept
        else:
            part[:] = row
        exponent = _row_exponent(log_weights[b], part, log_fraction, prior, shifted, buffer)
        out[r] = exponent
        for m in range(n_particles):
            scaled = part[m] * exponent if math.isfinite(row[m]) else -math.inf
            if split:
                scaled += untempered[b, m] if math.isfinite(untempered[b, m]) else 0.0
            row[m] = scaled


_exponents_kernel: Any = _exponents_rows
_temper_kernel: Any = _temper_rows_in_place
if kernels.AVAILABLE:
    import numba

    _log_share = numba.njit(cache=True, inline="always", error_model="numpy")(_log_share)
    _prepare_row = numba.njit(cache=True, inline="always", error_model="numpy")(_prepare_row)
    _row_exponent = numba.njit(cache=True, inline="always", error_model="numpy")(_row_exponent)
    _exponents_kernel = numba.njit(cache=True, error_model="numpy")(_exponents_rows)
    _temper_kernel = numba.njit(cache=True, error_model="numpy")(_temper_rows_in_place)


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
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction must be in (0, 1], got {min_fraction!r}")
    exponents = np.ones(len(rows))
    if len(rows) == 0:
        return exponents
    if log_likelihood.dtype != np.float64 or not log_likelihood.flags.c_contiguous:
        raise ValueError(f"log_likelihood must be a C-contiguous float64 array (scaled in place), got {log_likelihood.dtype}")
    split = np.empty((0, log_likelihood.shape[1])) if untempered is None else untempered
    _temper_kernel(np.ascontiguousarray(log_weights, dtype=np.float64), log_likelihood, np.asarray(rows, dtype=np.int64),
                   float(min_fraction), np.ascontiguousarray(split, dtype=np.float64), exponents)  # fmt: skip
    return exponents
