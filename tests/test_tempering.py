"""Likelihood tempering (filter.tempering): the exponent that keeps a share of the conditional ESS."""

from __future__ import annotations

import math

import numpy as np
import pytest

import coopnav_env
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.filter.resampling import effective_sample_size
from coopnav_env.filter.tempering import EXPONENT_TOLERANCE, conditional_ess_fraction, temper_rows, tempering_exponents


def gaussian_grid(cloud_std: float, sigma: float, n: int = 20001) -> tuple[np.ndarray, np.ndarray]:
    """Log weights of a N(0, cloud_std^2) cloud on a fine grid, and a N(0, sigma^2) log likelihood at its points."""
    x = np.linspace(-10 * cloud_std, 10 * cloud_std, n)
    log_weights = -0.5 * (x / cloud_std) ** 2
    log_weights -= np.log(np.exp(log_weights).sum())
    return log_weights[None, :], (-0.5 * (x / sigma) ** 2)[None, :]


def test_exponent_of_a_gaussian_cloud_matches_the_closed_form() -> None:
    # With a = lambda s^2 / r^2 the share is sqrt(1 + 2a) / (1 + a); it equals 1/2 at a = 3 + sqrt(12).
    cloud_std, sigma = 0.3, 0.02
    log_weights, log_likelihood = gaussian_grid(cloud_std, sigma)
    a = 3 + math.sqrt(12)
    expected = a * sigma**2 / cloud_std**2
    got = tempering_exponents(log_weights, log_likelihood, 0.5)
    assert got[0] == pytest.approx(expected, rel=1e-4)
    assert conditional_ess_fraction(log_weights, log_likelihood, got)[0] >= 0.5  # found from below: the bound holds
    share = conditional_ess_fraction(log_weights, log_likelihood, np.array([0.1]))
    a = 0.1 * cloud_std**2 / sigma**2
    assert share[0] == pytest.approx(math.sqrt(1 + 2 * a) / (1 + a), rel=1e-6)


def test_a_broad_likelihood_is_applied_whole() -> None:
    log_weights, log_likelihood = gaussian_grid(0.1, 1.0)  # share 0.995 at lambda = 1
    assert tempering_exponents(log_weights, log_likelihood, 0.5)[0] == 1.0
    total = log_likelihood.copy()
    assert temper_rows(log_weights, total, np.array([0]), 0.5)[0] == 1.0
    np.testing.assert_array_equal(total, log_likelihood)


def test_impossible_particles_stay_impossible_and_bad_shares_are_refused() -> None:
    log_weights, log_likelihood = gaussian_grid(0.3, 0.02, n=201)
    log_likelihood[0, :50] = -np.inf
    total = np.vstack([log_likelihood, np.full(201, -np.inf)])  # the second row rules out every particle
    exponents = temper_rows(np.vstack([log_weights] * 2), total, np.array([0, 1]), 0.5)
    assert 0 < exponents[0] < 1 and exponents[1] == 0.0
    assert np.isneginf(total[0, :50]).all() and np.isfinite(total[0, 50:]).all()
    assert np.isneginf(total[1]).all() and not np.isnan(total).any()
    for bad in (0.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="min_fraction must be in"):
            tempering_exponents(log_weights, log_likelihood, bad)
    assert EXPONENT_TOLERANCE <= 1e-6


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_filter_update_keeps_the_share_a_sharp_likelihood_would_destroy(backend: str) -> None:
    # A 0.3 m cloud and a 0.02 m likelihood: untempered, the share left is sqrt(451) / 226 = 0.094.
    rng = np.random.default_rng(5)
    sharp, tempered = ParticleFilter(2, 2000, rng, backend=backend), ParticleFilter(2, 2000, rng, backend=backend)
    sharp.initialize(np.zeros((2, 3)), np.array([0.3, 0.3, 0.1]))
    tempered.particles[:] = sharp.particles
    tempered.tempering_min_ess = 0.5
    log_likelihood = -0.5 * (sharp.particles[..., 0] / 0.02) ** 2
    log_likelihood[1] = -0.5 * (sharp.particles[1, :, 0] / 5.0) ** 2  # row 1: broad, applied whole
    given = log_likelihood.copy()
    sharp.update(log_likelihood)
    tempered.update(log_likelihood, np.array([True, True]))
    np.testing.assert_array_equal(log_likelihood, given)  # the caller's array is not scaled in place
    assert sharp.effective_sample_size()[0] < 0.12 * 2000
    assert tempered.effective_sample_size()[0] >= 0.5 * 2000 * (1 - 1e-6)
    np.testing.assert_allclose(tempered.weights[1], sharp.weights[1], rtol=1e-12)
    # The tempered weights are the prior's times exp(lambda L), lambda the row's exponent.
    exponent = tempering_exponents(np.full((1, 2000), -np.log(2000)), given[:1], 0.5)[0]
    expected = np.exp(exponent * (given[0] - given[0].max()))
    np.testing.assert_allclose(tempered.weights[0], expected / expected.sum(), rtol=1e-9)
    assert effective_sample_size(tempered.weights)[0] == pytest.approx(tempered.effective_sample_size()[0])


def test_config_names_an_impossible_share() -> None:
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match=r"filter\.tempering_min_ess"):
            coopnav_env.build_config(filter={"tempering_min_ess": bad})
    assert coopnav_env.build_config().filter.tempering_min_ess == 0.5  # the consistent preset (the default)
    assert coopnav_env.build_config(filter={"preset": "paper"}).filter.tempering_min_ess == 0.0


def test_an_untempered_part_keeps_its_full_weight() -> None:
    # The anchor sessions' increments: the exponent is found for the rest and applied to it alone.
    log_weights, sharp = gaussian_grid(0.3, 0.02, n=2001)
    session = -0.5 * (np.linspace(-3.0, 3.0, 2001)[None, :] / 0.5) ** 2
    total = sharp + session
    exponent = tempering_exponents(log_weights, sharp, 0.5)[0]
    got = temper_rows(log_weights, total, np.array([0]), 0.5, session)
    assert got[0] == exponent < 0.1
    np.testing.assert_allclose(total, exponent * sharp + session, rtol=1e-12, atol=1e-9)
