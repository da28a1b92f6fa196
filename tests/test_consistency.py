"""Filter consistency during teammate fusion: NEES of the first strategy on the big and far loops.

A consistent 3-DOF filter has NEES near 3 (median of chi-square(3): 2.37); the
paper's point-estimate fusion, re-used at every step, sits in the thousands.
Seeds 5 and 6 are development seeds, not the acceptance seeds of docs/experiments.md.
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines import make_policy
from baselines.runner import run_episode
from coopnav_env.tasks.scenarios import get_scenario

SEEDS = (5, 6)


def fusion_nees(scenario: str, filter_section: dict[str, object]) -> float:
    """Median NEES of both robots over the steps where they fused teammate terms, pooled over SEEDS."""
    pooled = []
    for seed in SEEDS:
        policy = make_policy("opposite_directions", get_scenario(scenario, clockwise=bool(seed % 2)), seed=seed)
        trace = run_episode(policy, seed, filter=filter_section)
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
