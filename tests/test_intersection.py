"""Covariance intersection of a particle prior with a teammate term (coopnav_env.filter.intersection)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from coopnav_env.filter.intersection import intersection_weight, spread_about_mean, tempered
from coopnav_env.filter.particle_filter import weighted_pose_mean

M = 20000
Term = Callable[[np.ndarray], np.ndarray]


def gaussian_cloud(std: tuple[float, float, float], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Equally weighted particles ``(1, M, 3)`` from N(0, diag(std^2)) and their log weights."""
    particles = np.random.default_rng(seed).normal(0.0, std, (1, M, 3))
    return particles, np.full((1, M), -np.log(M))


def gaussian_term(mean: tuple[float, float, float], std: tuple[float, float, float]) -> Term:
    return lambda particles: -0.5 * np.sum(((particles - np.asarray(mean)) / np.asarray(std)) ** 2, axis=-1)


def estimate(particles: np.ndarray, log_weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    weights = np.exp(log_weights - log_weights.max())
    weights /= weights.sum()
    mean, covariance = weighted_pose_mean(particles, weights)
    return mean[0], covariance[0]


def intersect(particles: np.ndarray, log_weights: np.ndarray, term: Term) -> tuple[np.ndarray, np.ndarray, float]:
    """The full CI update as the localizer runs it: choose omega, widen, temper the term at the new poses."""
    omega = intersection_weight(particles, log_weights, term(particles))
    widened = spread_about_mean(particles, np.exp(log_weights), 1.0 / np.sqrt(omega))
    mean, covariance = estimate(widened, log_weights + tempered(term(widened), omega))
    return mean, covariance, float(omega[0])


def test_the_same_information_twice_leaves_the_belief_unchanged() -> None:
    # The term is the prior itself (an echo of my own belief): a product would halve the covariance.
    std = (0.5, 0.5, 0.1)
    particles, log_weights = gaussian_cloud(std)
    term = gaussian_term((0, 0, 0), std)
    _, covariance, _ = intersect(particles, log_weights, term)
    np.testing.assert_allclose(np.diag(covariance), np.square(std), rtol=0.1)
    _, product_covariance = estimate(particles, log_weights + term(particles))
    assert np.all(np.diag(product_covariance) < 0.6 * np.square(std))  # what CI prevents


def test_a_sharp_term_is_adopted_and_a_wide_one_ignored() -> None:
    particles, log_weights = gaussian_cloud((1.0, 1.0, 0.2))
    mean, covariance, omega = intersect(particles, log_weights, gaussian_term((0.5, -0.3, 0.05), (0.15, 0.15, 0.05)))
    assert omega <= 0.2
    np.testing.assert_allclose(mean, (0.5, -0.3, 0.05), atol=0.05)
    assert 0.1 < np.sqrt(covariance[0, 0]) < 0.3  # about the term's 0.15 m, far below the prior's 1 m
    wide = gaussian_term((0.0, 0.0, 0.0), (5.0, 5.0, 1.0))
    omega_wide = intersection_weight(particles, log_weights, wide(particles))
    assert omega_wide[0] == 1.0
    np.testing.assert_array_equal(tempered(wide(particles), omega_wide), 0.0)


def test_two_independent_equal_estimates_meet_in_the_middle_without_shrinking() -> None:
    # CI does not know they are independent: the mean averages, the covariance stays (conservative).
    std = (0.4, 0.4, 0.1)
    particles, log_weights = gaussian_cloud(std)
    mean, covariance, omega = intersect(particles, log_weights, gaussian_term((0.4, 0.0, 0.0), std))
    assert omega == pytest.approx(0.5, abs=0.11)
    assert mean[0] == pytest.approx(0.2, abs=0.05)
    assert covariance[0, 0] == pytest.approx(std[0] ** 2, rel=0.2)


def test_a_term_along_one_axis_only_is_intersected_not_multiplied() -> None:
    # A range-like term informs x only: its information matrix is rank one, no inverse needed.
    particles, log_weights = gaussian_cloud((0.5, 0.5, 0.1))
    term = lambda p: -0.5 * ((p[..., 0] - 0.3) / 0.1) ** 2  # noqa: E731
    mean, covariance, omega = intersect(particles, log_weights, term)
    assert omega < 1.0
    assert np.sqrt(covariance[0, 0]) < 0.3 and mean[0] == pytest.approx(0.3, abs=0.1)
    assert np.sqrt(covariance[1, 1]) >= 0.45  # CI widens the direction the term says nothing about


def test_impossible_particles_stay_impossible_and_nothing_is_nan() -> None:
    particles, log_weights = gaussian_cloud((0.5, 0.5, 0.1))
    term = gaussian_term((0.2, 0.0, 0.0), (0.2, 0.2, 0.1))(particles)
    term[0, particles[0, :, 0] < 0] = -np.inf
    omega = intersection_weight(particles, log_weights, term)
    assert omega[0] < 1.0
    increment = tempered(term, omega)
    assert not np.isnan(increment).any() and np.all(np.isneginf(increment[0, particles[0, :, 0] < 0]))
    # A term no particle survives: omega = 1, the prior is kept as it is.
    none = np.full((1, M), -np.inf)
    omega = intersection_weight(particles, log_weights, none)
    assert omega[0] == 1.0 and np.all(tempered(none, omega) == 0.0)


def test_widening_wraps_headings_and_keeps_the_mean() -> None:
    particles, log_weights = gaussian_cloud((0.3, 0.3, 0.05))
    particles[..., 2] = np.angle(np.exp(1j * (particles[..., 2] + np.pi)))  # straddles +-pi
    widened = spread_about_mean(particles, np.exp(log_weights), np.array([2.0]))
    mean, covariance = estimate(widened, log_weights)
    assert abs(abs(mean[2]) - np.pi) < 0.01
    np.testing.assert_allclose(np.sqrt(np.diag(covariance)), (0.6, 0.6, 0.1), rtol=0.05)  # a wrap-blind spread: ~2 pi
    assert np.all(np.abs(widened[..., 2]) <= np.pi)


def test_bad_shapes_and_omegas_are_rejected() -> None:
    particles, log_weights = gaussian_cloud((0.3, 0.3, 0.05))
    with pytest.raises(ValueError, match="particles must have shape"):
        intersection_weight(particles[0], log_weights, log_weights)
    with pytest.raises(ValueError, match="must match particles"):
        intersection_weight(particles, log_weights, log_weights[:, :10])
    with pytest.raises(ValueError, match="omegas"):
        intersection_weight(particles, log_weights, log_weights, np.array([0.0, 0.5]))


def test_fusing_the_same_pair_every_step_does_not_collapse_the_belief() -> None:
    """Two stationary robots that see each other for 10 s: CI keeps robot 1's spread, the product collapses it."""
    from coopnav_env.config import FilterConfig
    from coopnav_env.filter.kinematics import BicycleModel
    from coopnav_env.filter.localization import CooperativeLocalizer
    from coopnav_env.filter.measurements import Detections

    visible = np.zeros((3, 3), dtype=bool)
    visible[1, 2] = visible[2, 1] = True
    ranges, bearings = np.zeros((3, 3)), np.zeros((3, 3))
    ranges[1, 2] = ranges[2, 1] = 5.0
    # robot 1 faces robot 0: it sees robot 0 dead ahead (bearing 0), as robot 0 sees robot 1
    detections = Detections(visible, ranges, bearings)
    spreads = {}
    for combination in ("intersection", "product"):
        config = FilterConfig(n_particles=2000, init_position_std_m=0.5, teammate_combination=combination)
        loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(0), 10.0)
        loc.reset(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, np.pi]]))
        loc.step(np.zeros((2, 2)), 0.1, detections)
        first = np.trace(loc.covariances[1][:2, :2])
        for _ in range(100):
            loc.step(np.zeros((2, 2)), 0.1, detections)
        spreads[combination] = np.trace(loc.covariances[1][:2, :2]) / first
        assert np.isfinite(loc.estimates).all()
    assert spreads["intersection"] > 0.5  # the same information, fused 100 times, counts about once
    assert spreads["product"] < 0.2  # counted 100 times
