"""Which beliefs share information (coopnav_env.filter.provenance) and how the adaptive rule uses it."""

from __future__ import annotations

import numpy as np
import pytest

import coopnav_env
from coopnav_env.config import ConfigError, FilterConfig
from coopnav_env.filter.provenance import SharedInformation


def covariances(*position_std: float) -> np.ndarray:
    return np.array([np.diag([s**2, s**2, 0.01]) for s in position_std])


def test_links_are_made_by_fusion_and_passed_on() -> None:
    info = SharedInformation(3)
    cov = covariances(0.5, 0.5, 0.5)
    pair = (np.array([0, 0, 1]), np.array([1, 2, 2]))
    assert not info.shared(*pair, cov).any()  # independent initial beliefs
    info.record(np.array([0]), np.array([1]), cov)  # robot 0 fused robot 1
    assert info.shared(*pair, cov).tolist() == [True, False, False]
    assert info.shared(np.array([1]), np.array([0]), cov).tolist() == [True]  # symmetric
    info.record(np.array([2]), np.array([0]), cov)  # robot 2 fused robot 0, which held robot 1's information
    assert info.shared(*pair, cov).tolist() == [True, True, True]


def test_a_third_robots_information_held_by_both_counts_as_shared() -> None:
    info = SharedInformation(3)
    cov = covariances(0.5, 0.5, 0.5)
    info.record(np.array([0, 1]), np.array([2, 2]), cov)  # both fused robot 2, not each other
    assert info.shared(np.array([0]), np.array([1]), cov).tolist() == [True]


def test_a_link_is_forgotten_only_when_both_spreads_doubled_since_its_renewal() -> None:
    info = SharedInformation(2)
    info.record(np.array([0]), np.array([1]), covariances(0.5, 0.5))
    query = (np.array([0]), np.array([1]))
    assert info.shared(*query, covariances(1.0, 0.5)).tolist() == [True]  # only robot 0 drifted: a stationary anchor
    info.record(np.array([0]), np.array([1]), covariances(0.6, 0.5))  # renewed at a spread of 2 * 0.36 m^2
    assert info.shared(*query, covariances(0.8, 0.8)).tolist() == [True]  # 1.28 < 2 * 0.72: not yet
    assert info.shared(*query, covariances(0.9, 0.9)).tolist() == [False]  # both at 1.62 >= 1.44
    assert not info.links.any()


def test_the_adaptive_rule_multiplies_the_first_exchange_and_intersects_the_next() -> None:
    from coopnav_env.config import FilterConfig
    from coopnav_env.filter.kinematics import BicycleModel
    from coopnav_env.filter.localization import CooperativeLocalizer
    from coopnav_env.filter.measurements import Detections

    visible = np.zeros((3, 3), dtype=bool)
    visible[1, 2] = visible[2, 1] = True
    ranges = np.where(visible, 5.0, 0.0)
    detections = Detections(visible, ranges, np.zeros((3, 3)))  # face to face, 5 m apart
    config = FilterConfig(n_particles=4000, init_position_std_m=0.5, roughening_scale=0.0)
    loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(0), 10.0)
    loc.reset(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, np.pi]]))
    before = np.trace(loc.covariances[0][:2, :2])
    loc.step(np.zeros((2, 2)), 0.1, detections)
    first = np.trace(loc.covariances[0][:2, :2])
    assert first < 0.8 * before  # independent beliefs: the product gains information
    assert loc.shared_information.links.tolist() == [[False, True], [True, False]]
    for _ in range(20):
        loc.step(np.zeros((2, 2)), 0.1, detections)
    assert np.trace(loc.covariances[0][:2, :2]) > 0.8 * first  # the same exchange again gains (almost) nothing


def test_intersection_needs_the_point_estimate_and_names_the_conflict() -> None:
    import pytest

    from coopnav_env.config import ConfigError, FilterConfig

    with pytest.raises(ConfigError, match=r"teammate_combination='session'.*teammate_fusion='point'"):
        FilterConfig(teammate_fusion="belief")
    with pytest.raises(ConfigError, match=r"teammate_combination='adaptive'.*teammate_fusion='point'"):
        FilterConfig(teammate_fusion="belief", teammate_combination="adaptive")
    with pytest.raises(ConfigError, match=r"'session' marginalizes a Gaussian error and needs likelihood='gaussian'"):
        FilterConfig(likelihood="paper")
    with pytest.raises(ConfigError, match="teammate_combination must be one of"):
        FilterConfig(teammate_combination="average")
    assert FilterConfig(teammate_fusion="belief", teammate_combination="product").teammate_fusion == "belief"


def test_beacon_only_updates_fade_a_link_by_the_correlation_they_leave() -> None:
    # Spreads never grow: the spread rule keeps the link for good. Each of robot 1's beacon-only updates
    # (predicted spread 1.25x the updated one) leaves 1 / 1.25^2 = 0.64 of its variance the link's error, robot
    # 0's share stays 1: s_0 s_1 = 0.64^n falls to 1 / 4 or below at the fourth update (0.64^3 = 0.262).
    cov = covariances(0.5, 0.5)
    query = (np.array([0]), np.array([1]))
    fading, spread_only = SharedInformation(2, fade_with_updates=True), SharedInformation(2)
    for info in (fading, spread_only):
        info.record(np.array([0]), np.array([1]), cov)
    for update in range(1, 6):
        for info in (fading, spread_only):
            info.add_independent_update(np.array([1]), np.array([0.625]), np.array([0.5]))
        assert fading.shared(*query, cov).tolist() == [update < 4], update
        assert spread_only.shared(*query, cov).tolist() == [True]
    fading.record(np.array([0]), np.array([1]), cov)  # a new fusion renews the link from the current sums
    assert fading.shared(*query, cov).tolist() == [True]
    fading.add_independent_update(np.array([1]), np.array([0.5]), np.array([0.625]))  # a wider "update": no fading
    assert fading.shared(*query, cov).tolist() == [True]
    assert fading.independent[1] == pytest.approx(5 * 2 * np.log(1.25), rel=1e-12)


def test_a_faded_link_needs_the_product_of_the_shares_at_a_quarter() -> None:
    # Robot 0 drifted to four times its spread, robot 1 (a stationary anchor) not at all: correlation 1 / 2.
    fading, spread_only = SharedInformation(2, fade_with_updates=True), SharedInformation(2)
    for info in (fading, spread_only):
        info.record(np.array([0]), np.array([1]), covariances(0.5, 0.5))
    query = (np.array([0]), np.array([1]))
    assert fading.shared(*query, covariances(0.99, 0.5)).tolist() == [True]  # 3.92x: correlation just above 1 / 2
    assert spread_only.shared(*query, covariances(1.0, 0.5)).tolist() == [True]
    assert fading.shared(*query, covariances(1.0, 0.5)).tolist() == [False]


def test_the_fading_options_change_nothing_under_a_rule_without_links() -> None:
    # The consistent preset turns them on; under the product (no links, no sessions) they must be inert.
    fused = []

    def trace(**options: object) -> list[np.ndarray]:
        env = coopnav_env.parallel_env(n_robots=3, max_cycles=60, sensors={"n_rays": 8, "full_circle": True},
                                       filter={"n_particles": 128, "fusion": "all", "teammate_combination": "product",
                                               **options})  # fmt: skip
        observations, _ = env.reset(seed=3)
        out = [np.concatenate(list(observations.values()))]
        while env.agents:
            observations, _, _, _, infos = env.step({agent: np.array([0.6, 0.2], dtype=np.float32) for agent in env.agents})
            out.append(np.concatenate(list(observations.values())))
            fused.append(sum(info["teammate_terms"] for info in infos.values()))
        return out

    on, off = trace(), trace(links_fade_with_updates=False, unlinked_sessions_multiply=False)
    assert sum(fused) > 100, "the robots must fuse each other for the check to mean anything"
    assert FilterConfig().links_fade_with_updates and FilterConfig().unlinked_sessions_multiply
    for a, b in zip(on, off, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ConfigError, match="must be a bool"):
        FilterConfig(links_fade_with_updates=1)


def test_tempered_fusions_link_a_pair_once_their_exponents_sum_to_one() -> None:
    info = SharedInformation(3)
    cov = covariances(0.5, 0.5, 0.5)
    query = (np.array([0]), np.array([1]))
    info.record(np.array([0]), np.array([1]), cov, np.array([0.4]))
    info.record(np.array([0]), np.array([1]), cov, np.array([0.4]))
    assert not info.shared(*query, cov).any()  # 0.8 of robot 1's belief multiplied in: not yet once
    assert info.exposure[0, 1] == pytest.approx(0.8)
    info.record(np.array([0]), np.array([1]), cov, np.array([0.4]))
    assert info.shared(*query, cov).tolist() == [True] and info.exposure[0, 1] == 0.0
    # Both directions of one meeting (two terms of the same pair in one step) add up; a whole term links at once.
    info.record(np.array([2, 2]), np.array([0, 0]), cov, np.array([0.5, 0.5]))
    assert info.links[2, 0] and info.links[2, 1]  # robot 0 held robot 1's information: passed on
    info.reset()
    info.record(np.array([1]), np.array([2]), cov, np.array([1.0]))
    assert info.links[1, 2] and not info.exposure.any()


def test_a_tempered_first_meeting_multiplies_for_several_steps_before_it_intersects() -> None:
    from coopnav_env.filter.kinematics import BicycleModel
    from coopnav_env.filter.localization import CooperativeLocalizer
    from coopnav_env.filter.measurements import Detections

    visible = np.zeros((3, 3), dtype=bool)
    visible[1, 2] = visible[2, 1] = True
    detections = Detections(visible, np.where(visible, 5.0, 0.0), np.zeros((3, 3)))  # face to face, 5 m apart
    # "adaptive": products, then intersections (no anchor sessions, whose increments are never tempered).
    config = FilterConfig(n_particles=2000, init_position_std_m=0.5, roughening_scale=0.5, range_sigma_m=0.02,
                          bearing_sigma_rad=0.005, tempering_min_ess=0.5, teammate_combination="adaptive")  # fmt: skip
    loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(0), 10.0)
    loc.reset(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, np.pi]]))
    # Robot 1 knows where it is (2 cm, as next to the beacon): its terms are sharp against robot 0's 0.5 m cloud.
    loc.filter.particles[1] = np.random.default_rng(1).normal([5.0, 0.0, np.pi], [0.02, 0.02, 0.005], (2000, 3))
    loc.estimates, loc.covariances = loc.filter.estimate(0.0)
    loc.set_fusion_rule(1, "beacon_only")  # robot 1 does not fuse robot 0 (that alone would make the pair share)
    exponents = []
    while not loc.shared_information.links.any():
        loc.step(np.zeros((2, 2)), 0.1, detections)
        exponents.append(loc.filter.last_exponents.copy())
        assert len(exponents) < 50
    robot_0 = np.array(exponents)[:, 0]
    assert len(robot_0) >= 3 and robot_0[0] < 0.1  # tempered while robot 0's cloud is wide, less as it narrows
    # Two terms a step (each robot measured the other), each at the row's exponent: linked once their sum reached 1.
    assert 2 * robot_0.sum() >= 1 - 1e-9 and 2 * robot_0[:-1].sum() < 1
    assert loc.shared_information.links.tolist() == [[False, True], [False, False]]
