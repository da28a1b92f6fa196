"""The measurement models and the simulated measurements of eq. 9-14, 22-23 on hand cases."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.filter.likelihood import (
    MeasurementModel,
    accumulate_term_log_likelihood,
    bearing_curvature_variance,
    extra_variances,
    simulated_range_bearing,
    term_log_likelihood,
)


def test_robot_observing_an_anchor_uses_the_particle_frame() -> None:
    # Particle at the origin facing +y; anchor at (3, 4): range 5, bearing atan2(4, 3) - pi/2.
    particles = np.array([[[0.0, 0.0, np.pi / 2]]])
    ranges, bearings = simulated_range_bearing(particles, np.array([[3.0, 4.0, 0.0]]), np.array([True]))
    assert ranges[0, 0] == pytest.approx(5.0)
    assert bearings[0, 0] == pytest.approx(np.arctan2(4, 3) - np.pi / 2)


def test_anchor_observing_the_robot_uses_the_anchor_frame() -> None:
    # Anchor (teammate estimate) at (3, 4) facing -x sees the particle at the origin straight at -36.87 deg.
    particles = np.array([[[0.0, 0.0, 1.234]]])
    anchors = np.array([[3.0, 4.0, np.pi]])
    ranges, bearings = simulated_range_bearing(particles, anchors, np.array([False]))
    assert ranges[0, 0] == pytest.approx(5.0)
    direction_to_particle = np.arctan2(-4.0, -3.0)
    assert bearings[0, 0] == pytest.approx(direction_to_particle - np.pi + 2 * np.pi)


def test_paper_likelihood_on_a_hand_computed_case() -> None:
    # Eq. 11-13: w = eta / (kappa_rho |d_rho|) / (kappa_phi |d_phi|) = 2 / (0.5 * 0.2) / (4 * 0.05) = 100
    model = MeasurementModel(kind="paper", kappa_range=0.5, kappa_bearing=4.0, eta=2.0)
    log_w = model.log_likelihood(np.array([0.2]), np.array([-0.05]))
    assert np.exp(log_w[0]) == pytest.approx(100.0)


def test_paper_likelihood_division_is_guarded() -> None:
    model = MeasurementModel(kind="paper", min_error_range_m=0.01, min_error_bearing_rad=0.005)
    log_w = model.log_likelihood(np.array([0.0]), np.array([0.0]))
    assert np.isfinite(log_w[0])
    assert np.exp(log_w[0]) == pytest.approx(1 / (0.01 * 0.005))


def test_gaussian_likelihood_is_the_normal_density() -> None:
    model = MeasurementModel(range_sigma_m=0.5, bearing_sigma_rad=0.1)
    log_w = model.log_likelihood(np.array([0.5]), np.array([0.1]))
    expected = np.log(np.exp(-0.5) / (np.sqrt(2 * np.pi) * 0.5)) + np.log(np.exp(-0.5) / (np.sqrt(2 * np.pi) * 0.1))
    assert log_w[0] == pytest.approx(expected)


def test_outlier_mixture_bounds_the_penalty_of_a_wild_range() -> None:
    plain = MeasurementModel(range_sigma_m=0.1)
    robust = MeasurementModel(range_sigma_m=0.1, outlier_probability=0.05, outlier_range_max_m=10.0)
    wild = np.array([5.0])
    assert plain.log_likelihood(wild, np.array([0.0]))[0] < -1000
    assert robust.log_likelihood(wild, np.array([0.0]))[0] == pytest.approx(np.log(0.05 / (10.0 * 2 * np.pi)), rel=1e-6)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_bearing_errors_are_wrapped(backend: str) -> None:
    # A measured bearing of +178 deg against a simulated -180 deg is a -2 deg error, not 358 deg.
    particles = np.array([[[0.0, 0.0, 0.0]]])
    anchors = np.array([[-1.0, -1e-9, 0.0]])  # straight behind: simulated bearing ~ -pi
    model = MeasurementModel(bearing_sigma_rad=0.1)
    measured = np.pi - 0.0349
    ll = accumulate_term_log_likelihood(
        model, particles, np.array([0]), anchors, np.array([True]), np.array([1.0]), np.array([measured]), backend=backend
    )
    expected = model.log_likelihood(np.array([0.0]), np.array([-0.0349]))[0]
    assert ll[0, 0] == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("kind", ["gaussian", "paper"])
@pytest.mark.parametrize("with_covariance", [False, True])
@pytest.mark.parametrize("with_extra_range_var", [False, True])
@pytest.mark.parametrize("per_particle", [False, True])
def test_numba_kernel_matches_numpy_terms(
    kind: str, with_covariance: bool, with_extra_range_var: bool, per_particle: bool
) -> None:
    rng = np.random.default_rng(0)
    particles = rng.normal(0, 3, (3, 100, 3))
    robot_index = np.array([0, 0, 2, 1, 2])
    anchors = rng.normal(0, 3, (5, 100, 3) if per_particle else (5, 3))
    anchors[1] = anchors[0]  # two directions of one observation: the kernel pairs them
    observes = np.array([True, False, True, False, False])
    measured_range = rng.uniform(0.5, 6, 5)
    measured_bearing = rng.uniform(-np.pi, np.pi, 5)
    covariance = np.stack([np.diag(rng.uniform(0.01, 0.2, 3)) for _ in range(5)]) if with_covariance else None
    model = MeasurementModel(kind=kind, outlier_probability=0.02)
    extra = rng.uniform(0.0, 0.05, 5) if with_extra_range_var else None
    args = (model, particles, robot_index, anchors, observes, measured_range, measured_bearing, covariance)
    np.testing.assert_allclose(
        accumulate_term_log_likelihood(*args, backend="numba", extra_range_var=extra),
        accumulate_term_log_likelihood(*args, backend="numpy", extra_range_var=extra),
        atol=1e-9,
    )


def test_teammate_covariance_widens_the_likelihood() -> None:
    particles = np.array([[[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]])
    anchors = np.array([[2.0, 0.0, np.pi]])
    args = (MeasurementModel(), particles, anchors, np.array([True]), np.array([2.0]), np.array([0.0]))
    sharp = term_log_likelihood(*args)
    wide = term_log_likelihood(*args, anchor_covariance=np.diag([1.0, 1.0, 0.1])[None])
    assert (sharp[0, 0] - sharp[0, 1]) > (wide[0, 0] - wide[0, 1]) > 0


def test_extra_range_variance_widens_range_only() -> None:
    particles = np.array([[[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]]])
    args = (MeasurementModel(), particles, np.array([[2.0, 0.0, np.pi]]), np.array([True]), np.array([2.0]), np.array([0.0]))
    sharp = term_log_likelihood(*args)
    wide = term_log_likelihood(*args, extra_range_var=np.array([0.5]))
    assert (sharp[0, 0] - sharp[0, 1]) > (wide[0, 0] - wide[0, 1]) > 0


def test_bearing_curvature_variance_on_a_hand_computed_case() -> None:
    """``s^2 / r^4``: a 0.3 m belief (s = 0.09 m^2) 2 m away adds 0.0081 / 16 rad^2; ranges floored at 0.1 m."""
    variance = bearing_curvature_variance(np.array([0.09, 0.09]), np.array([2.0, 0.01]))
    np.testing.assert_allclose(variance, [0.0081 / 16, 0.0081 / 1e-4])


@pytest.mark.parametrize(("sigma", "distance"), [(0.3, 1.0), (0.5, 1.5), (0.3, 0.9)])
def test_second_order_bearing_variance_matches_the_sampled_spread_first_order_falls_short(sigma: float, distance: float) -> None:
    """Bearings to an anchor whose position error is isotropic N(0, sigma^2 I), sampled: the curvature term closes the gap.

    The first-order variance ``s / r^2`` falls short by more than 10 %; with ``s^2 / r^4`` it is within 8 %.
    """
    rng = np.random.default_rng(11)
    anchor = np.array([distance, 0.0]) + rng.normal(0.0, sigma, (200_000, 2))
    sampled = float(np.var(np.arctan2(anchor[:, 1], anchor[:, 0])))
    covariance = np.diag([sigma**2, sigma**2, 0.0])[None]
    args = (1, np.array([True]), np.array([distance]), covariance)
    first = extra_variances(*args)[1][0]
    second = extra_variances(*args, second_order=True)[1][0]
    assert first < 0.9 * sampled
    assert abs(second - sampled) < 0.08 * sampled
    assert extra_variances(*args, second_order=True)[0][0] == extra_variances(*args)[0][0]  # ranges: first order only


def test_the_second_order_model_widens_teammate_bearings_and_leaves_the_beacon_alone() -> None:
    particles = np.array([[[0.0, 0.0, 0.0], [0.0, 0.3, 0.0]]])
    args = (particles, np.array([[1.0, 0.0, np.pi]]), np.array([True]), np.array([1.0]), np.array([0.0]))
    first, second = MeasurementModel(), MeasurementModel(teammate_second_order=True)
    wide = np.diag([0.09, 0.09, 0.0])[None]
    spread = [np.ptp(term_log_likelihood(model, *args, anchor_covariance=wide)) for model in (first, second)]
    assert spread[0] > spread[1] > 0
    exact = np.zeros((1, 3, 3))  # the beacon: a known pose
    np.testing.assert_array_equal(
        term_log_likelihood(first, *args, anchor_covariance=exact), term_log_likelihood(second, *args, anchor_covariance=exact)
    )
