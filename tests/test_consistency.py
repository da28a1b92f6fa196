"""Filter consistency during teammate fusion: NEES of the first strategy on the big and far loops.

A consistent 3-DOF filter has NEES near 3 (median of chi-square(3): 2.37); the
paper's point-estimate fusion, re-used at every step, sits in the thousands.
Seeds 5 and 6 are development seeds, not the acceptance seeds of docs/experiments.md; the
particle budget is the experiments' (``EXPERIMENT_FILTER``). The
leapfrogging checks fail if the consistent preset multiplies teammate terms instead of
intersecting them (NEES 111 on these seeds), and on the big loop if it drops the anchor
sessions (intersection alone: consistent but inaccurate).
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
    """Median NEES of the team over the steps where a robot fused teammate terms, pooled over SEEDS."""
    pooled = []
    for seed in SEEDS:
        policy = make_policy(strategy, get_scenario(scenario, clockwise=bool(seed % 2)), seed=seed, **options)
        trace = run_episode(policy, seed, filter={**EXPERIMENT_FILTER, **filter_section})
        nees, fused = np.asarray(trace.nees), np.asarray(trace.teammate_terms) > 0
        pooled.append(nees[fused])
    values = np.concatenate(pooled)
    assert len(values) > 20, "the robots must meet and fuse"
    return float(np.median(values))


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
    # Anchor sessions are intersected with the prior, so a short chain is pessimistic here (0.23 on these seeds).
    consistent = fusion_nees("short_loop", {"preset": "consistent"}, "master_slaves", n_robots=3)
    assert 0.1 <= consistent <= 10.0
    assert fusion_nees("short_loop", {"preset": "paper"}, "master_slaves", n_robots=3) > 10.0


def leapfrog(combination: str, **overrides: object) -> tuple[float, float]:
    """Big loop, second strategy with 3 robots, SEEDS: median NEES while fusing and the team's mean error [m]."""
    nees_fused, errors = [], []
    for seed in SEEDS:
        policy = make_policy("master_slaves", get_scenario("big_loop", clockwise=bool(seed % 2)), seed=seed, n_robots=3)
        section = {**EXPERIMENT_FILTER, "preset": "consistent", "teammate_combination": combination, **overrides}
        trace = run_episode(policy, seed, filter=section)
        nees, fused = np.asarray(trace.nees), np.asarray(trace.teammate_terms) > 0
        nees_fused.append(nees[fused])
        errors.append(np.asarray(trace.errors))
    return float(np.median(np.concatenate(nees_fused))), float(np.mean(np.concatenate(errors)))


@pytest.mark.slow
def test_anchor_sessions_leapfrog_accurately_without_overconfidence() -> None:
    # A stationary teammate's error counted once: neither the product's overconfidence nor intersection's drift.
    session_nees, session_error = leapfrog("session")
    assert 1.0 <= session_nees <= 10.0
    product_nees, _ = leapfrog("product")
    assert product_nees > 10 * session_nees
    _, intersection_error = leapfrog("adaptive")
    assert session_error < 0.7 * intersection_error


@pytest.mark.slow
def test_sessions_that_follow_the_particles_moves_remove_the_leapfrogs_overconfidence() -> None:
    # Roughened particles that keep their parents' session sums are pulled back to their parents at every later
    # step (docs/experiments.md, round 10); following the moves removes most of the leapfrog's overconfidence.
    stale_nees, stale_error = leapfrog("session")
    followed_nees, followed_error = leapfrog("session", session_follows_moves=True)
    assert followed_nees < 0.7 * stale_nees
    assert followed_error < 1.5 * stale_error
