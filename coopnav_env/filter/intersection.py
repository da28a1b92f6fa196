"""Split covariance intersection of a particle belief with a teammate term of partly unknown correlation.

A teammate's range-bearing measurement tells a robot where it is *relative to the
teammate*. Its error has two parts. The measurement noise is new at every step
and independent of everything. The teammate's own error is not: the teammate's
belief may already hold the robot's earlier information (the robot fused it
before, or a third robot passed it along), and while the teammate stands still
its error is the same at every step. Multiplying the term in as independent
counts that shared error once per step: the overconfidence of point-estimate
fusion. Covariance intersection (Julier and Uhlmann, 1997) is consistent for any
correlation but would also discount the independent measurement noise, so a
robot beside a stationary teammate could never average its measurements over
time. *Split* covariance intersection (Julier and Uhlmann, 2001; Li and
Nashashibi, 2013) discounts only the parts that may be correlated: the prior
(all of it, since which part came from the teammate is unknown) and the
teammate's covariance, never the measurement noise. For a weight omega in
(0, 1]:

- the prior's covariance is divided by omega;
- the term's noise is ``R + C / (1 - omega)``, with ``R`` the measurement noise and
  ``C`` the teammate's covariance projected into range and bearing
  (:func:`~coopnav_env.filter.likelihood.extra_variances`);

and omega maximises the determinant of the fused information (the usual CI
criterion: the smallest fused covariance), :func:`split_intersection_weight`,
from the linearized measurement at the prior mean. omega = 1 leaves the prior as
it is (a term wider than the prior: a stationary robot beside a mover whose
belief came from it); small omega adopts the term (a mover beside a stationary,
well-localized teammate), while repeated measurements still average their noise.

**On particles** (:func:`spread_about_mean`): dividing a Gaussian prior's
covariance by omega is moving each particle's offset from the cloud's mean by
``1 / sqrt(omega)``; the particles are then weighted by the term with the
inflated teammate covariance, at their new poses. Importance weights stay those
of an ordinary product update, which a reweighting of the unmoved cloud towards a
wider density could not achieve. ``OMEGA_GRID`` starts at 0.1 (3.2x widening).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.likelihood import extra_variances, range_bearing_jacobian
from coopnav_env.filter.particle_filter import weighted_pose_mean

OMEGA_GRID: FloatArray = np.linspace(0.1, 1.0, 10)
"""Candidate prior weights (1: the teammate term changes nothing)."""

DETERMINANT_TOLERANCE = 0.02
"""Fused determinants within this fraction of the best count as equal; the largest such omega wins (least widening)."""

_JITTER = np.diag([1e-8, 1e-8, 1e-10])  # keeps a collapsed cloud's covariance invertible


def split_intersection_weight(
    prior_covariance: FloatArray,
    jacobians: FloatArray,
    term_rows: NDArray[np.int64],
    measurement_variance: FloatArray,
    teammate_variance: FloatArray,
    omegas: FloatArray = OMEGA_GRID,
) -> FloatArray:
    """Prior weight ``omega (B,)`` of the split covariance intersection of each prior with its terms.

    Args:
        prior_covariance: ``(B, 3, 3)`` covariances of the priors ([m], [m], [rad]).
        jacobians: ``(K, 2, 3)`` range and bearing of each term differentiated by the robot's pose.
        term_rows: ``(K,)`` which prior each term belongs to.
        measurement_variance: ``(K, 2)`` range [m^2] and bearing [rad^2] noise: independent.
        teammate_variance: ``(K, 2)`` the teammate's covariance projected likewise: maybe correlated.
        omegas: candidate prior weights in (0, 1].

    Returns:
        For each prior, the candidate maximising ``det(omega P^-1 + sum_k J_k^T (R_k + C_k / (1 - omega))^-1 J_k)``;
        among those within ``DETERMINANT_TOLERANCE`` of the best, the largest (the least widening).

    Raises:
        ValueError: for shapes that do not match, or an omega outside (0, 1].
    """
    prior_covariance = np.asarray(prior_covariance, dtype=np.float64)
    jacobians = np.asarray(jacobians, dtype=np.float64)
    term_rows = np.asarray(term_rows, dtype=np.int64)
    measurement_variance = np.asarray(measurement_variance, dtype=np.float64)
    teammate_variance = np.asarray(teammate_variance, dtype=np.float64)
    omegas = np.asarray(omegas, dtype=np.float64)
    n_priors, n_terms = len(prior_covariance), len(jacobians)
    if prior_covariance.shape != (n_priors, 3, 3) or jacobians.shape != (n_terms, 2, 3):
        raise ValueError(
            f"need prior_covariance (B, 3, 3) and jacobians (K, 2, 3), got {prior_covariance.shape}, {jacobians.shape}"
        )
    if term_rows.shape != (n_terms,) or measurement_variance.shape != (n_terms, 2) or teammate_variance.shape != (n_terms, 2):
        raise ValueError("term_rows (K,), measurement_variance (K, 2) and teammate_variance (K, 2) must match the jacobians")
    if n_terms and (term_rows.min() < 0 or term_rows.max() >= n_priors):
        raise ValueError(f"term_rows must index the {n_priors} priors, got {term_rows!r}")
    if omegas.ndim != 1 or len(omegas) == 0 or np.any((omegas <= 0) | (omegas > 1)):
        raise ValueError(f"omegas must be a non-empty 1-D array in (0, 1], got {omegas!r}")
    prior_information = np.linalg.inv(prior_covariance + _JITTER)
    with np.errstate(divide="ignore"):
        inflation = np.where(omegas < 1.0, 1.0 / (1.0 - omegas), np.inf)  # (C,)
    # (C, K, 2): noise of each term at each candidate; an infinite teammate part carries no information.
    shared = teammate_variance[None] * inflation[:, None, None]
    variance = measurement_variance[None] + np.where(teammate_variance[None] > 0, shared, 0.0)
    precision = 1.0 / variance
    # (C, K, 3, 3): J^T diag(precision) J per term and candidate, (J_ai p_a) J_aj summed over a in order.
    weighted = jacobians[None, :, :, :, None] * precision[:, :, :, None, None]
    products = weighted * jacobians[None, :, :, None, :]
    per_term = products[:, :, 0] + products[:, :, 1]
    # Each prior's terms summed into it (a scatter: a one-hot product over all B x K pairs cost ~20x more).
    by_prior = np.zeros((n_priors, len(omegas), 3, 3))
    np.add.at(by_prior, term_rows, per_term.transpose(1, 0, 2, 3))
    term_information = by_prior.transpose(1, 0, 2, 3)
    fused = omegas[:, None, None, None] * prior_information[None] + term_information
    determinant = np.linalg.det(fused)  # (C, B)
    near_best = determinant >= (1.0 - DETERMINANT_TOLERANCE) * np.max(determinant, axis=0, keepdims=True)
    best = len(omegas) - 1 - np.argmax(near_best[::-1], axis=0)  # the largest near-best omega
    return omegas[best]


def spread_about_mean(particles: FloatArray, mean: FloatArray, factor: FloatArray) -> FloatArray:
    """Particles ``(B, M, 3)`` moved away from their weighted ``mean (B, 3)`` by ``factor (B,)`` (heading wrapped).

    ``mean`` is the clouds' :func:`~coopnav_env.filter.particle_filter.weighted_pose_mean`, which
    the caller has already computed. For a Gaussian cloud of covariance ``P`` the result has
    covariance ``factor^2 P`` (``factor = 1 / sqrt(omega)``: the prior term of split CI).
    """
    offsets = particles - mean[:, None, :]
    offsets[..., 2] = wrap_angle(offsets[..., 2])
    spread = mean[:, None, :] + np.asarray(factor, dtype=np.float64)[:, None, None] * offsets
    spread[..., 2] = wrap_angle(spread[..., 2])
    return spread


def widen_for_round(
    particles: FloatArray,
    weights: FloatArray,
    rows: NDArray[np.int64],
    term_rows: NDArray[np.int64],
    anchors: FloatArray,
    robot_observes: NDArray[np.bool_],
    ranges: FloatArray,
    covariances: FloatArray,
    measurement_variance: FloatArray,
    second_order: bool = False,
) -> tuple[NDArray[np.bool_], FloatArray]:
    """The prior side of one split-intersection round: omega per row, and the rows with omega < 1 widened in place.

    Args:
        particles: ``(B, M, 3)`` every filter's particles (rows ``rows`` are widened in place).
        weights: ``(R, M)`` the weights of ``rows (R,)``, the distinct rows the round updates.
        term_rows: ``(K,)`` each term's index into ``rows``.
        anchors, robot_observes, ranges, covariances: the round's terms ``(K, ...)`` (teammate
            covariances already counted per pair, see ``CooperativeLocalizer._anchor_poses``).
        measurement_variance: ``(2,)`` range [m^2] and bearing [rad^2] noise.
        second_order: the terms' bearings carry the curvature term of their anchors' covariances
            (:func:`~coopnav_env.filter.likelihood.bearing_curvature_variance`).

    Returns:
        ``used (K,)``, the terms whose row was widened (omega < 1), and their covariances
        inflated by ``1 / (1 - omega)``, the term side the caller multiplies in.
    """
    mean, prior_covariance = weighted_pose_mean(particles[rows], weights)
    range_var, bearing_var = extra_variances(len(anchors), robot_observes, ranges, covariances, second_order=second_order)
    measurement_var = np.tile(measurement_variance, (len(anchors), 1))
    jacobians = range_bearing_jacobian(mean[term_rows], anchors, robot_observes)
    teammate_var = np.stack([range_var, bearing_var], axis=1)
    omegas = split_intersection_weight(prior_covariance, jacobians, term_rows, measurement_var, teammate_var)
    moved = omegas < 1.0
    if moved.any():
        widened = rows[moved]
        particles[widened] = spread_about_mean(particles[widened], mean[moved], 1.0 / np.sqrt(omegas[moved]))
    used = moved[term_rows]
    inflation = 1.0 / (1.0 - omegas[term_rows[used]])
    return used, covariances[used] * inflation[:, None, None]
