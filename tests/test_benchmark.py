"""The benchmark's paired ratios: each figure against the MPE2 runs on either side of it."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from coopnav_env import benchmark


def fake_figures(monkeypatch: pytest.MonkeyPatch, mpe2: Iterator[float], single: Iterator[float]) -> None:
    monkeypatch.setattr(benchmark, "mpe2_steps_per_second", lambda steps: next(mpe2))
    monkeypatch.setattr(benchmark, "env_steps_per_second", lambda steps, **config: next(single))

    def vector(n_envs: int, env_steps: int, workers: int = 1, **config: Any) -> tuple[float, float]:
        assert n_envs == 64 and workers == 2
        return 0.0, (300.0 if "filter" in config else 1000.0)  # (CPU, wall): the wall figure is the one compared

    monkeypatch.setattr(benchmark, "vector_env_timing", vector)


def test_each_figure_is_divided_by_the_mean_of_the_mpe2_runs_around_it(monkeypatch: pytest.MonkeyPatch) -> None:
    # MPE2 alternates between 100 and 300 steps/s: every figure sits between one of each, so its reference is 200,
    # where a ratio to the run's first or last MPE2 figure would be off by 2x or 1.5x.
    fake_figures(monkeypatch, iter([100.0, 300.0] * 4), iter([110.0, 110.0]))
    result = benchmark.paired_ratios(2, steps=10, vector_steps=10, n_envs=64, workers=2)
    single, default, small = (result[name] for name in benchmark.TARGETS)
    assert single["ratios"] == [0.55, 0.55] and single["met"] == "yes"  # 110 / 200 against 0.5x
    assert default["ratios"] == [5.0, 5.0] and default["met"] == "yes"  # 1000 / 200 against 1.5x
    assert small["ratios"] == [1.5, 1.5] and small["met"] == "no"  # 300 / 200 against 4x
    assert result["pairs"] == 2 and result["n_envs"] == 64


def test_a_target_inside_the_interval_is_undecided(monkeypatch: pytest.MonkeyPatch) -> None:
    fake_figures(monkeypatch, iter([200.0] * 7), iter([80.0, 120.0]))  # ratios 0.4 and 0.6 around the 0.5x target
    single = benchmark.paired_ratios(2, steps=10, vector_steps=10, n_envs=64, workers=2)["single_env_default_config"]
    assert single["ci_low"] < 0.5 < single["ci_high"] and single["met"].startswith("undecided")
    assert single["geometric_mean"] == pytest.approx((0.4 * 0.6) ** 0.5, abs=1e-3) and single["median"] == 0.5


def test_paired_ratios_need_two_pairs_and_mpe2(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(ValueError, match="pairs must be >= 2"):
        benchmark.paired_ratios(1, steps=10, vector_steps=10, n_envs=64, workers=2)
    monkeypatch.setattr(benchmark, "mpe2_steps_per_second", lambda steps: None)  # mpe2 not installed
    assert benchmark.paired_ratios(2, steps=10, vector_steps=10, n_envs=64, workers=2) == {}
