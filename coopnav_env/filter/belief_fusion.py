"""Teammate terms against a teammate's whole belief (a kernel density of its particles), and the product's re-use guard.

``teammate_fusion="belief"`` (Fox, Burgard, Kruppa and Thrun, 2000; with the
product only) uses the teammate's communicated *belief* as a density: S particles
drawn from it by weight, shrunk toward its mean by ``sqrt(1 - h^2)``, are the
centres of Gaussian kernels of covariance ``h^2 Sigma_mate`` (Musso et al.'s
bandwidth h for S draws; the shrinkage keeps the mixture's covariance equal to
the teammate's, so a leapfrogging chain of fusions does not inflate it hop after
hop), and each of my
particles x is weighted by ``(1/S) sum_s p(z | x, x'_s)``, a Monte Carlo estimate
of ``integral p(z | x, x') Bel_mate(x') dx'`` (the kernel widens each measurement's
noise as in :func:`~coopnav_env.filter.likelihood.extra_variances`). Pairing each
particle with one drawn teammate particle instead is also unbiased but leaves a
handful of matching pairs out of M in the 6-D joint space, so the cloud collapses;
the kernel mixture keeps the marginal smooth. Both directions of an observation
count (eq. 14) and share the draws.

Re-use guard (for the product; the ``consistent`` preset does not need it). A mutual
detection tells the robots their *relative* pose; it cannot shrink the error they have
in common, and once j fused n, n's belief (and, after n fused j, j's own) holds that
information. Fusing the pair at every step would count it again and again (the paper's
overconfidence). Two rules bound it: (1) Fox et al.'s rule,
``teammate_reuse_distance_m``: the ordered pair (j, n) is fused again only after the two
robots together travelled that distance by odometry (new relative drift to measure); (2)
with ``"belief"`` fusion, when j fuses n after n absorbed j's belief k times, the term
is tempered to the power ``teammate_reuse_decay ** k``: n's belief then partly echoes
j's own, so j takes only part of it (covariance-intersection style, for correlations the
filters do not track). In a mutual exchange (both fuse each other, as at a meeting of
the first strategy) k keeps growing, so all the re-fusions together weigh at most ``1 /
(1 - decay)`` full fusions (2 for 0.5); after a one-way fusion (j fused n, n did not
fuse j, as in leapfrogging) k restarts at 0. A beacon term of either robot (independent,
absolute information) resets k. A teammate that never fuses j (a stationary slave, a
propagator on beacon terms) holds nothing of j's and is fused at full weight.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.likelihood import MeasurementModel, accumulate_term_log_likelihood
from coopnav_env.filter.particle_filter import ParticleFilter, regularization_bandwidth
from coopnav_env.filter.resampling import sample_indexes

TermArrays = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], FloatArray, FloatArray]


def belief_log_likelihood(
    model: MeasurementModel,
    pf: ParticleFilter,
    estimates: FloatArray,
    covariances: FloatArray,
    terms: TermArrays,
    n_samples: int,
    tempering: FloatArray,
) -> FloatArray:
    """Teammate terms against the teammates' beliefs ``(N, M)``: ``log (1/S) sum_s p(z | x, x'_s)``.

    Each (robot, teammate) pair gets S kernel centres drawn from the teammate's
    particles (with ``pf``'s generator); row ``p * S + s`` of a virtual batch holds the
    robot's particles with centre s as anchor, so one fused likelihood call serves every
    pair and draw, and both directions of an observation multiply before the mixture sum.

    Args:
        model: the measurement model.
        pf: the team's filter (its particles, weights, generator and backend).
        estimates, covariances: ``(N, 3)`` and ``(N, 3, 3)`` the communicated beliefs' means and covariances.
        terms: ``(robots, mates, robot_observes, ranges, bearings)``, ``(K,)`` each.
        n_samples: S.
        tempering: ``(N, N)`` exponent of robot j's term on mate n (the echo decay ``decay ** k``).
    """
    robot_idx, mates, robot_observes, ranges, bearings = terms
    n = pf.n_filters
    pairs, inverse = np.unique(robot_idx * n + mates, return_inverse=True)
    inverse = inverse.ravel()
    pair_robot, pair_mate = pairs // n, pairs % n
    drawn = sample_indexes(pf.weights[pair_mate], n_samples, pf.rng)
    h2 = regularization_bandwidth(n_samples) ** 2
    mean = estimates[pair_mate][:, None, :]
    offsets = pf.particles[pair_mate[:, None], drawn] - mean
    offsets[..., 2] = wrap_angle(offsets[..., 2])
    centres = (mean + np.sqrt(1.0 - h2) * offsets).reshape(-1, 3)  # (P * S, 3)
    kernel = h2 * covariances[pair_mate]  # (P, 3, 3)
    rows = (inverse[:, None] * n_samples + np.arange(n_samples)[None, :]).ravel()  # (K * S,)
    term_of = np.repeat(np.arange(len(robot_idx)), n_samples)
    order = np.argsort(rows, kind="stable")  # a row's terms adjacent, so the kernel pairs the two directions
    rows, term_of = rows[order], term_of[order]
    virtual = np.repeat(pf.particles[pair_robot], n_samples, axis=0)  # (P * S, M, 3)
    total = accumulate_term_log_likelihood(
        model, virtual, rows, centres[rows], robot_observes[term_of], ranges[term_of], bearings[term_of],
        kernel[inverse[term_of]], backend=pf.backend,
    ).reshape(len(pairs), n_samples, -1)  # fmt: skip
    peak = np.max(total, axis=1, keepdims=True)
    mixture = peak[:, 0] + np.log(np.mean(np.exp(total - peak), axis=1))
    mixture *= tempering[pair_robot, pair_mate][:, None]
    out = np.zeros(pf.log_weights.shape)
    np.add.at(out, pair_robot, mixture)
    return out
