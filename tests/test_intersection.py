"""Split covariance intersection of a particle prior with teammate terms (coopnav_env.filter.intersection)."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.filter.intersection import OMEGA_GRID, split_intersection_weight, spread_about_mean
from coopnav_env.filter.likelihood import range_bearing_jacobian, simulated_range_bearing
from coopnav_env.filter.particle_filter import weighted_pose_mean

ROBOT = np.array([[0.0, 0.0, 0.3]])
ANCHOR = np.array([[4.0, 1.0, 2.0]])


Std3 = tuple[float, float, float]
Std2 = tuple[float, float]


def omega(prior_std: Std3, measurement_std: Std2, teammate_std: Std2) -> float:
    """Split-CI weight for one prior and the two directions of one observation."""
    observes = np.array([True, False])
    jacobians = range_bearing_jacobian(np.repeat(ROBOT, 2, axis=0), np.repeat(ANCHOR, 2, axis=0), observes)
    return float(split_intersection_weight(
        np.diag(np.square(prior_std))[None], jacobians, np.zeros(2, dtype=np.int64),
        np.tile(np.square(measurement_std), (2, 1)), np.tile(np.square(teammate_std), (2, 1)),
    )[0])


@pytest.mark.parametrize("robot_observes", [True, False])
def test_range_bearing_jacobian_matches_finite_differences(robot_observes: bool) -> None:
    observes = np.array([robot_observes])
    jacobian = range_bearing_jacobian(ROBOT, ANCHOR, observes)[0]
    step = 1e-6
    for axis in range(3):
        shifted = ROBOT.copy()
        shifted[0, axis] += step
        up = np.array(simulated_range_bearing(shifted[:, None, :], ANCHOR, observes))[:, 0, 0]
        down = np.array(simulated_range_bearing(ROBOT[:, None, :], ANCHOR, observes))[:, 0, 0]
        np.testing.assert_allclose(jacobian[:, axis], (up - down) / step, atol=1e-5)


def test_a_sharp_term_is_adopted_a_wide_one_ignored() -> None:
    # A mover that drifted (1 m) beside a well-localized teammate: the prior is discounted.
    assert omega((1.0, 1.0, 0.3), (0.1, 0.03), (0.1, 0.02)) <= 0.3
    # A stationary robot beside a mover whose belief is far wider: nothing to gain, the prior stays.
    assert omega((0.1, 0.1, 0.02), (0.1, 0.03), (2.0, 0.5)) == 1.0


def test_with_nothing_correlated_it_is_the_product() -> None:
    # A teammate of exactly known pose: only independent measurement noise, which split CI never discounts.
    assert omega((0.5, 0.5, 0.1), (0.1, 0.03), (0.0, 0.0)) == 1.0  # omega = 1 and R at full strength = product


def test_omega_is_one_of_the_candidates_and_bad_input_is_rejected() -> None:
    assert omega((0.5, 0.5, 0.1), (0.15, 0.06), (0.3, 0.05)) in OMEGA_GRID
    jacobians = range_bearing_jacobian(ROBOT, ANCHOR, np.array([True]))
    rows, variance = np.zeros(1, dtype=np.int64), np.ones((1, 2))
    prior = np.eye(3)[None]
    with pytest.raises(ValueError, match="jacobians"):
        split_intersection_weight(prior, jacobians[0], rows, variance, variance)
    with pytest.raises(ValueError, match="must match"):
        split_intersection_weight(prior, jacobians, rows, variance[:, :1], variance)
    with pytest.raises(ValueError, match="index the 1 priors"):
        split_intersection_weight(prior, jacobians, rows + 1, variance, variance)
    with pytest.raises(ValueError, match="omegas"):
        split_intersection_weight(prior, jacobians, rows, variance, variance, np.array([0.0, 0.5]))


def test_widening_wraps_headings_and_keeps_the_mean() -> None:
    particles = np.random.default_rng(0).normal(0.0, (0.3, 0.3, 0.05), (1, 20000, 3))
    particles[..., 2] = np.angle(np.exp(1j * (particles[..., 2] + np.pi)))  # straddles +-pi
    weights = np.full((1, 20000), 1 / 20000)
    widened = spread_about_mean(particles, weighted_pose_mean(particles, weights)[0], np.array([2.0]))
    mean, covariance = weighted_pose_mean(widened, weights)
    assert abs(abs(mean[0, 2]) - np.pi) < 0.01
    np.testing.assert_allclose(np.sqrt(np.diag(covariance[0])), (0.6, 0.6, 0.1), rtol=0.05)  # a wrap-blind spread: ~2 pi
    assert np.all(np.abs(widened[..., 2]) <= np.pi)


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
