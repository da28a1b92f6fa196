"""Filter consistency during teammate fusion: NEES of the first strategy on the big and far loops.

A consistent 3-DOF filter has NEES near 3 (median of chi-square(3): 2.37); the
paper's point-estimate fusion, re-used at every step, sits in the thousands.
Seeds 5 and 6 are development seeds, not the acceptance seeds of docs/experiments.md; the
particle budget is the experiments' (``EXPERIMENT_FILTER``). The
leapfrogging checks fail if the consistent preset multiplies teammate terms instead of
intersecting them (NEES 1,500 on these seeds), and on the big loop if it drops the anchor
sessions (intersection alone: pessimistic and inaccurate, 0.62 m against 0.28 m).
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines import make_policy
from baselines.experiments import EXPERIMENT_FILTER
from baselines.runner import run_episode
from coopnav_env.tasks.scenarios import get_scenario

SEEDS = (5, 6)


def fusion_nees(scenario: str, filter_section: dict[str, object], strategy: str = "opposite_directions", **options: int) -> float:
    """Median over SEEDS of each run's median NEES over the steps where a robot fused teammate terms.

    The experiments' statistic (``nees_fusion_median``, then the median over runs): pooling the steps instead
    would let the longest run decide.
    """
    per_run = []
    for seed in SEEDS:
        policy = make_policy(strategy, get_scenario(scenario, clockwise=bool(seed % 2)), seed=seed, **options)
        trace = run_episode(policy, seed, filter={**EXPERIMENT_FILTER, **filter_section})
        nees, fused = np.asarray(trace.nees), np.asarray(trace.teammate_terms) > 0
        assert fused.sum() > 20, "the robots must meet and fuse"
        per_run.append(np.median(nees[fused]))
    return float(np.median(per_run))


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["big_loop", "far_loop"])
def test_consistent_preset_nees_during_teammate_fusion(scenario: str) -> None:
    assert 1.0 <= fusion_nees(scenario, {"preset": "consistent"}) <= 10.0


@pytest.mark.slow
def test_point_estimate_fusion_is_overconfident() -> None:
    # The same check fails for the paper's rule (point estimate as exact, every step): the regime it guards against.
    assert fusion_nees("big_loop", {"preset": "paper", "likelihood": "gaussian", "update_only_when_moving": False}) > 10.0


@pytest.mark.slow
def test_leapfrogging_is_not_overconfident_under_the_consistent_preset() -> None:
    # Every belief of a leapfrogging team comes from the others': the case split covariance intersection is for.
    # Until round 16 the preset's short chains were pessimistic (below 1: doubled sensor noise, every session
    # intersected); multiplied unlinked sessions at the sensors' own noise, tempered, bring them into the band.
    consistent = fusion_nees("short_loop", {"preset": "consistent"}, "master_slaves", n_robots=3)
    assert 1.0 <= consistent <= 10.0
    assert fusion_nees("short_loop", {"preset": "paper"}, "master_slaves", n_robots=3) > 10.0


def leapfrog(combination: str, seeds: tuple[int, ...] = SEEDS, **overrides: object) -> tuple[float, float]:
    """Big loop, second strategy with 3 robots, ``seeds``: median over runs of the median NEES while fusing, and the
    team's mean error [m]."""
    nees_fused, errors = [], []
    for seed in seeds:
        policy = make_policy("master_slaves", get_scenario("big_loop", clockwise=bool(seed % 2)), seed=seed, n_robots=3)
        section = {**EXPERIMENT_FILTER, "preset": "consistent", "teammate_combination": combination, **overrides}
        trace = run_episode(policy, seed, filter=section)
        nees, fused = np.asarray(trace.nees), np.asarray(trace.teammate_terms) > 0
        nees_fused.append(np.median(nees[fused]))
        errors.append(np.asarray(trace.errors))
    return float(np.median(nees_fused)), float(np.mean(np.concatenate(errors)))


@pytest.mark.slow
def test_anchor_sessions_leapfrog_accurately_without_overconfidence() -> None:
    # A stationary teammate's error counted once: neither the product's overconfidence nor intersection's drift.
    # The band on four seeds: single leapfrog runs fall below 1 now and then (3-4 of 20 on blocks 9100 and 9200),
    # so a median of two sat at 0.88 or 1.27 depending on the roughening's last bits.
    assert 1.0 <= leapfrog("session", (*SEEDS, 7, 8))[0] <= 10.0
    session_nees, session_error = leapfrog("session")
    product_nees, _ = leapfrog("product")
    assert product_nees > 10 * session_nees
    _, intersection_error = leapfrog("adaptive")
    assert session_error < 0.7 * intersection_error


@pytest.mark.slow
def test_sessions_that_follow_the_particles_moves_remove_the_leapfrogs_overconfidence() -> None:
    # Roughened particles that keep their parents' session sums are pulled back to their parents at every later
    # step (docs/experiments.md, round 10); following the moves (the preset's) removes most of the leapfrog's
    # overconfidence (11.4 -> 1.3 on these seeds).
    stale_nees, stale_error = leapfrog("session", session_follows_moves=False)
    followed_nees, followed_error = leapfrog("session", session_follows_moves=True)
    assert followed_nees < 0.7 * stale_nees
    assert followed_error < 1.5 * stale_error
