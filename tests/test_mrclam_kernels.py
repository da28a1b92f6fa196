"""The replay's fused kernels against the numpy steps they replace.

- the measurement-step kernel (``fusion.gated_update``) gives the gate decisions, the
  updated weights, the recovery normalizer and the ESS of the per-term numpy steps;
- ``predict_estimate`` is ``predict(rows)`` then ``estimate()``, bit for bit, drawing the same numbers;
- ``resample_and_roughen`` follows the numpy resample + roughen path (same draws, same result to rounding);
- ``estimate(rows)`` in place equals the full estimate's rows;
- ``plan_terms`` (array operations + one ``select_terms`` pass per pattern) equals a per-step loop.
"""

from __future__ import annotations

import numpy as np
import pytest

from coopnav_env.filter.kinematics import UnicycleModel
from coopnav_env.filter.likelihood import MeasurementModel, term_log_likelihood
from coopnav_env.filter.particle_filter import ParticleFilter
from coopnav_env.filter.resampling import effective_sample_size, normalize_log_weights
from coopnav_env.filter.terms import select_terms
from coopnav_env.mrclam import default_data_dir, load_dataset
from coopnav_env.mrclam.fusion import N_COLUMNS, gated_update
from coopnav_env.mrclam.loader import resolve_dataset_dir
from coopnav_env.mrclam.replay import MODES, ReplayConfig, with_euclidean_ranges
from coopnav_env.mrclam.schedule import OdometryIntegral, build_schedule
from coopnav_env.mrclam.terms import entity_of_subject, plan_terms

DATASET6 = resolve_dataset_dir(default_data_dir(), 6)
needs_data = pytest.mark.skipif(not (DATASET6 / "Barcodes.dat").is_file(), reason=f"MRCLAM Dataset 6 not found at {DATASET6}")


def _filter(backend: str = "numba", seed: int = 0, n_particles: int = 200) -> ParticleFilter:
    pf = ParticleFilter(3, n_particles, np.random.default_rng(seed), backend=backend)
    pf.initialize(np.array([[0.0, 0.0, 0.1], [2.0, 1.0, -2.0], [-1.0, 3.0, 3.0]]), np.array([0.3, 0.3, 0.3]))
    pf.log_weights = normalize_log_weights(np.random.default_rng(seed + 1).normal(0.0, 1.0, pf.log_weights.shape))
    return pf


def test_gated_update_matches_the_numpy_steps() -> None:
    model = MeasurementModel(range_sigma_m=0.1, bearing_sigma_rad=0.05, outlier_probability=0.03, outlier_range_max_m=10.0)
    params = np.array([0.1, 0.05, 0.03, -np.log(10.0) - np.log(2 * np.pi), 0, 0, 0, 0, 0])
    # Robot 0: two landmark terms, the second gated (its gate above every particle's value); robot 1: a landmark
    # and a teammate term (both kept: the recovery normalizers are the landmark terms' own); robot 2: none.
    robot = np.array([0, 0, 1, 1])
    landmark = np.array([True, True, True, False])
    observes = np.array([True, True, True, False])
    anchors = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [3.0, 3.0, 0.0], [0.5, 0.5, 0.3]])
    measured = np.array([[1.4, 0.7], [9.0, -2.0], [2.2, 0.6], [1.7, -2.4]])
    extra = np.array([[0.001, 0.0], [0.002, 0.0], [0.0, 0.0], [0.05, 0.02]])
    gate = np.array([-1e9, 1e9, -1e9, -1e9])
    pf = _filter()
    prior = pf.log_weights.copy()
    table = np.zeros((4, N_COLUMNS))
    table[:, 0], table[:, 1], table[:, 2], table[:, 3:6] = robot, observes, landmark, anchors
    table[:, 6:8], table[:, 8:10], table[:, 10] = measured, extra, gate
    best, keep, log_mean, ess = np.empty(4), np.empty(4, dtype=bool), np.empty(3), np.empty(3)
    gated_update(pf.particles, pf.log_weights, table, params, best, keep, log_mean, ess, pf.rejected_updates)

    mixture = term_log_likelihood(
        model, pf.particles[robot], anchors, observes, measured[:, 0], measured[:, 1], extra_range_var=extra[:, 0]
    )
    mixture[3] = model.log_likelihood(*_errors(pf.particles[1], anchors[3], observes[3], measured[3]), *extra[3])
    np.testing.assert_allclose(best, mixture.max(axis=1), rtol=1e-12)
    assert keep.tolist() == [True, False, True, True]
    expected = prior.copy()
    expected[0] = normalize_log_weights(prior[0] + mixture[0])
    expected[1] = normalize_log_weights(prior[1] + mixture[2] + mixture[3])
    np.testing.assert_allclose(pf.log_weights, expected, rtol=0, atol=1e-10)
    # Landmark and teammate terms were fused in this step: each robot's normalizer is its landmark terms' alone.
    landmark_normalizers = [np.logaddexp.reduce(prior[0] + mixture[0]), np.logaddexp.reduce(prior[1] + mixture[2])]
    np.testing.assert_allclose(log_mean[:2], landmark_normalizers)
    assert log_mean[2] == 0.0
    np.testing.assert_allclose(ess[:2], effective_sample_size(np.exp(pf.log_weights[:2])), rtol=1e-12)
    assert ess[2] == np.inf and pf.rejected_updates.tolist() == [0, 0, 0]


def test_gated_update_landmark_only_step_gives_the_update_normalizer() -> None:
    params = np.array([0.1, 0.05, 0.03, -np.log(10.0) - np.log(2 * np.pi), 0, 0, 0, 0, 0])
    pf = _filter()
    prior = pf.log_weights.copy()
    table = np.zeros((1, N_COLUMNS))
    table[0, :8] = [2, 1, 1, 0.0, 0.0, 0.0, 3.0, 1.0]
    table[0, 10] = -np.inf
    best, keep, log_mean, ess = np.empty(1), np.empty(1, dtype=bool), np.empty(3), np.empty(3)
    gated_update(pf.particles, pf.log_weights, table, params, best, keep, log_mean, ess, pf.rejected_updates)
    model = MeasurementModel(range_sigma_m=0.1, bearing_sigma_rad=0.05, outlier_probability=0.03, outlier_range_max_m=10.0)
    mixture = model.log_likelihood(*_errors(pf.particles[2], table[0, 3:6], True, table[0, 6:8]))
    np.testing.assert_allclose(log_mean, [0.0, 0.0, np.logaddexp.reduce(prior[2] + mixture)], rtol=1e-12)


def _errors(particles: np.ndarray, anchor: np.ndarray, observes: bool, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dx, dy = anchor[0] - particles[:, 0], anchor[1] - particles[:, 1]
    direction = np.arctan2(dy, dx)
    bearing = direction - particles[:, 2] if observes else direction + np.pi - anchor[2]
    return measured[0] - np.hypot(dx, dy), np.pi - np.mod(np.pi - (measured[1] - bearing), 2 * np.pi)


def test_predict_estimate_is_predict_then_estimate() -> None:
    rows, controls, std = np.array([0, 2]), np.array([[0.3, 0.2], [-0.1, 0.5]]), np.array([[0.02, 0.05], [0.01, 0.1]])
    fused, apart = _filter(), _filter()
    mean, covariance = np.empty((3, 3)), np.empty((3, 3, 3))
    fused.predict_estimate(UnicycleModel(), controls, std, 1.0, rows, mean, covariance)
    apart.predict(UnicycleModel(), controls, std, 1.0, rows=rows)
    expected_mean, expected_covariance = apart.estimate()
    assert np.array_equal(fused.particles, apart.particles)
    assert np.array_equal(mean, expected_mean) and np.array_equal(covariance, expected_covariance)
    assert fused.rng.random() == apart.rng.random()


def test_resample_and_roughen_follows_the_numpy_path() -> None:
    fused, reference = _filter("numba"), _filter("numpy")
    ess = effective_sample_size(np.exp(fused.log_weights))
    ess[1] = np.inf  # not to consider
    mask = fused.resample_and_roughen(0.99, 0.5, np.array([0.01, 0.01, 0.005]), ess)
    expected = reference.resample_and_roughen(0.99, 0.5, np.array([0.01, 0.01, 0.005]), ess)
    assert mask.tolist() == expected.tolist() == [True, False, True]
    np.testing.assert_allclose(fused.particles, reference.particles, rtol=0, atol=1e-12)
    assert np.array_equal(fused.log_weights, reference.log_weights)
    assert fused.rng.random() == reference.rng.random()
    # Nothing below the threshold: nothing drawn, nothing moved.
    before, state = fused.particles.copy(), fused.rng.bit_generator.state
    assert not fused.resample_and_roughen(0.0, 0.5, np.zeros(3)).any()
    assert np.array_equal(fused.particles, before) and fused.rng.bit_generator.state == state


def test_estimate_of_rows_reads_them_in_place() -> None:
    pf = _filter()
    mean, covariance = pf.estimate()
    rows = np.array([2, 0])
    row_mean, row_covariance = pf.estimate(rows=rows)
    assert np.array_equal(row_mean, mean[rows]) and np.array_equal(row_covariance, covariance[rows])


def _reference_plan(dataset, schedule, rule):  # type: ignore[no-untyped-def]
    """plan_terms as a plain loop over steps: the specification the array version must equal."""
    n_landmarks, n_robots = int(dataset.landmark_subjects.size), len(dataset.robots)
    entity = entity_of_subject(dataset)
    rows = []
    for step in np.flatnonzero(~schedule.is_estimate).tolist():
        detections: dict[tuple[int, int], tuple[float, float]] = {}
        for robot in np.flatnonzero(schedule.group[step] >= 0).tolist():
            log, group = dataset.robots[robot], schedule.group[step, robot]
            for row in range(int(log.group_start[group]), int(log.group_start[group + 1])):
                target = int(entity[log.meas_subject[row]])
                if target >= 0 and target != n_landmarks + robot:
                    detections[(n_landmarks + robot, target)] = (float(log.meas_range[row]), float(log.meas_bearing[row]))
        if all(target < n_landmarks for _, target in detections):
            rows += [(step, me - n_landmarks, target, True, *measured) for (me, target), measured in detections.items()]
            continue
        visible = np.zeros((n_landmarks + n_robots,) * 2, dtype=bool)
        for observer, target in detections:
            visible[observer, target] = True
        involved = visible[n_landmarks:].any(axis=1) | visible[:, n_landmarks:].any(axis=0)
        for robot in np.flatnonzero(involved).tolist():
            me = n_landmarks + robot
            for term in select_terms(visible, robot, rule, n_beacons=n_landmarks):
                key = (me, term.anchor) if term.robot_observes else (term.anchor, me)
                rows.append((step, robot, term.anchor, term.robot_observes, *detections[key]))
    return rows


@needs_data
@pytest.mark.parametrize("rule", sorted(set(MODES.values())))
def test_plan_terms_equals_a_per_step_loop(rule: str) -> None:
    config = ReplayConfig()
    dataset = with_euclidean_ranges(load_dataset(DATASET6), config)
    odometry = OdometryIntegral(dataset, config.odometry_delay_s, config.speed_scale, config.turn_scale)
    schedule = build_schedule(dataset, odometry, config.batch_window_s, config.estimate_period_s)
    plan = plan_terms(dataset, schedule, rule, odometry)
    steps = np.repeat(np.arange(plan.offsets.size - 1), np.diff(plan.offsets))
    columns = (steps, plan.robot, plan.anchor, plan.robot_observes, plan.measured_range, plan.measured_bearing)
    assert list(zip(*(c.tolist() for c in columns), strict=True)) == _reference_plan(dataset, schedule, rule)
