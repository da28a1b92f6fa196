"""Each particle's constant steering offset: folded into the steering draw, clipped, gathered, roughened, selected."""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.backend import NUMBA_AVAILABLE
from coopnav_env.config import ConfigError, FilterConfig
from coopnav_env.filter.kinematics import BicycleModel
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import Detections
from coopnav_env.filter.particle_filter import ParticleFilter

BACKENDS = ["numpy", "numba"] if NUMBA_AVAILABLE else ["numpy"]


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_steering_offset_turns_the_particles_through_the_noise_channel(backend: str) -> None:
    """With negligible white noise each particle steers ``command + offset``, clipped at the stop like the true steering."""
    model = BicycleModel(0.5)
    pf = ParticleFilter(1, 4, np.random.default_rng(0), backend=backend)
    pf.initialize(np.zeros((1, 3)), np.zeros(3))
    pf.draw_steering_offset(0.05)
    assert pf.steering_offset is not None
    pf.steering_offset[:] = [[-0.1, 0.0, 0.1, 0.2]]
    tiny = 1e-12
    pf.predict(model, np.array([[1.0, 0.02]]), np.array([[tiny, tiny]]), 0.1, second_limit=0.15)
    steering = np.array([-0.08, 0.02, 0.12, 0.15])  # the last one at the stop
    expected = model.step(np.zeros((4, 3)), np.ones(4), steering, 0.1)
    np.testing.assert_allclose(pf.particles[0], expected, atol=1e-9)
    pf.draw_steering_offset(0.0)
    assert pf.steering_offset is None


def test_resampling_and_roughening_carry_the_offsets_with_the_particles() -> None:
    pf = ParticleFilter(1, 500, np.random.default_rng(3), backend="numpy")
    pf.initialize(np.zeros((1, 3)), np.array([0.1, 0.1, 0.01]))
    pf.draw_steering_offset(0.01)
    assert pf.steering_offset is not None
    pf.particles[0, :, 0] = pf.steering_offset[0]  # tag each particle with its offset
    log_likelihood = np.where(np.arange(500) < 50, 0.0, -50.0)[None]
    pf.update(log_likelihood)
    pf.resample(0.5)
    np.testing.assert_array_equal(pf.particles[0, :, 0], pf.steering_offset[0])  # the offsets followed the particles
    before = pf.steering_offset.copy()
    pf.roughen(np.array([True]), 0.5, np.array([0.0, 0.0, 0.0]))
    assert 0 < np.abs(pf.steering_offset - before).max() < 0.01  # jittered, by less than the prior's spread


def test_each_particle_carries_a_steering_offset_that_the_measurements_select() -> None:
    """A car with a 0.01 rad steering trim drives 'straight' away from a beacon that keeps measuring it."""
    config = FilterConfig(n_particles=3000, steering_offset_std_rad=0.01, steering_noise_std_rad=0.01)
    model = BicycleModel(0.5)
    loc = CooperativeLocalizer(config, np.array([0.0, 0.0]), 1, model, np.random.default_rng(5), 20.0)
    truth = np.array([[0.5, 0.0, 0.0]])
    loc.reset(truth)
    assert loc.filter.steering_offset is not None
    assert abs(loc.filter.steering_offset.std() - 0.01) < 0.001
    for _ in range(200):
        truth = model.step(truth, np.array([0.5]), np.array([0.01]), 0.1)
        visible = np.zeros((2, 2), dtype=bool)
        visible[0, 1] = True  # the beacon sees the robot (range and bearing in the beacon's frame)
        ranges, bearings = np.zeros((2, 2)), np.zeros((2, 2))
        ranges[0, 1], bearings[0, 1] = np.hypot(truth[0, 0], truth[0, 1]), np.arctan2(truth[0, 1], truth[0, 0])
        loc.step(np.array([[0.5, 0.0]]), 0.1, Detections(visible, ranges, bearings))
    offset = float(np.sum(loc.filter.weights[0] * loc.filter.steering_offset[0]))
    assert abs(offset - 0.01) < 0.003
    assert abs(loc.estimates[0, 2] - truth[0, 2]) < 0.02  # heading [rad]: 0.2 off by dead reckoning


def test_the_steering_offset_needs_a_steering_noise_channel() -> None:
    with pytest.raises(ConfigError, match=r"steering_offset_std_rad.*steering_noise_std_rad"):
        FilterConfig(steering_offset_std_rad=0.001, steering_noise_std_rad=0.0)
    with pytest.raises(ConfigError, match=r"filter.steering_offset_std_rad must be in"):
        FilterConfig(steering_offset_std_rad=0.5)
