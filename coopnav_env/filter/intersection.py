"""Covariance intersection of a particle belief with a teammate term of unknown correlation.

A teammate's measurement tells a robot where it is *relative to the teammate*;
turned into a density over the robot's pose it carries the teammate's belief, and
that belief may already hold the robot's own earlier information (the robot
fused it before, or a third robot passed it along). Multiplying such a term into
the prior counts the shared part twice, and repeating it every step counts it
again each time: the overconfidence of point-estimate fusion. Covariance
intersection (Julier and Uhlmann, 1997) fuses two estimates whose correlation is
unknown without ever being overconfident, by a weighted geometric mean of the two
densities (Chernoff fusion; Hurley, 2002):

``p_fused(x)  oc  p_prior(x) ** omega * L(x) ** (1 - omega)``, omega in [OMEGA_MIN, 1].

Fusing the same information twice gives it back unchanged (p ** omega *
p ** (1 - omega) = p), so the term may be used at every step with no re-use
bookkeeping; a term much sharper than the prior (a mover beside a stationary
teammate) is adopted almost entirely (omega small), and one much wider (a
stationary robot beside a mover whose belief came from it) changes nothing
(omega = 1).

**Choice of omega** (:func:`intersection_weight`): the one that maximises the
determinant of the fused information ``omega I_prior + (1 - omega) I_term`` (the
usual CI criterion: the smallest fused covariance). ``I_prior`` is the inverse of
the cloud's covariance; ``I_term`` is what the product update would add,
``inverse(posterior covariance) - I_prior`` from the cloud reweighted by the term
(clipped to positive semi-definite: a range-bearing term carries no information
along some directions). Information matrices need no inverse of that rank-deficient
term.

**On particles** (:func:`spread_about_mean`): ``p ** omega`` is, for a Gaussian
prior, the prior widened by ``1 / sqrt(omega)``. So each particle's offset from
the cloud's mean is scaled by that factor and the particles are then weighted by
``L ** (1 - omega)`` at their new poses: importance weights no more extreme than a
product update's. Reweighting the unmoved cloud by ``p ** (omega - 1)`` instead
would have to represent a wider density by boosting a few tail particles, and the
cloud collapses onto them. ``OMEGA_MIN`` bounds the widening (3.2x).
"""

from __future__ import annotations

import numpy as np

from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.particle_filter import weighted_pose_mean

OMEGA_MIN = 0.1
"""Smallest prior weight: the prior is widened by at most ``1 / sqrt(OMEGA_MIN)``."""

OMEGA_GRID: FloatArray = np.linspace(OMEGA_MIN, 1.0, 10)
"""Candidate prior weights (1: the teammate term changes nothing)."""

DETERMINANT_TOLERANCE = 0.05
"""Fused determinants within this fraction of the best count as equal (sampling error of a cloud's spread)."""

_JITTER = np.diag([1e-8, 1e-8, 1e-10])  # keeps a collapsed cloud's covariance invertible


def intersection_weight(
    particles: FloatArray, log_weights: FloatArray, term_log_likelihood: FloatArray, omegas: FloatArray = OMEGA_GRID
) -> FloatArray:
    """Prior weight ``omega (B,)`` of the covariance intersection of each prior with its term.

    Args:
        particles: ``(B, M, 3)`` poses ([m], [m], [rad]) drawn from the priors.
        log_weights: ``(B, M)`` normalized log weights of the priors.
        term_log_likelihood: ``(B, M)`` log of the teammate term at each particle (``-inf``: impossible).
        omegas: candidate prior weights in (0, 1].

    Returns:
        The candidate maximising the fused information's determinant; among those within
        ``DETERMINANT_TOLERANCE`` of it, the nearest to 0.5 (with equal spreads every omega
        gives the same determinant and CI is indeterminate; 0.5 treats both alike). 1 when
        no particle survives the term.

    Raises:
        ValueError: for shapes that do not match, or an omega outside (0, 1].
    """
    particles, log_weights, term, omegas = _checked(particles, log_weights, term_log_likelihood, omegas)
    prior_weights = np.exp(log_weights)
    prior_information = np.linalg.inv(_covariance(particles, prior_weights) + _JITTER)
    combined = log_weights + term
    peak = np.max(combined, axis=-1, keepdims=True)
    possible = np.isfinite(peak[:, 0])
    posterior = np.exp(combined - np.where(np.isfinite(peak), peak, 0.0))
    posterior /= np.maximum(np.sum(posterior, axis=-1, keepdims=True), 1e-300)
    posterior = np.where(possible[:, None], posterior, prior_weights)
    term_information = _positive_part(np.linalg.inv(_covariance(particles, posterior) + _JITTER) - prior_information)
    fused = omegas[:, None, None, None] * prior_information[None] + (1.0 - omegas)[:, None, None, None] * term_information[None]
    determinant = np.linalg.det(fused)  # (C, B)
    near_best = determinant >= (1.0 - DETERMINANT_TOLERANCE) * np.max(determinant, axis=0, keepdims=True)
    best = np.argmin(np.where(near_best, np.abs(omegas - 0.5)[:, None], np.inf), axis=0)
    return np.where(possible, omegas[best], 1.0)


def spread_about_mean(particles: FloatArray, weights: FloatArray, factor: FloatArray) -> FloatArray:
    """Particles ``(B, M, 3)`` moved away from their weighted mean by ``factor (B,)`` (heading wrapped).

    For a Gaussian cloud of density ``p`` and ``factor = 1 / sqrt(omega)`` the result has
    density ``p ** omega`` (normalized).
    """
    offsets = _offsets(particles, weights)
    mean = particles - offsets
    spread = mean + np.asarray(factor, dtype=np.float64)[:, None, None] * offsets
    spread[..., 2] = wrap_angle(spread[..., 2])
    return spread


def tempered(term_log_likelihood: FloatArray, omega: FloatArray) -> FloatArray:
    """``(1 - omega) * log L`` per row, ``-inf`` kept where omega < 1 and 0 where omega = 1 (never NaN)."""
    keep = (1.0 - np.asarray(omega, dtype=np.float64))[:, None]
    term = np.asarray(term_log_likelihood, dtype=np.float64)
    out = keep * np.where(np.isfinite(term), term, 0.0)
    return np.where((keep > 0) & ~np.isfinite(term), -np.inf, out)


def _checked(
    particles: FloatArray, log_weights: FloatArray, term: FloatArray, omegas: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    particles = np.asarray(particles, dtype=np.float64)
    log_weights = np.asarray(log_weights, dtype=np.float64)
    term = np.asarray(term, dtype=np.float64)
    omegas = np.asarray(omegas, dtype=np.float64)
    if particles.ndim != 3 or particles.shape[-1] != 3:
        raise ValueError(f"particles must have shape (B, M, 3), got {particles.shape}")
    if log_weights.shape != particles.shape[:2] or term.shape != particles.shape[:2]:
        raise ValueError(
            f"log_weights {log_weights.shape} and term_log_likelihood {term.shape} must match particles {particles.shape[:2]}"
        )
    if omegas.ndim != 1 or len(omegas) == 0 or np.any((omegas <= 0) | (omegas > 1)):
        raise ValueError(f"omegas must be a non-empty 1-D array in (0, 1], got {omegas!r}")
    return particles, log_weights, term, omegas


def _offsets(particles: FloatArray, weights: FloatArray) -> FloatArray:
    """Residuals ``(B, M, 3)`` from the weighted mean (circular mean and wrapped residual in heading)."""
    mean, _ = weighted_pose_mean(particles, weights)
    offsets = particles - mean[:, None, :]
    offsets[..., 2] = wrap_angle(offsets[..., 2])
    return offsets


def _covariance(particles: FloatArray, weights: FloatArray) -> FloatArray:
    return weighted_pose_mean(particles, weights)[1]


def _positive_part(matrices: FloatArray) -> FloatArray:
    """Symmetric matrices ``(B, 3, 3)`` with negative eigenvalues set to zero."""
    symmetric = 0.5 * (matrices + np.swapaxes(matrices, -1, -2))
    values, vectors = np.linalg.eigh(symmetric)
    return np.matmul(vectors * np.maximum(values, 0.0)[:, None, :], np.swapaxes(vectors, -1, -2))
