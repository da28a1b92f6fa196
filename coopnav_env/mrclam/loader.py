"""Read one UTIAS MRCLAM dataset (Leung et al., IJRR 2011) into aligned arrays.

All nine MRCLAM datasets share one format: whitespace separated columns, ``#``
header lines, times in Unix seconds. Files per dataset: ``Barcodes.dat``,
``Landmark_Groundtruth.dat`` and, for robots 1-5, ``Robot{i}_Groundtruth.dat``,
``Robot{i}_Odometry.dat`` and ``Robot{i}_Measurement.dat``.

The measurement files' header says "Subject #" but the column holds the
*barcode* that was seen; :func:`load_dataset` maps it to a subject (1-5 robots,
6-20 landmarks) and drops (and counts) barcodes that ``Barcodes.dat`` does not
list. Times are shifted so that ``t = 0`` is the first odometry record of any
robot (:attr:`MrclamDataset.t0_unix_s`).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray

IntArray = NDArray[np.int64]
N_ROBOTS = 5
ENV_VAR = "COOPNAV_MRCLAM_DIR"


class MrclamFormatError(ValueError):
    """A dataset file is missing or malformed; the message names the file (and line)."""

    def __init__(self, path: Path, message: str, line: int | None = None) -> None:
        where = f"{path}:{line}" if line is not None else str(path)
        super().__init__(f"{where}: {message}")
        self.path = path
        self.line = line


@dataclass(frozen=True)
class RobotLog:
    """One robot's streams, times [s] relative to :attr:`MrclamDataset.t0_unix_s`.

    Attributes:
        subject: robot subject number (1-5).
        groundtruth: ``(G, 4)`` rows ``t [s], x [m], y [m], theta [rad]`` (motion capture).
        odometry: ``(O, 3)`` rows ``t [s], v [m/s], omega [rad/s]`` (commanded velocity), time sorted.
        meas_time: ``(K,)`` measurement times [s], sorted.
        meas_subject: ``(K,)`` subject seen (1-5 robot, 6-20 landmark).
        meas_range: ``(K,)`` range [m].
        meas_bearing: ``(K,)`` bearing [rad], counter-clockwise positive in the robot frame.
        group_start: ``(J + 1,)`` measurements ``group_start[j]:group_start[j+1]`` share one instant.
        dropped_unknown: measurements dropped because their barcode is not in ``Barcodes.dat``.
        odometry_reordered: odometry rows whose timestamp was not after the previous one.
    """

    subject: int
    groundtruth: FloatArray
    odometry: FloatArray
    meas_time: FloatArray
    meas_subject: IntArray
    meas_range: FloatArray
    meas_bearing: FloatArray
    group_start: IntArray
    dropped_unknown: int
    odometry_reordered: int

    @property
    def n_groups(self) -> int:
        """Number of distinct measurement instants."""
        return int(self.group_start.size - 1)


@dataclass(frozen=True)
class MrclamDataset:
    """A whole MRCLAM dataset: barcodes, landmark map and five robot logs."""

    path: Path
    t0_unix_s: float
    barcode_to_subject: dict[int, int]
    landmark_subjects: IntArray  # (L,) subjects 6-20
    landmark_xy: FloatArray  # (L, 2) [m]
    robots: tuple[RobotLog, ...]

    @property
    def end_time_s(self) -> float:
        """Last odometry or measurement time of any robot [s]."""
        ends = [max(r.odometry[-1, 0], r.meas_time[-1] if r.meas_time.size else 0.0) for r in self.robots]
        return float(max(ends))


def read_table(path: Path, n_columns: int) -> FloatArray:
    """Numeric rows of a ``#``-commented, whitespace separated file.

    Raises:
        MrclamFormatError: missing file, wrong column count, a non-number or non-finite value,
            naming the 1-based line.
    """
    if not path.is_file():
        raise MrclamFormatError(path, "file not found")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an empty file warns; the slow path below names it
            fast = np.loadtxt(path, comments="#", ndmin=2)
    except ValueError:
        fast = None
    if fast is not None and fast.shape[0] > 0 and fast.shape[1] == n_columns and np.isfinite(fast).all():
        return fast
    # The slow path exists only to name the offending line.
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    with path.open(encoding="ascii", errors="replace") as handle:
        for number, line in enumerate(handle, start=1):
            fields = line.split("#", 1)[0].split()
            if not fields:
                continue
            if len(fields) != n_columns:
                raise MrclamFormatError(path, f"expected {n_columns} columns, got {len(fields)}: {line.strip()!r}", number)
            rows.append(fields)
            line_numbers.append(number)
    if not rows:
        raise MrclamFormatError(path, "empty file: no data rows")
    try:
        table = np.array(rows, dtype=np.float64)
    except ValueError:
        table = _locate_bad_value(path, rows, line_numbers)
    bad = ~np.isfinite(table).all(axis=1)
    if bad.any():
        raise MrclamFormatError(path, "non-finite value", line_numbers[int(np.argmax(bad))])
    return table


def _locate_bad_value(path: Path, rows: list[list[str]], line_numbers: list[int]) -> FloatArray:
    for fields, number in zip(rows, line_numbers, strict=True):
        for field in fields:
            try:
                float(field)
            except ValueError:
                raise MrclamFormatError(path, f"not a number: {field!r}", number) from None
    raise AssertionError("unreachable: numpy rejected rows that float() accepts")


DATA_HELP = "MRCLAM or dataset folder (default: $COOPNAV_MRCLAM_DIR, else ../shared/data/mrclam)"
"""Help text of every replay command's ``--data`` option."""


def default_data_dir() -> Path:
    """``$COOPNAV_MRCLAM_DIR`` if set, else ``<repo root>/../shared/data/mrclam``."""
    override = os.environ.get(ENV_VAR)
    if override:
        return Path(override)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "mrclam"


def resolve_dataset_dir(path: Path | str, number: int = 6) -> Path:
    """``path`` itself if it holds ``Barcodes.dat``, else ``path/MRCLAM_Dataset{number}``."""
    path = Path(path)
    return path if (path / "Barcodes.dat").is_file() else path / f"MRCLAM_Dataset{number}"


def _data_line(path: Path, row: int) -> int:
    """1-based line number of data row ``row`` (0-based, comments and blank lines skipped)."""
    with path.open(encoding="ascii", errors="replace") as handle:
        seen = -1
        for number, line in enumerate(handle, start=1):
            if line.split("#", 1)[0].split():
                seen += 1
                if seen == row:
                    return number
    raise AssertionError(f"unreachable: {path} has no data row {row}")


def _as_int(path: Path, column: FloatArray, per_row: int = 1) -> IntArray:
    """``column`` as integers; ``per_row`` values of it come from each data row (for the line number)."""
    bad = column != np.round(column)
    if bad.any():
        index = int(np.argmax(bad))
        message = f"subject/barcode column holds a non-integer: {column[index]!r}"
        raise MrclamFormatError(path, message, _data_line(path, index // per_row))
    return column.astype(np.int64)


def _read_robot(directory: Path, subject: int, barcodes: dict[int, int]) -> RobotLog:
    gt_path = directory / f"Robot{subject}_Groundtruth.dat"
    groundtruth = read_table(gt_path, 4)
    groundtruth = groundtruth[np.argsort(groundtruth[:, 0], kind="stable")]
    odometry = read_table(directory / f"Robot{subject}_Odometry.dat", 3)
    reordered = int(np.sum(np.diff(odometry[:, 0]) <= 0))
    odometry = odometry[np.argsort(odometry[:, 0], kind="stable")]
    meas_path = directory / f"Robot{subject}_Measurement.dat"
    meas = read_table(meas_path, 4)
    _as_int(meas_path, meas[:, 1])  # checked before sorting, so the error names the file's line
    meas = meas[np.argsort(meas[:, 0], kind="stable")]
    seen = _as_int(meas_path, meas[:, 1])
    subjects = np.array([barcodes.get(int(b), -1) for b in seen], dtype=np.int64)
    known = subjects > 0
    meas = meas[known]
    times = meas[:, 0].copy()
    _, starts = np.unique(times, return_index=True)
    return RobotLog(
        subject=subject,
        groundtruth=groundtruth,
        odometry=odometry,
        meas_time=times,
        meas_subject=subjects[known],
        meas_range=meas[:, 2].copy(),
        meas_bearing=meas[:, 3].copy(),
        group_start=np.append(starts, times.size).astype(np.int64),
        dropped_unknown=int(np.sum(~known)),
        odometry_reordered=reordered,
    )


def _shifted(log: RobotLog, t0: float) -> RobotLog:
    groundtruth = log.groundtruth.copy()
    odometry = log.odometry.copy()
    groundtruth[:, 0] -= t0
    odometry[:, 0] -= t0
    return replace(log, groundtruth=groundtruth, odometry=odometry, meas_time=log.meas_time - t0)


def load_dataset(directory: Path | str) -> MrclamDataset:
    """Load one MRCLAM dataset folder (e.g. ``.../MRCLAM_Dataset6``).

    Raises:
        MrclamFormatError: for a missing or malformed file.
    """
    directory = Path(directory)
    barcode_path = directory / "Barcodes.dat"
    barcode_table = _as_int(barcode_path, read_table(barcode_path, 2).ravel(), per_row=2).reshape(-1, 2)
    barcodes = {int(b): int(s) for s, b in barcode_table}
    if len(barcodes) != len(barcode_table):
        raise MrclamFormatError(barcode_path, "a barcode is listed twice")
    landmark_path = directory / "Landmark_Groundtruth.dat"
    landmarks = read_table(landmark_path, 5)
    raw = [_read_robot(directory, i, barcodes) for i in range(1, N_ROBOTS + 1)]
    t0 = min(float(r.odometry[0, 0]) for r in raw)
    robots = tuple(_shifted(r, t0) for r in raw)
    return MrclamDataset(
        path=directory,
        t0_unix_s=t0,
        barcode_to_subject=barcodes,
        landmark_subjects=_as_int(landmark_path, landmarks[:, 0]),
        landmark_xy=landmarks[:, 1:3].copy(),
        robots=robots,
    )
