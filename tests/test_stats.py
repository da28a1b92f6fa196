"""The statistics module against hand-computed cases and known quantiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopnav_env.stats import bootstrap_summary, paired_difference, summarize, t_quantile


def test_t_quantile_matches_published_values() -> None:
    # Two-sided 95%: t_{0.975} for 1, 4, 19 and 29 degrees of freedom (standard tables to 3 decimals).
    for dof, expected in ((1, 12.706), (4, 2.776), (19, 2.093), (29, 2.045)):
        assert t_quantile(0.95, dof) == pytest.approx(expected, abs=5e-4)
    assert t_quantile(0.95, 10**6) == pytest.approx(1.95996, abs=1e-4)


def test_summary_of_a_hand_case() -> None:
    s = summarize([1.0, 2.0, 3.0, 4.0, 10.0])
    std = math.sqrt(((1 - 4) ** 2 + (2 - 4) ** 2 + (3 - 4) ** 2 + 0 + 6**2) / 4)
    half = 2.7764451 * std / math.sqrt(5)
    assert (s.n, s.mean, s.median) == (5, 4.0, 3.0)
    assert s.std == pytest.approx(std)
    assert (s.ci_low, s.ci_high) == pytest.approx((4.0 - half, 4.0 + half))
    assert set(s.as_dict()) >= {"mean", "ci_low", "ci_high", "median", "n"}


def test_nonfinite_values_are_dropped_and_empty_is_nan() -> None:
    assert summarize([1.0, np.nan, 3.0, np.inf]).n == 2
    assert math.isnan(summarize([]).mean)


def test_bootstrap_interval_of_an_error_stays_physical() -> None:
    errors = [0.1, 0.1, 0.1, 8.0]  # t interval would go below zero
    assert summarize(errors).ci_low < 0
    b = bootstrap_summary(errors)
    assert 0.1 <= b.ci_low <= b.mean <= b.ci_high <= 8.0
    assert bootstrap_summary(errors) == b, "seeded: repeatable"


def test_paired_difference_detects_a_consistent_shift_that_unpaired_intervals_miss() -> None:
    rng = np.random.default_rng(0)
    base = rng.uniform(0.5, 3.0, 20)  # large seed-to-seed spread
    a, b = base, base + 0.1 + rng.normal(0, 0.02, 20)
    unpaired_overlap = summarize(a).ci_high > summarize(b).ci_low
    comparison = paired_difference(a, b)
    assert unpaired_overlap and comparison.significant
    assert comparison.a_better == 20 and comparison.difference.ci_high < 0
    assert "lower" in comparison.verdict("a", "b")


def test_paired_difference_inside_its_interval_is_not_a_result() -> None:
    comparison = paired_difference([1.0, 2.0, 3.0], [1.1, 1.9, 3.05])
    assert not comparison.significant
    assert "not separated" in comparison.verdict("a", "b")
    with pytest.raises(ValueError, match="differ in length"):
        paired_difference([1.0], [1.0, 2.0])
