"""MRCLAM loader and replay on real data (skipped when the dataset is absent).

The data is looked up at ``<repo>/../shared/data/mrclam`` or ``$COOPNAV_MRCLAM_DIR``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coopnav_env.filter.localization import Term, select_terms
from coopnav_env.mrclam import MrclamFormatError, ReplayConfig, default_data_dir, load_dataset, replay, score_all
from coopnav_env.mrclam.cli import main
from coopnav_env.mrclam.loader import read_table, resolve_dataset_dir
from coopnav_env.mrclam.metrics import groundtruth_at, raw_dead_reckoning
from coopnav_env.mrclam.replay import initial_poses
from coopnav_env.mrclam.schedule import OdometryIntegral, build_schedule

DATASET6 = resolve_dataset_dir(default_data_dir(), 6)
needs_data = pytest.mark.skipif(not (DATASET6 / "Barcodes.dat").is_file(), reason=f"MRCLAM Dataset 6 not found at {DATASET6}")


@pytest.fixture(scope="module")
def dataset6():  # type: ignore[no-untyped-def]
    return load_dataset(DATASET6)


# ---------------------------------------------------------------- format errors (no data needed)


def test_malformed_row_names_file_and_line(tmp_path: Path) -> None:
    bad = tmp_path / "Robot1_Odometry.dat"
    bad.write_text("# header\n# Time [s] v w\n1.0 0.1 0.0\n1.1 0.1 oops\n1.2 0.1 0.0\n")
    with pytest.raises(MrclamFormatError, match=r"Robot1_Odometry\.dat:4: not a number: 'oops'") as info:
        read_table(bad, 3)
    assert info.value.line == 4


def test_wrong_column_count_names_line(tmp_path: Path) -> None:
    bad = tmp_path / "Barcodes.dat"
    bad.write_text("# Subject # Barcode #\n1 5\n2 14 99\n")
    with pytest.raises(MrclamFormatError, match=r"Barcodes\.dat:3: expected 2 columns, got 3"):
        read_table(bad, 2)


def test_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(MrclamFormatError, match=r"Barcodes\.dat: file not found"):
        load_dataset(tmp_path)


def test_empty_file_is_named(tmp_path: Path) -> None:
    for text in ("", "# only a header\n# Time [s] v w\n\n"):
        empty = tmp_path / "Robot3_Odometry.dat"
        empty.write_text(text)
        with pytest.raises(MrclamFormatError, match=r"Robot3_Odometry\.dat: empty file"):
            read_table(empty, 3)


def test_text_in_a_number_column_names_line_after_comments(tmp_path: Path) -> None:
    bad = tmp_path / "Robot5_Measurement.dat"
    bad.write_text("# a\n# b\n\n1.0 14 2.0 0.1  # trailing comment\n1.1 14 two 0.1\n")
    with pytest.raises(MrclamFormatError, match=r"Robot5_Measurement\.dat:5: not a number: 'two'"):
        read_table(bad, 4)


def test_non_integer_barcode_names_the_file_line(tmp_path: Path) -> None:
    (tmp_path / "Barcodes.dat").write_text("# Subject # Barcode #\n1 5\n2 14\n3 41.5\n")
    with pytest.raises(MrclamFormatError, match=r"Barcodes\.dat:4: subject/barcode column holds a non-integer"):
        load_dataset(tmp_path)


def test_missing_robot_file_is_named(tmp_path: Path) -> None:
    (tmp_path / "Barcodes.dat").write_text("1 5\n6 63\n")
    (tmp_path / "Landmark_Groundtruth.dat").write_text("6 0.5 0.5 0.0 0.0\n")
    with pytest.raises(MrclamFormatError, match=r"Robot1_Groundtruth\.dat: file not found"):
        load_dataset(tmp_path)


def test_non_finite_value_is_rejected(tmp_path: Path) -> None:
    bad = tmp_path / "Robot2_Groundtruth.dat"
    bad.write_text("1.0 0 0 0\n2.0 nan 0 0\n")
    with pytest.raises(MrclamFormatError, match=r"Robot2_Groundtruth\.dat:2: non-finite"):
        read_table(bad, 4)


# ---------------------------------------------------------------- helpers (no data needed)


def test_select_terms_several_beacons_and_beacon_first() -> None:
    n_beacons, n_robots = 3, 2
    visible = np.zeros((n_beacons + n_robots, n_beacons + n_robots), dtype=bool)
    visible[3, 1] = True  # robot 0 sees beacon 1
    visible[3, 4] = True  # robot 0 sees robot 1
    assert select_terms(visible, 0, "beacon_first", n_beacons=n_beacons) == [Term(1, True)]
    assert select_terms(visible, 0, "all", n_beacons=n_beacons) == [Term(1, True), Term(4, True)]
    # Robot 1 sees no beacon, so the paper's rule falls back to the teammate that saw it.
    assert select_terms(visible, 1, "beacon_first", n_beacons=n_beacons) == [Term(3, False)]
    assert select_terms(visible, 1, "beacon_only", n_beacons=n_beacons) == []


# ---------------------------------------------------------------- loader on Dataset 6


@needs_data
def test_counts_and_barcode_mapping(dataset6) -> None:  # type: ignore[no-untyped-def]
    d = dataset6
    assert len(d.robots) == 5
    assert len(d.barcode_to_subject) == 20
    assert d.barcode_to_subject[5] == 1 and d.barcode_to_subject[63] == 6 and d.barcode_to_subject[25] == 20
    assert d.landmark_subjects.tolist() == list(range(6, 21))
    np.testing.assert_allclose(d.landmark_xy[0], [0.58831396, -4.28264845])
    # Rows in the files minus the dropped unknown barcodes (43 once in robot 1, 34 twice in 3, 50 thrice in 4).
    assert [r.dropped_unknown for r in d.robots] == [1, 0, 2, 3, 0]
    assert [r.meas_time.size for r in d.robots] == [1941, 4031, 5625, 2396, 5378]
    assert [r.odometry.shape[0] for r in d.robots] == [61785, 65005, 61158, 52916, 60567]
    for log in d.robots:
        assert set(np.unique(log.meas_subject)) <= set(range(1, 21))
        assert log.subject not in log.meas_subject  # a robot never reports its own barcode
    robot_seen = np.concatenate([r.meas_subject[r.meas_subject <= 5] for r in d.robots])
    assert robot_seen.size > 3000  # robot-to-robot detections exist for the cooperative modes


@needs_data
def test_alignment_and_groups(dataset6) -> None:  # type: ignore[no-untyped-def]
    d = dataset6
    assert min(r.odometry[0, 0] for r in d.robots) == 0.0  # t = 0 is the first odometry record
    for log in d.robots:
        assert log.groundtruth[0, 0] < 0.0  # ground truth starts before odometry
        assert np.all(np.diff(log.odometry[:, 0]) >= 0) and np.all(np.diff(log.meas_time) >= 0)
        starts = log.group_start
        assert starts[0] == 0 and starts[-1] == log.meas_time.size
        for j in range(0, log.n_groups, 97):
            times = log.meas_time[starts[j] : starts[j + 1]]
            assert np.all(times == times[0])
            if j + 1 < log.n_groups:
                assert log.meas_time[starts[j + 1]] > times[0]
    # Measured ranges agree with ground truth to the sensor's accuracy: the streams share one clock.
    log = d.robots[2]
    landmark = log.meas_subject >= 6
    truth, valid = groundtruth_at(log, log.meas_time[landmark])
    xy = d.landmark_xy[log.meas_subject[landmark] - 6]
    error = log.meas_range[landmark][valid] - np.hypot(*(xy[valid] - truth[valid, :2]).T)
    assert abs(np.median(error)) < 0.05 and np.median(np.abs(error)) < 0.15


@needs_data
def test_groundtruth_gaps_are_not_scored(dataset6) -> None:  # type: ignore[no-untyped-def]
    log = dataset6.robots[3]  # robot 4: the Vicon lost it twice for ~2 s
    gaps = np.diff(log.groundtruth[:, 0])
    k = int(np.argmax(gaps))
    assert gaps[k] > 1.0
    times = np.array([log.groundtruth[k, 0] + 0.5 * gaps[k], log.groundtruth[k, 0] - 1.0, log.groundtruth[-1, 0] + 5.0])
    _, valid = groundtruth_at(log, times)
    assert valid.tolist() == [False, True, False]


@needs_data
def test_schedule_is_causal(dataset6) -> None:  # type: ignore[no-untyped-def]
    config = ReplayConfig()
    odometry = OdometryIntegral(dataset6, config.odometry_delay_s, config.speed_scale, config.turn_scale)
    schedule = build_schedule(dataset6, odometry, config.batch_window_s, config.estimate_period_s)
    assert np.all(schedule.duration >= 0)
    assert np.all(np.diff(schedule.estimate_times) > 0)
    used = schedule.group[schedule.group >= 0]
    assert used.size == sum(r.n_groups for r in dataset6.robots)  # every group applied exactly once
    span = schedule.target.max(axis=1) - schedule.target.min(axis=1)
    assert np.all(span[~schedule.is_estimate] <= config.batch_window_s + 1e-9)


# ---------------------------------------------------------------- replay on Dataset 6


@needs_data
def test_replay_first_minutes_beats_dead_reckoning(dataset6) -> None:  # type: ignore[no-untyped-def]
    end = 180.0
    result = replay(dataset6, "landmarks", np.random.default_rng(0), ReplayConfig(n_particles=200), end_time_s=end)
    assert result.times[-1] <= end + 1e-9 and result.times.size > 800
    pf = score_all(dataset6, result.times, result.estimates, result.covariances)
    start = initial_poses(dataset6)
    raw = np.stack([raw_dead_reckoning(log, start[b], result.times) for b, log in enumerate(dataset6.robots)], axis=1)
    dead = score_all(dataset6, result.times, raw, None)
    pf_rmse = np.mean([s.rmse_m for s in pf])
    assert pf_rmse < 0.25
    assert pf_rmse < 0.25 * np.mean([s.rmse_m for s in dead])
    assert all(s.heading_error_rad < 0.15 for s in pf)
    assert result.terms_used[:, 0].min() > 50 and result.terms_used[:, 1].sum() == 0  # landmarks only


@needs_data
def test_cooperative_uses_teammates(dataset6) -> None:  # type: ignore[no-untyped-def]
    result = replay(dataset6, "cooperative", np.random.default_rng(1), ReplayConfig(n_particles=200), end_time_s=120.0)
    assert result.terms_used[:, 1].sum() > 100
    assert np.mean([s.rmse_m for s in score_all(dataset6, result.times, result.estimates, result.covariances)]) < 0.25


@needs_data
def test_cli_writes_json_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["--data", str(DATASET6), "--mode", "beacon_first", "--particles", "100", "--end", "40", "--out", str(out), "--quiet"]
    code = main(args)
    assert code == 0
    import json

    report = json.loads((out / "results.json").read_text())
    assert set(report["summary"]) == {"beacon_first", "dead_reckoning", "dead_reckoning_corrected"}
    assert len(report["summary"]["beacon_first"]["rmse_m_per_robot"]) == 5
    assert (out / "trajectories_beacon_first.png").stat().st_size > 10_000
    assert (out / "errors_beacon_first.png").stat().st_size > 10_000


@needs_data
@pytest.mark.slow
def test_full_dataset6_targets(dataset6) -> None:  # type: ignore[no-untyped-def]
    """The acceptance figures of issue 12 on the whole of Dataset 6, 500 particles, 3 seeds, every mode."""
    means = {}
    for mode in ("landmarks", "cooperative", "beacon_first"):
        rmse = []
        for seed in (0, 1, 2):
            result = replay(dataset6, mode, np.random.default_rng(seed), ReplayConfig(n_particles=500))
            scores = score_all(dataset6, result.times, result.estimates, result.covariances)
            rmse.append(np.mean([s.rmse_m for s in scores]))
            assert all(1.0 <= s.nees_median <= 10.0 for s in scores)
            assert np.mean([s.nees for s in scores]) < 50.0  # not dominated by lost stretches
            if mode == "landmarks":
                assert max(s.rmse_m for s in scores) <= 0.25
        means[mode] = float(np.mean(rmse))
    assert means["landmarks"] <= 0.20
    assert means["cooperative"] <= 0.12 and means["cooperative"] < means["landmarks"]


@needs_data
def test_kidnapped_robot_recovers(dataset6) -> None:  # type: ignore[no-untyped-def]
    """Teleport robot 3's belief by 1.8 m and 1 rad: with recovery it is found again, without it stays lost."""
    from coopnav_env.mrclam.kidnap import DEFAULT_KIDNAP, episode, error_after

    results = episode(dataset6, DEFAULT_KIDNAP, seed=0, n_particles=200, length_s=40.0)
    recovered, lost = results["with recovery"], results["without recovery"]
    assert error_after(dataset6, recovered, DEFAULT_KIDNAP, 0.0, 2.0) > 1.0  # the kidnap really moved the belief
    assert error_after(dataset6, recovered, DEFAULT_KIDNAP, 20.0, 40.0) < 0.25
    assert error_after(dataset6, lost, DEFAULT_KIDNAP, 20.0, 40.0) > 1.0
    assert recovered.injected[DEFAULT_KIDNAP.robot] > 0 and recovered.injected.sum() == recovered.injected[DEFAULT_KIDNAP.robot]
