"""The replay's lazy prediction: a robot is advanced only where its terms need it.

- the filter's row-restricted predict / estimate / resample equal the full ones on
  the listed rows and leave the others alone, on both backends;
- a restricted schedule moves every robot by the same exact odometry integral and
  with the same motion-noise variance as the full one (the variance is additive in
  time, so it does not depend on where the schedule cuts);
- the camera's range is a depth: the Euclidean distance is ``depth / cos(bearing)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav_env.filter.kinematics import UnicycleModel
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.mrclam.loader import MrclamDataset, RobotLog
from coopnav_env.mrclam.replay import ReplayConfig, control_std, euclidean_ranges
from coopnav_env.mrclam.schedule import OdometryIntegral, build_schedule


def _filter(backend: str, seed: int = 0) -> ParticleFilter:
    pf = ParticleFilter(4, 300, np.random.default_rng(seed), backend=backend)
    pf.initialize(np.array([[0, 0, 0], [1, 2, 3], [5, 5, -3], [-1, 0, 1]], dtype=float), np.array([0.3, 0.3, 0.2]))
    return pf


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_predict_rows_moves_the_listed_rows_like_a_predict_of_them(backend: str) -> None:
    rows = np.array([0, 2])
    controls, std = np.array([[0.3, 0.2], [-0.1, 0.5]]), np.array([[0.02, 0.05], [0.01, 0.1]])
    lazy = _filter(backend)
    before = lazy.particles.copy()
    lazy.predict(UnicycleModel(), controls, std, 1.0, rows=rows)
    # The same draws as a full predict of a filter holding only those rows (generator in the same state).
    reference = _filter(backend)
    alone = ParticleFilter(2, 300, reference.rng, backend=backend)
    alone.particles = reference.particles[rows].copy()
    alone.predict(UnicycleModel(), controls, std, 1.0)
    np.testing.assert_allclose(lazy.particles[rows], alone.particles, atol=1e-12)
    np.testing.assert_array_equal(lazy.particles[[1, 3]], before[[1, 3]])
    assert not np.allclose(lazy.particles[rows], before[rows])


def test_predict_rows_backends_agree() -> None:
    got = {}
    for backend in ("numpy", "numba"):
        pf = _filter(backend, seed=5)
        pf.predict(UnicycleModel(), np.array([[0.4, -0.3]]), np.array([[0.05, 0.05]]), 1.0, rows=np.array([3]))
        got[backend] = pf.particles
    np.testing.assert_allclose(got["numpy"], got["numba"], atol=1e-9)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_estimate_and_resample_of_rows(backend: str) -> None:
    pf = _filter(backend)
    log_likelihood = -0.5 * np.sum(pf.particles[..., :2] ** 2, axis=-1)
    pf.update(log_likelihood)
    mean, covariance = pf.estimate()
    some_mean, some_covariance = pf.estimate(rows=np.array([3, 1]))
    np.testing.assert_allclose(some_mean, mean[[3, 1]], atol=1e-12)
    np.testing.assert_allclose(some_covariance, covariance[[3, 1]], atol=1e-12)
    untouched = pf.particles[[0, 2, 3]].copy()
    considered = np.array([False, True, False, False])
    done = pf.resample(0.99, considered)  # every row is below the threshold; only row 1 may go
    assert done.tolist() == [False, True, False, False]
    np.testing.assert_array_equal(pf.particles[[0, 2, 3]], untouched)


def _robot(subject: int, times: FloatList, speeds: FloatList, turns: FloatList, meas: FloatList) -> RobotLog:
    odometry = np.column_stack([times, speeds, turns])
    meas_time = np.asarray(meas, dtype=np.float64)
    return RobotLog(
        subject=subject,
        groundtruth=np.array([[-1.0, 0.0, 0.0, 0.0], [100.0, 1.0, 0.0, 0.0]]),
        odometry=odometry,
        meas_time=meas_time,
        meas_subject=np.full(meas_time.size, 4, dtype=np.int64),
        meas_range=np.full(meas_time.size, 2.0),
        meas_bearing=np.zeros(meas_time.size),
        group_start=np.arange(meas_time.size + 1, dtype=np.int64),
        dropped_unknown=0,
        odometry_reordered=0,
    )


FloatList = list[float]


@st.composite
def varying_commands(draw: st.DrawFn) -> MrclamDataset:
    robots = []
    for subject in (1, 2):
        n = draw(st.integers(2, 25))
        gaps = draw(st.lists(st.floats(0.01, 2.5), min_size=n, max_size=n))  # gaps > 1 s leave holes
        times = np.cumsum(gaps).tolist()
        speeds = draw(st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n))
        turns = draw(st.lists(st.floats(-0.6, 0.6), min_size=n, max_size=n))
        meas = sorted(set(draw(st.lists(st.floats(0.0, 12.0).map(lambda t: round(t, 2)), max_size=30))))
        robots.append(_robot(subject, times, speeds, turns, meas))
    return MrclamDataset(Path("synthetic"), 0.0, {s: s for s in range(1, 5)}, np.array([4]), np.zeros((1, 2)), tuple(robots))


@settings(max_examples=80, deadline=None)
@given(varying_commands(), st.integers(0, 2**31 - 1))
def test_restricted_schedule_keeps_motion_and_noise_of_every_interval(dataset: MrclamDataset, seed: int) -> None:
    config = ReplayConfig()
    odometry = OdometryIntegral(dataset, config.odometry_delay_s, config.speed_scale, config.turn_scale)
    full = build_schedule(dataset, odometry, 0.05, 0.2)
    needed = np.random.default_rng(seed).random(full.target.shape) < 0.3
    lazy = full.restricted(needed, odometry)
    assert np.all(lazy.active[full.is_estimate]) and np.all(lazy.active[needed])
    assert np.all(lazy.displacement[~lazy.active] == 0.0) and np.all(lazy.duration >= 0.0)
    full_var, lazy_var = control_std(config, full) ** 2, control_std(config, lazy) ** 2
    # Between consecutive estimate instants (where both advance every robot) the moves add up to the same.
    cells = np.cumsum(np.concatenate([[0], full.is_estimate[:-1]]))
    for per_step_full, per_step_lazy in ((full.displacement, lazy.displacement), (full_var, lazy_var)):
        summed_full = np.zeros((cells[-1] + 1, *per_step_full.shape[1:]))
        summed_lazy = np.zeros_like(summed_full)
        np.add.at(summed_full, cells, per_step_full)
        np.add.at(summed_lazy, cells, per_step_lazy)
        np.testing.assert_allclose(summed_lazy, summed_full, rtol=1e-9, atol=1e-12)


def test_range_is_depth_along_the_optical_axis() -> None:
    config = ReplayConfig(range_scale=1.0)
    # A tube 3 m away, 0.5 rad off the optical axis, is 3 cos(0.5) = 2.63 m deep.
    np.testing.assert_allclose(euclidean_ranges(np.array([3.0 * np.cos(0.5)]), np.array([0.5]), config), [3.0])
    np.testing.assert_allclose(euclidean_ranges(np.array([2.0]), np.array([0.0]), ReplayConfig(range_scale=1.04)), [2.0 / 1.04])
    flat = ReplayConfig(range_is_depth=False, range_scale=1.0)
    np.testing.assert_allclose(euclidean_ranges(np.array([2.0]), np.array([0.5]), flat), [2.0])
