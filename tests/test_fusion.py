"""Which measurement terms each fusion rule uses for every combination of V flags (eq. 24-26)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from coopnav_env.filter.localization import Term, select_terms

B, ROBOT, MATE, OTHER = 0, 1, 2, 3  # entity indexes: beacon, robot 0 (under test), robot 1, robot 2


def flags(v1j: bool, vj1: bool, vnj: bool, vjn: bool) -> np.ndarray:
    visible = np.zeros((4, 4), dtype=bool)
    visible[B, ROBOT], visible[ROBOT, B] = v1j, vj1
    visible[MATE, ROBOT], visible[ROBOT, MATE] = vnj, vjn
    return visible


def expected_beacon(v1j: bool, vj1: bool) -> set[Term]:
    return {t for t, on in ((Term(B, False), v1j), (Term(B, True), vj1)) if on}


def expected_mate(vnj: bool, vjn: bool) -> set[Term]:
    return {t for t, on in ((Term(MATE, False), vnj), (Term(MATE, True), vjn)) if on}


@pytest.mark.parametrize("v", list(itertools.product([False, True], repeat=4)))
def test_every_rule_for_every_flag_combination(v: tuple[bool, bool, bool, bool]) -> None:
    v1j, vj1, vnj, vjn = v
    visible = flags(*v)
    beacon, mate = expected_beacon(v1j, vj1), expected_mate(vnj, vjn)
    assert set(select_terms(visible, 0, "all")) == beacon | mate
    assert set(select_terms(visible, 0, "beacon_only")) == beacon
    assert set(select_terms(visible, 0, "propagator")) == beacon
    # eq. 24: beacon terms when at least one exists (V_1j + V_j1 >= 1), else the teammate terms
    assert set(select_terms(visible, 0, "beacon_first")) == (beacon if beacon else mate)
    # eq. 26: a scout uses the propagator (robot 1) only when the beacon is unavailable
    assert set(select_terms(visible, 0, "scout", propagator=1)) == (beacon if beacon else mate)


def test_scout_ignores_teammates_other_than_the_propagator() -> None:
    visible = np.zeros((4, 4), dtype=bool)
    visible[OTHER, ROBOT] = visible[ROBOT, OTHER] = True
    assert select_terms(visible, 0, "scout", propagator=1) == []
    assert set(select_terms(visible, 0, "scout", propagator=2)) == {Term(OTHER, False), Term(OTHER, True)}
    assert set(select_terms(visible, 0, "beacon_first")) == {Term(OTHER, False), Term(OTHER, True)}


def test_rule_errors() -> None:
    visible = np.zeros((3, 3), dtype=bool)
    with pytest.raises(ValueError, match="unknown fusion rule"):
        select_terms(visible, 0, "everything")
    with pytest.raises(ValueError, match="propagator"):
        select_terms(visible, 0, "scout")


# CooperativeLocalizer.step on hand cases: robot 0 is the anchor, robot 1 is fused.
from coopnav_env.config import FilterConfig  # noqa: E402
from coopnav_env.filter import localization  # noqa: E402
from coopnav_env.filter.kinematics import BicycleModel  # noqa: E402
from coopnav_env.filter.localization import CooperativeLocalizer  # noqa: E402
from coopnav_env.filter.measurements import Detections  # noqa: E402


def two_robots(preset: str, **overrides: object) -> CooperativeLocalizer:
    settings = {"n_particles": 2000, "likelihood": "gaussian", "init_position_std_m": 1.0, **overrides}
    config = FilterConfig.from_preset(preset, **settings)
    loc = CooperativeLocalizer(config, np.array([100.0, 100.0]), 2, BicycleModel(0.5), np.random.default_rng(0), 10.0)
    loc.reset(np.array([[0.0, 0.0, 0.0], [5.0, 0.0, np.pi]]))
    # Robot 0 believes it is at (0, 1) (its true pose is irrelevant: the filter never sees it), tightly.
    loc.filter.particles[0] = np.array([0.0, 1.0, 0.0]) + np.random.default_rng(1).normal(0, [0.02, 0.02, 0.005], (2000, 3))
    loc.estimates, loc.covariances = loc.filter.estimate()
    return loc


def robot0_sees_robot1(range_m: float = 5.0) -> Detections:
    visible = np.zeros((3, 3), dtype=bool)
    visible[1, 2] = True
    ranges, bearings = np.zeros((3, 3)), np.zeros((3, 3))
    ranges[1, 2] = range_m
    return Detections(visible, ranges, bearings)


@pytest.mark.parametrize("fusion", ["point", "belief"])
def test_step_anchors_the_teammate_term_on_the_teammate_estimate(fusion: str) -> None:
    combination = "adaptive" if fusion == "point" else "product"  # intersection needs the point estimate's covariance
    # The whole likelihood in one step (tempering, which spreads a sharp term over steps, is test_tempering's).
    loc = two_robots("consistent", teammate_fusion=fusion, teammate_combination=combination, tempering_min_ess=0.0)
    loc.step(np.array([[0.5, 0.0], [0.5, 0.0]]), 0.1, robot0_sees_robot1())
    # Straight ahead of an anchor believed at (0.05, 1): robot 1 is pulled to y = 1, x = 5.05.
    assert loc.estimates[1, 1] == pytest.approx(1.0, abs=0.1)
    assert loc.estimates[1, 0] == pytest.approx(5.05, abs=0.15)
    assert loc.terms_used.tolist() == [[0, 1], [0, 1]]  # one observation, a term for each robot


def test_step_gates_stationary_robots_when_updating_only_while_moving() -> None:
    loc = two_robots("paper")
    before = loc.filter.log_weights[1].copy()
    loc.step(np.array([[0.5, 0.0], [0.0, 0.0]]), 0.1, robot0_sees_robot1())
    np.testing.assert_array_equal(loc.filter.log_weights[1], before)  # robot 1 stands still: no reweighting
    assert loc.terms_used[1].sum() == 0
    loc.step(np.array([[0.5, 0.0], [0.5, 0.0]]), 0.1, robot0_sees_robot1())
    assert loc.terms_used[1, 1] == 1 and loc.estimates[1, 1] == pytest.approx(1.0, abs=0.1)


def test_step_passes_the_teammate_covariance_to_the_likelihood(monkeypatch: pytest.MonkeyPatch) -> None:
    loc = two_robots("paper", teammate_uncertainty=True)
    seen: list[object] = []
    real = localization.accumulate_term_log_likelihood

    def spy(*args: object, **kwargs: object) -> object:
        seen.append((np.asarray(args[2]), np.asarray(args[7])))
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(localization, "accumulate_term_log_likelihood", spy)
    expected = loc.covariances.copy()
    loc.step(np.array([[0.5, 0.0], [0.5, 0.0]]), 0.1, robot0_sees_robot1())
    assert len(seen) == 1
    robots, covariances = seen[0]
    np.testing.assert_allclose(covariances[robots == 1][0], expected[0])  # robot 1's term carries robot 0's spread
    np.testing.assert_allclose(covariances[robots == 0][0], expected[1])


def test_reuse_guard_waits_for_travel_and_tempers_echoes() -> None:
    loc = two_robots(
        "consistent", teammate_fusion="belief", teammate_combination="product", teammate_reuse_distance_m=0.95,
        teammate_reuse_decay=0.5,
    )
    both = robot0_sees_robot1()
    both.visible[2, 1] = True
    both.ranges[2, 1] = 5.0
    controls = np.array([[0.5, 0.0], [0.5, 0.0]])  # 0.1 m of joint travel per step
    loc.step(controls, 0.1, both)
    assert loc.terms_used[:, 1].tolist() == [2, 2]  # both directions, both robots
    assert loc.echoes.tolist() == [[0, 1], [1, 0]]  # each now holds the other's belief
    used = []
    for _ in range(12):
        loc.step(controls, 0.1, both)
        used.append(int(loc.terms_used[1, 1]))
    assert used.index(2) == 9  # fused again once the pair travelled 0.95 m (10 steps of 0.1 m), not before


def test_presets_apply_under_explicit_keys_and_reject_unknown_names() -> None:
    from coopnav_env.config import ConfigError, build_config

    paper = build_config(filter={"preset": "paper", "n_particles": 64, "likelihood": "gaussian"}).filter
    assert (paper.teammate_fusion, paper.update_only_when_moving, paper.roughening_scale) == ("point", True, 0.0)
    assert paper.likelihood == "gaussian" and paper.n_particles == 64  # explicit keys win
    back = build_config(build_config(filter={"preset": "paper"}), filter={"preset": "consistent"}).filter
    assert back == FilterConfig()  # switching preset replaces the old preset's settings
    with pytest.raises(ConfigError, match=r"filter\.preset"):
        build_config(filter={"preset": "faithful"})


def test_term_selection_follows_rule_changes_with_the_same_flags() -> None:
    # Selections are remembered per (flags, moving robots, rules); a new rule must select anew.
    loc = two_robots("consistent")
    controls = np.array([[0.5, 0.0], [0.5, 0.0]])
    sees = robot0_sees_robot1()
    sees.visible[0, 2] = True  # and the beacon sees robot 1
    loc.step(controls, 0.1, sees)
    assert loc.terms_used.tolist() == [[0, 1], [1, 0]]  # beacon_first: robot 1 takes the beacon term only
    loc.set_fusion_rule(1, "all")
    loc.step(controls, 0.1, sees)
    assert loc.terms_used.tolist() == [[0, 1], [1, 1]]
    loc.set_fusion_rule(1, "none")
    loc.step(controls, 0.1, sees)
    assert loc.terms_used.tolist() == [[0, 1], [0, 0]]
    assert loc.terms_used.flags.writeable  # the localizer's own counts, not the remembered selection's
