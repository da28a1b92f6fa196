"""Robustness of the MRCLAM replay to badly ordered and incomplete data.

Two kinds of tests:

- property tests (hypothesis) of the schedule on synthetic logs with arbitrary
  timestamps: out of order, duplicated, before the first odometry record, after
  the last, groups straddling estimate instants, gaps;
- seeded perturbations of a 90 s stretch of Dataset 6 written back to files in the
  MRCLAM format (shuffled and duplicated rows, jittered times, deleted stretches,
  measurements outside the odometry's span, ground truth ending early), replayed
  end to end with few particles: no exception, finite estimates, accuracy close to
  the unperturbed stretch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coopnav_env.mrclam import ReplayConfig, default_data_dir, load_dataset, replay, resolve_dataset_dir, score_all
from coopnav_env.mrclam.loader import MrclamDataset, RobotLog
from coopnav_env.mrclam.schedule import OdometryIntegral, build_schedule

DATASET6 = resolve_dataset_dir(default_data_dir(), 6)
needs_data = pytest.mark.skipif(not (DATASET6 / "Barcodes.dat").is_file(), reason=f"MRCLAM Dataset 6 not found at {DATASET6}")


# ---------------------------------------------------------------- schedule properties (synthetic)


def _log(subject: int, odometry_times: list[float], meas_times: list[float], seen: list[int]) -> RobotLog:
    """A robot log built directly, bypassing the loader's sorting: the schedule must not rely on it."""
    odometry = np.column_stack([odometry_times, np.full(len(odometry_times), 0.2), np.full(len(odometry_times), 0.1)])
    times = np.asarray(meas_times, dtype=np.float64)
    # Group boundaries where the time changes, as the loader would build them, but on unsorted times.
    starts = np.flatnonzero(np.concatenate([[True], np.diff(times) != 0])) if times.size else np.zeros(0, dtype=np.int64)
    return RobotLog(
        subject=subject,
        groundtruth=np.array([[-1.0, 0.0, 0.0, 0.0], [100.0, 1.0, 0.0, 0.0]]),
        odometry=odometry,
        meas_time=times,
        meas_subject=np.asarray(seen, dtype=np.int64),
        meas_range=np.full(times.size, 2.0),
        meas_bearing=np.zeros(times.size),
        group_start=np.append(starts, times.size).astype(np.int64),
        dropped_unknown=0,
        odometry_reordered=0,
    )


times_st = st.floats(min_value=-2.0, max_value=12.0, allow_nan=False)


@st.composite
def synthetic_dataset(draw: st.DrawFn) -> MrclamDataset:
    robots = []
    for subject in (1, 2, 3):
        odometry = draw(st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), min_size=1, max_size=30))
        # Coarse times make duplicates and ties across robots likely.
        meas = draw(st.lists(times_st.map(lambda t: round(t, 2)), max_size=40))
        seen = draw(st.lists(st.integers(1, 5), min_size=len(meas), max_size=len(meas)))
        robots.append(_log(subject, odometry, meas, seen))
    return MrclamDataset(
        path=Path("synthetic"),
        t0_unix_s=0.0,
        barcode_to_subject={s: s for s in range(1, 6)},
        landmark_subjects=np.array([4, 5]),
        landmark_xy=np.array([[0.0, 0.0], [3.0, 0.0]]),
        robots=tuple(robots),
    )


@settings(max_examples=150, deadline=None)
@given(synthetic_dataset(), st.sampled_from([0.01, 0.05, 0.3]), st.sampled_from([0.1, 0.2, 1.0]))
def test_schedule_is_monotone_whatever_the_order(dataset: MrclamDataset, window: float, period: float) -> None:
    schedule = build_schedule(dataset, OdometryIntegral(dataset, 0.2, 0.93, 0.93), window, period)
    assert np.all(schedule.duration >= 0.0), "a robot's clock ran backwards"
    assert np.all(np.diff(schedule.target, axis=0) >= 0.0)
    assert np.all(np.isfinite(schedule.displacement))
    assert np.all(np.diff(schedule.estimate_times) > 0)
    for b, log in enumerate(dataset.robots):  # every group applied exactly once
        used = np.sort(schedule.group[:, b][schedule.group[:, b] >= 0])
        np.testing.assert_array_equal(used, np.arange(log.n_groups))
        # A group is applied at its own time, clamped into the run (never extrapolated backwards).
        rows = np.flatnonzero(schedule.group[:, b] >= 0)
        applied = schedule.target[rows, b]
        own = np.clip(log.meas_time[log.group_start[schedule.group[rows, b]]], 0.0, schedule.estimate_times[-1])
        assert np.all(applied >= own - 1e-12)


def test_schedule_regression_negative_duration() -> None:
    """The pattern of the bug report: a robot whose target times would run 728.000, 728.005, 728.001."""
    robot_a = _log(1, [0.0, 729.0], [728.000, 728.001, 728.150], [4, 5, 4])
    robot_b = _log(2, [0.0, 729.0], [728.005, 728.006], [4, 5])
    robot_c = _log(3, [0.0, 729.0], [727.999, 728.004, 728.001], [4, 5, 4])  # out of order
    barcodes = {s: s for s in range(1, 6)}
    dataset = MrclamDataset(Path("x"), 0.0, barcodes, np.array([4, 5]), np.zeros((2, 2)), (robot_a, robot_b, robot_c))
    schedule = build_schedule(dataset, OdometryIntegral(dataset, 0.2, 1.0, 1.0), 0.05, 0.2)
    assert schedule.duration.min() >= 0.0


def test_odometry_integral_is_clamped_to_its_span() -> None:
    log = _log(1, [1.0, 2.0, 3.0], [], [])
    dataset = MrclamDataset(Path("x"), 0.0, {1: 1}, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), (log,))
    integral = OdometryIntegral(dataset, 0.0, 1.0, 1.0)
    values = integral.at(0, np.array([-5.0, 1.0, 2.0, 3.0, 50.0]))
    np.testing.assert_allclose(values[:, 0], [0.0, 0.0, 0.2, 0.4, 0.4])  # still before, stopped after


def test_uncovered_time_counts_holes_and_the_end() -> None:
    log = _log(1, [0.0, 0.5, 4.0, 4.5], [], [])  # a 3.5 s hole between 0.5 and 4.0
    dataset = MrclamDataset(Path("x"), 0.0, {1: 1}, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), (log,))
    integral = OdometryIntegral(dataset, 0.0, 1.0, 1.0, hold_s=1.0)
    values = integral.uncovered(0, np.array([0.0, 1.4, 2.0, 4.2, 5.5, 7.5]))
    np.testing.assert_allclose(values, [0.0, 0.0, 0.5, 2.5, 2.5, 4.5])


# ---------------------------------------------------------------- perturbed Dataset 6 stretches

START_S, LENGTH_S, PARTICLES = 200.0, 90.0, 200
HEADER = "# perturbed copy of a Dataset 6 stretch (test data)\n"


@pytest.fixture(scope="module")
def stretch() -> dict[str, np.ndarray]:
    """Raw rows (Unix times) of Dataset 6 within [START_S, START_S + LENGTH_S] of its first odometry record."""
    tables = {name: np.loadtxt(DATASET6 / name, comments="#", ndmin=2) for name in ("Barcodes.dat", "Landmark_Groundtruth.dat")}
    t0 = min(float(np.loadtxt(DATASET6 / f"Robot{i}_Odometry.dat", comments="#", skiprows=4, max_rows=1)[0]) for i in range(1, 6))
    for i in range(1, 6):
        for kind in ("Groundtruth", "Odometry", "Measurement"):
            rows = np.loadtxt(DATASET6 / f"Robot{i}_{kind}.dat", comments="#", ndmin=2)
            inside = (rows[:, 0] >= t0 + START_S) & (rows[:, 0] < t0 + START_S + LENGTH_S)
            tables[f"Robot{i}_{kind}.dat"] = rows[inside]
    return tables


def _write(tables: dict[str, np.ndarray], directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.items():
        integer = name in ("Barcodes.dat",)
        fmt = "%d" if integer else ["%.3f", "%d", "%.3f", "%.3f"] if "Measurement" in name else "%.6f"
        if name == "Landmark_Groundtruth.dat":
            fmt = ["%d", "%.8f", "%.8f", "%.8f", "%.8f"]
        np.savetxt(directory / name, rows, fmt=fmt, header=HEADER.strip("# \n"), comments="# ")
    return directory


def _shuffle_duplicate(tables: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    out = dict(tables)
    for name, rows in tables.items():
        if name.startswith("Robot"):
            extra = rows[rng.choice(len(rows), size=len(rows) // 20)]
            out[name] = rng.permutation(np.vstack([rows, extra]))
    return out


def _jitter(tables: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Timestamps moved by up to +-5 ms: reorders neighbours and splits simultaneous detections apart."""
    out = dict(tables)
    for name, rows in tables.items():
        if name.startswith("Robot") and "Groundtruth" not in name:
            rows = rows.copy()
            rows[:, 0] += rng.uniform(-0.005, 0.005, len(rows))
            out[name] = rows
    return out


def _holes(
    tables: dict[str, np.ndarray], rng: np.random.Generator, streams: tuple[str, ...], length_s: float
) -> dict[str, np.ndarray]:
    """A hole of ``length_s`` in the given streams of every robot (at a random time each), and 10% of measurements gone."""
    out = dict(tables)
    for i in range(1, 6):
        t_hole = float(tables[f"Robot{i}_Odometry.dat"][0, 0]) + rng.uniform(10.0, LENGTH_S - 10.0)
        for kind in streams:
            rows = tables[f"Robot{i}_{kind}.dat"]
            keep = (rows[:, 0] < t_hole) | (rows[:, 0] > t_hole + length_s)
            if kind == "Measurement":
                keep &= rng.random(len(rows)) > 0.1
            out[f"Robot{i}_{kind}.dat"] = rows[keep]
    return out


def _delete_measurements(tables: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    return _holes(tables, rng, ("Measurement",), 5.0)


def _delete_everything(tables: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Odometry too: the motion over the hole is unknown, so accuracy is lost for a while after it."""
    return _holes(tables, rng, ("Groundtruth", "Odometry", "Measurement"), 2.0)


def _outside_span(tables: dict[str, np.ndarray], rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Measurements before the first and after the last odometry record; robot 2's ground truth ends early."""
    out = dict(tables)
    for i in range(1, 6):
        odometry, meas = tables[f"Robot{i}_Odometry.dat"], tables[f"Robot{i}_Measurement.dat"]
        early, late = meas[:3].copy(), meas[-3:].copy()
        early[:, 0] = odometry[:, 0].min() - rng.uniform(0.1, 2.0, 3)
        late[:, 0] = odometry[:, 0].max() + rng.uniform(0.1, 2.0, 3)
        out[f"Robot{i}_Measurement.dat"] = np.vstack([early, meas, late])
    gt = tables["Robot2_Groundtruth.dat"]
    out["Robot2_Groundtruth.dat"] = gt[: len(gt) * 2 // 3]
    return out


def _score(directory: Path) -> tuple[np.ndarray, float]:
    dataset = load_dataset(directory)
    result = replay(dataset, "landmarks", np.random.default_rng(0), ReplayConfig(n_particles=PARTICLES))
    assert np.all(np.isfinite(result.estimates)) and np.all(np.isfinite(result.covariances))
    scores = score_all(dataset, result.times, result.estimates, result.covariances)
    return np.array([s.rmse_m for s in scores]), float(np.median([s.nees_median for s in scores]))


@pytest.fixture(scope="module")
def baseline(stretch: dict[str, np.ndarray], tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    return _score(_write(stretch, tmp_path_factory.mktemp("base")))[0]


# Perturbation, allowed rise of the mean RMSE [m], allowed worst robot [m]. Reordering and jitter keep the
# information: filter noise only. A hole in the odometry loses it: the robot may have turned unseen.
PERTURBATIONS = [
    (_shuffle_duplicate, 0.03, 0.3),
    (_jitter, 0.03, 0.3),
    (_delete_measurements, 0.04, 0.3),
    (_outside_span, 0.03, 0.3),
    (_delete_everything, 0.04, 0.3),  # fails with a gap std linear in each step's share of the hole (robot 1: 0.34 m)
]


@needs_data
@pytest.mark.parametrize(("perturb", "mean_rise", "worst"), PERTURBATIONS, ids=[p[0].__name__ for p in PERTURBATIONS])
@pytest.mark.parametrize("seed", [0, 1])
def test_perturbed_stretch_replays_close_to_the_original(  # type: ignore[no-untyped-def]
    stretch: dict[str, np.ndarray], baseline: np.ndarray, perturb, mean_rise: float, worst: float, seed: int, tmp_path: Path
) -> None:
    rmse, nees_median = _score(_write(perturb(stretch, np.random.default_rng(seed)), tmp_path / "perturbed"))
    assert np.all(np.isfinite(rmse)) and np.isfinite(nees_median)
    assert rmse.mean() <= baseline.mean() + mean_rise, (rmse.round(3), baseline.round(3))
    assert rmse.max() <= worst, (rmse.round(3), baseline.round(3))


@needs_data
def test_stretch_baseline_is_sane(baseline: np.ndarray) -> None:
    assert baseline.mean() < 0.25  # the guard above compares against a working filter, not a lost one
