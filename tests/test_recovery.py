"""Recovery: a filter whose belief is lost snaps back from beacon detections (innovation test or augmented MCL)."""

from __future__ import annotations

import numpy as np
import pytest

import coopnav_env
from coopnav_env.config import ConfigError, FilterConfig, build_config
from coopnav_env.filter import recovery
from coopnav_env.filter.kinematics import BicycleModel
from coopnav_env.filter.likelihood import simulated_range_bearing
from coopnav_env.filter.localization import CooperativeLocalizer
from coopnav_env.filter.measurements import Detections
from coopnav_env.filter.recovery import (
    InnovationMonitor,
    LikelihoodMonitor,
    beacon_innovation_nis,
    beacon_innovations,
    beacon_poses,
    innovation_moments,
)
from coopnav_env.sim.engine import BatchEngine

BEACON_XY = np.array([5.0, 10.0])


def detections_of(pose: np.ndarray, both: bool = True, noise: np.random.Generator | None = None) -> Detections:
    """The beacon's and the robot's detections of each other; ``noise``: with the sensors' noise (0.05 m, 0.02 rad)."""
    visible = np.zeros((2, 2), dtype=bool)
    ranges = np.zeros((2, 2))
    bearings = np.zeros((2, 2))
    delta = pose[:2] - BEACON_XY
    ranges[0, 1] = ranges[1, 0] = np.hypot(*delta)
    bearings[0, 1] = np.arctan2(delta[1], delta[0])
    bearings[1, 0] = np.angle(np.exp(1j * (np.arctan2(-delta[1], -delta[0]) - pose[2])))
    if noise is not None:
        ranges[0, 1], ranges[1, 0] = ranges[0, 1] + noise.normal(0, 0.05, 2)
        bearings[0, 1], bearings[1, 0] = bearings[0, 1] + noise.normal(0, 0.02), bearings[1, 0] + noise.normal(0, 0.02)
    visible[0, 1] = True
    visible[1, 0] = both
    return Detections(visible, ranges, bearings)


def test_beacon_poses_invert_both_detections() -> None:
    truth = np.array([8.0, 12.0, 0.7])
    beacon = np.array([*BEACON_XY, 0.0])
    poses = beacon_poses(0, detections_of(truth), beacon, np.zeros(200), 0.01, 0.005, np.random.default_rng(0))
    assert poses is not None
    np.testing.assert_allclose(poses.mean(axis=0), truth, atol=0.02)
    only_beacon = Detections(np.zeros((2, 2), dtype=bool), np.zeros((2, 2)), np.zeros((2, 2)))
    assert beacon_poses(0, only_beacon, np.array([*BEACON_XY, 0.0]), np.zeros(5), 0.1, 0.1, np.random.default_rng(0)) is None


def test_monitor_asks_for_injection_only_when_likelihood_drops() -> None:
    monitor = LikelihoodMonitor(1, 0.05, 0.5)
    for _ in range(50):
        monitor.observe(np.array([0.0]), np.array([True]))
    assert monitor.injection_fraction()[0] == pytest.approx(0.0)
    for _ in range(3):
        monitor.observe(np.array([-20.0]), np.array([True]))
    assert monitor.injection_fraction()[0] > 0.5


def lost_filter_error(
    injection: bool, min_fraction: float = 0.0, noise_seed: int | None = None, trigger: str = "likelihood"
) -> tuple[float, int]:
    """Error [m] 1.5 s after the robot was carried 3.6 m off, and the particles injected before that.

    ``noise_seed``: detections with the sensors' noise from this stream (None: exact ones).
    """
    config = FilterConfig(n_particles=500, injection=injection, init_position_std_m=0.05, injection_min_fraction=min_fraction,
                          injection_trigger=trigger)  # fmt: skip
    localizer = CooperativeLocalizer(config, BEACON_XY, 1, BicycleModel(0.5), np.random.default_rng(0), 10.0)
    noise = None if noise_seed is None else np.random.default_rng(noise_seed)
    truth = np.array([8.0, 12.0, 0.5])
    localizer.reset(truth[None, :])
    for _ in range(60):  # well localized: the averages settle
        localizer.step(np.zeros((1, 2)), 0.1, detections_of(truth, noise=noise))
    settled = int(localizer.injected[0])
    truth = np.array([10.0, 9.0, -0.4])  # kidnapped: the belief stays at the old pose
    for _ in range(15):
        localizer.step(np.zeros((1, 2)), 0.1, detections_of(truth, noise=noise))
    return float(np.linalg.norm(localizer.estimates[0, :2] - truth[:2])), settled


def test_monitor_averages_are_np_logaddexp_bit_for_bit() -> None:
    # observe works on Python floats; the averages must be those of the array formula, including -inf terms.
    rng = np.random.default_rng(3)
    monitor = LikelihoodMonitor(4, 0.01, 0.2)
    slow, fast = np.full(4, np.nan), np.full(4, np.nan)
    for step in range(300):
        values = rng.normal(0.0, 5.0, 4)
        values[step % 7 == 0] = -np.inf
        mask = rng.random(4) < 0.7
        monitor.observe(values, mask)
        for averages, alpha in ((slow, 0.01), (fast, 0.2)):
            fresh = mask & np.isnan(averages)
            averages[fresh] = values[fresh]
            update = mask & ~fresh
            averages[update] = np.logaddexp(np.log1p(-alpha) + averages[update], np.log(alpha) + values[update])
    assert np.array_equal(monitor.log_slow, slow, equal_nan=True) and np.array_equal(monitor.log_fast, fast, equal_nan=True)


def test_injection_recovers_a_kidnapped_robot_that_plain_filtering_does_not() -> None:
    assert lost_filter_error(injection=True)[0] < 0.3
    assert lost_filter_error(injection=False)[0] > 1.0


def test_a_threshold_stops_the_trickle_into_a_localized_belief_and_keeps_the_recovery() -> None:
    # Thrun et al.'s rule injects whenever the fast average dips below the slow one: with noisy detections that
    # happens to a well-localized robot too. From 1 - w_fast / w_slow >= 0.8 only a lost belief gets poses.
    assert all(lost_filter_error(True, 0.0, noise_seed)[1] > 0 for noise_seed in (1, 2))
    for noise_seed in (1, 2, 3):
        error, settled = lost_filter_error(True, 0.8, noise_seed)
        assert settled == 0
        assert error < 0.3


def test_innovation_trigger_recovers_without_injecting_into_a_localized_belief() -> None:
    for noise_seed in (1, 2, 3):
        error, settled = lost_filter_error(True, noise_seed=noise_seed, trigger="innovation")
        assert settled == 0
        assert error < 0.3
    assert lost_filter_error(False, noise_seed=1, trigger="innovation")[0] > 1.0


def test_beacon_innovation_of_a_point_belief_is_the_measurement_noise_chi_square() -> None:
    beacon = np.array([5.0, 10.0, 0.0])
    point = np.tile([8.0, 10.0, 0.0], (4, 1))  # 3 m east of the beacon, facing east: range 3, bearing 0 from it
    weights = np.full(4, 0.25)
    beacon_sees = np.array([False])
    # (0.1 / 0.05)^2 + (0.01 / 0.02)^2
    nis = beacon_innovation_nis(point, weights, beacon, beacon_sees, np.array([3.1]), np.array([0.01]), 0.05, 0.02)
    assert nis == pytest.approx(4.25)
    # The robot sees the beacon behind it at pi; a measurement at -pi + 0.01 is 0.01 away on the circle.
    robot_sees = np.array([True])
    nis = beacon_innovation_nis(point, weights, beacon, robot_sees, np.array([3.0]), np.array([-np.pi + 0.01]), 0.05, 0.02)
    assert nis == pytest.approx(0.25)
    # A belief spread along the range axis (+-0.1 m) adds its variance to the range's: 0.1^2 / (0.05^2 + 0.1^2).
    spread = point.copy()
    spread[:2, 0] += 0.1
    spread[2:, 0] -= 0.1
    nis = beacon_innovation_nis(spread, weights, beacon, beacon_sees, np.array([3.1]), np.array([0.0]), 0.05, 0.02)
    assert nis == pytest.approx(0.01 / (0.0025 + 0.01))


def test_beacon_innovation_of_a_consistent_belief_follows_its_chi_square() -> None:
    # Truth drawn from the belief, measurements from the truth with the likelihood's noise: the NIS is chi-square(2 k).
    rng = np.random.default_rng(7)
    beacon = np.array([5.0, 10.0, 0.0])
    std = np.array([0.2, 0.2, 0.05])
    both = np.array([True, False])  # the robot sees the beacon, the beacon sees the robot: 4 degrees of freedom
    values = []
    for _ in range(400):
        mean = np.array([9.0, 12.0, 2.5])
        particles = mean + std * rng.standard_normal((1000, 3))
        truth = mean + std * rng.standard_normal(3)
        ranges, bearings = simulated_range_bearing(truth[None, None], np.tile(beacon, (2, 1)), both)
        ranges = ranges[:, 0] + 0.05 * rng.standard_normal(2)
        bearings = bearings[:, 0] + 0.02 * rng.standard_normal(2)
        values.append(beacon_innovation_nis(particles, np.full(1000, 1e-3), beacon, both, ranges, bearings, 0.05, 0.02))
    assert np.mean(values) == pytest.approx(4.0, rel=0.15)
    assert np.mean(np.array(values) > 13.28) < 0.03  # chi-square(4) at 0.99


def test_innovation_monitor_needs_failures_in_a_row() -> None:
    monitor = InnovationMonitor(2, alpha=0.001, steps=3)
    assert monitor.alpha == 0.001
    none = np.zeros(2, dtype=np.int64)
    for nis in (20.0, 20.0, 1.0, 20.0, 20.0):  # chi-square(2) at 1 - 0.001: 13.82
        monitor.observe(np.array([nis, 0.0]), np.array([2, 0]))
        monitor.observe(np.zeros(2), none)  # a step without sightings leaves the counts
    assert not monitor.lost().any()
    monitor.observe(np.array([20.0, 20.0]), np.array([2, 4]))  # chi-square(4) at 1 - 0.001: 18.47
    assert monitor.lost().tolist() == [True, False]
    assert monitor.failures.tolist() == [3, 1]
    monitor.observe(np.array([0.0, 18.0]), np.array([0, 4]))
    assert monitor.failures.tolist() == [3, 0]


def test_team_innovations_are_each_robots_own() -> None:
    rng = np.random.default_rng(9)
    beacon = np.array([5.0, 10.0, -0.4])
    particles = np.array([[8.0, 11.0, 2.0], [3.0, 7.0, 0.5], [6.0, 14.0, -1.0]])[:, None] + 0.2 * rng.standard_normal((3, 300, 3))
    weights = rng.random((3, 300))
    weights /= weights.sum(axis=1, keepdims=True)
    robots = np.array([2, 0, 2])  # robot 1 has no sighting
    robot_observes = np.array([True, False, False])
    ranges, bearings = np.array([4.2, 3.1, 4.0]), np.array([0.3, 2.0, -2.9])
    nis, dof = beacon_innovations(particles, np.log(weights), beacon, robots, robot_observes, ranges, bearings, 0.05, 0.02)
    assert dof.tolist() == [2, 0, 4] and nis[1] == 0.0
    for robot in (0, 2):
        mine = robots == robot
        alone = beacon_innovation_nis(particles[robot], np.exp(np.log(weights[robot])), beacon, robot_observes[mine],
                                      ranges[mine], bearings[mine], 0.05, 0.02)  # fmt: skip
        assert nis[robot] == pytest.approx(alone, rel=1e-12)  # the weights' exp: fast_math's, numpy's to rounding


def test_injection_trigger_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"filter.injection_trigger must be one of \('likelihood', 'innovation'\)"):
        FilterConfig(injection_trigger="nis")
    with pytest.raises(ConfigError, match=r"filter.injection_innovation_alpha must be in \(0, 1\), got 0"):
        FilterConfig(injection_innovation_alpha=0)
    with pytest.raises(ConfigError, match=r"filter\.injection_innovation_steps must be an int >= 1, got 0"):
        FilterConfig(injection_innovation_steps=0)


def test_injection_threshold_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"filter.injection_min_fraction must be in \[0, 1\), got 1.0"):
        FilterConfig(injection_min_fraction=1.0)


def test_the_likelihood_trigger_needs_a_density_likelihood() -> None:
    with pytest.raises(ConfigError, match="injection_trigger='likelihood' needs likelihood='gaussian'"):
        build_config(filter={"injection": True, "injection_trigger": "likelihood", "likelihood": "paper"})
    # The innovation test is a chi-square test of the sensors' sigma: any likelihood may sit beside it.
    assert build_config(filter={"injection": True, "likelihood": "paper", "teammate_combination": "product"}).filter.injection


def test_the_consistent_preset_recovers_by_innovation_and_the_paper_preset_never_injects() -> None:
    consistent, paper = FilterConfig.from_preset("consistent"), FilterConfig.from_preset("paper")
    assert consistent.injection and consistent.injection_trigger == "innovation"
    assert not paper.injection


def test_the_compiled_innovation_equals_the_numpy_moments() -> None:
    rng = np.random.default_rng(5)
    beacon = np.array([5.0, 10.0, 0.7])
    for terms in ([True], [False], [True, False], [False, True]):
        robot_observes = np.array(terms)
        k = len(terms)
        # A cloud whose bearings straddle +-pi: west of the beacon, facing away from it.
        particles = np.array([1.0, 10.0, 0.0]) + np.array([0.4, 0.4, 0.3]) * rng.standard_normal((700, 3))
        weights = rng.random(700)
        weights /= weights.sum()
        ranges, bearings = 4.0 + 0.1 * rng.standard_normal(k), np.pi - 0.05 + 0.1 * rng.standard_normal(k)
        mean, covariance = innovation_moments(particles, weights, beacon, robot_observes, ranges, bearings)
        covariance[np.diag_indices(2 * k)] += np.tile([0.05**2, 0.02**2], k)
        expected = float(mean @ np.linalg.solve(covariance, mean))
        compiled = recovery._nis_kernel(particles, weights, beacon, robot_observes, ranges, bearings, 0.05**2, 0.02**2)
        assert compiled == pytest.approx(expected, rel=1e-9)
        assert beacon_innovation_nis(particles, weights, beacon, robot_observes, ranges, bearings, 0.05, 0.02) == compiled


@pytest.mark.parametrize("size", [2, 4])
def test_the_fused_moments_of_one_and_two_sightings_are_the_general_loops(size: int) -> None:
    # _moments_of_two / _moments_of_four run every sum in one loop; reassociated sums agree to rounding.
    rng = np.random.default_rng(size)
    residuals = rng.standard_normal((size, 1000)) * np.array([0.3, 0.05] * (size // 2))[:, None]
    weights = rng.random(1000)
    weights /= weights.sum()
    fused, general = (np.zeros(size), np.zeros((size, size))), (np.zeros(size), np.zeros((size, size)))
    (recovery._moments_of_two if size == 2 else recovery._moments_of_four)(residuals, weights, *fused)
    recovery._moments(residuals, weights, *general)
    assert np.allclose(fused[0], general[0], rtol=1e-12, atol=1e-17)
    assert np.allclose(fused[1], general[1], rtol=1e-12, atol=1e-17)
    expected_mean = residuals @ weights  # numpy's own sums
    expected_covariance = ((residuals - expected_mean[:, None]) * weights) @ (residuals - expected_mean[:, None]).T
    assert np.allclose(general[0], expected_mean, rtol=1e-12, atol=1e-17)
    assert np.allclose(general[1], expected_covariance, rtol=1e-12, atol=1e-17)
    assert np.abs(general[1]).max() > 1e-3


def test_the_default_env_recovers_a_belief_carried_off_at_the_beacon_and_without_recovery_stays_lost() -> None:
    # Three robots standing beside the beacon, well localized; robot 0's particles are then carried 3 m off.
    errors = {}
    for injection in (True, False):
        env = coopnav_env.parallel_env(filter={"injection": injection})
        env.reset(seed=3)
        still = {agent: np.zeros(2, dtype=np.float32) for agent in env.agents}
        for _ in range(10):
            _, _, _, _, infos = env.step(still)
        assert infos["robot_0"]["position_error"] < 0.1 and infos["robot_0"]["seen_by_beacon"]
        env.engine.localizers[0].filter.particles[0, :, 0] += 3.0
        for _ in range(30):
            _, _, _, _, infos = env.step(still)
        errors[injection] = float(infos["robot_0"]["position_error"])
        assert (infos["robot_0"]["injected"] > 0) == injection
    assert errors[True] < 0.1 < 2.0 < errors[False]


def test_the_batched_innovation_test_is_each_localizers_own_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    # The engine tests every env's beacon sightings in one call (BatchEngine._test_innovations) into counts its
    # localizers' monitors view; the reference is each localizer's own test. Two envs lose a robot's belief, a
    # different robot each, so the counts must land in their own rows for the recoveries to match.
    def run() -> tuple[list[np.ndarray], np.ndarray]:
        env = coopnav_env.vector_env(3)
        env.reset(seed=3)
        still = np.zeros((3, 3, 2))
        out = []
        for t in range(40):
            if t == 10:
                env.engine.localizers[1].filter.particles[0, :, 0] += 3.0
                env.engine.localizers[2].filter.particles[2, :, 1] -= 3.0
            obs, _, _, _, infos = env.step(still)
            out += [obs, infos["estimate"], infos["injected"]]
        return out, infos["injected"]

    batched, injected = run()
    assert injected[1, 0] > 0 and injected[2, 2] > 0 and injected[0].sum() == 0, injected

    def each_own(self: BatchEngine, pendings: list, in_bank: bool) -> None:
        for e, pending in enumerate(pendings):
            if pending is not None:
                self.localizers[e]._test_beacon_innovations(pending)

    monkeypatch.setattr(BatchEngine, "_test_innovations", each_own)
    reference, _ = run()
    for k, (a, b) in enumerate(zip(batched, reference, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"output {k % 3} of step {k // 3}")
