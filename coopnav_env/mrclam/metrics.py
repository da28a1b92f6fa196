"""Scores of a replay against motion-capture ground truth, per robot.

Ground truth is interpolated to the estimate times and used only where it
exists: inside its time span and between two samples at most
``max_gap_s`` apart (the Vicon loses robots now and then).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.mrclam.loader import MrclamDataset, RobotLog


@dataclass(frozen=True)
class RobotScore:
    """One robot's figures over the scored times.

    Attributes:
        rmse_m: position RMSE [m].
        heading_error_rad: mean absolute heading error [rad].
        nees: mean normalized estimation error squared of (x, y, theta) (3 for a consistent filter).
        nees_median: its median (the mean is dominated by the worst moments).
        scored_s: time with ground truth [s].
        no_measurement_share: share of 1 s bins with no measurement (landmark or robot) by the robot.
        no_landmark_share: share of 1 s bins in which the robot saw no landmark.
        longest_blind_s: longest interval without a landmark measurement [s].
    """

    rmse_m: float
    heading_error_rad: float
    nees: float
    nees_median: float
    scored_s: float
    no_measurement_share: float
    no_landmark_share: float
    longest_blind_s: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


def groundtruth_at(log: RobotLog, times: FloatArray, max_gap_s: float = 0.5) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Interpolated ground truth ``(T, 3)`` at ``times`` [s] and where it is valid ``(T,)``."""
    gt = log.groundtruth
    k = np.searchsorted(gt[:, 0], times, side="right")
    inside = (k > 0) & (k < gt.shape[0])
    k = np.clip(k, 1, gt.shape[0] - 1)
    valid = inside & (gt[k, 0] - gt[k - 1, 0] <= max_gap_s)
    heading = wrap_angle(np.interp(times, gt[:, 0], np.unwrap(gt[:, 3])))
    poses = np.column_stack([np.interp(times, gt[:, 0], gt[:, 1]), np.interp(times, gt[:, 0], gt[:, 2]), heading])
    return poses, valid


def _blind_figures(log: RobotLog, start: float, end: float, n_landmark_min: int = 6) -> tuple[float, float, float]:
    bins = np.arange(np.floor(start), np.ceil(end) + 1.0)
    inside = (log.meas_time >= start) & (log.meas_time <= end)
    any_hist, _ = np.histogram(log.meas_time[inside], bins)
    landmark = inside & (log.meas_subject >= n_landmark_min)
    landmark_hist, _ = np.histogram(log.meas_time[landmark], bins)
    marks = np.concatenate([[start], log.meas_time[landmark], [end]])
    return float(np.mean(any_hist == 0)), float(np.mean(landmark_hist == 0)), float(np.max(np.diff(marks)))


def score_robot(
    log: RobotLog, times: FloatArray, estimates: FloatArray, covariances: FloatArray | None = None
) -> RobotScore:
    """Score one robot's estimates ``(T, 3)`` (and covariances ``(T, 3, 3)`` for NEES)."""
    truth, valid = groundtruth_at(log, times)
    if not valid.any():
        raise ValueError(f"robot {log.subject}: no ground truth at any estimate time")
    error = estimates[valid] - truth[valid]
    error[:, 2] = wrap_angle(error[:, 2])
    rmse = float(np.sqrt(np.mean(np.sum(error[:, :2] ** 2, axis=1))))
    nees = nees_median = float("nan")
    if covariances is not None:
        # A tiny floor keeps a collapsed cloud (singular covariance) invertible.
        cov = covariances[valid] + 1e-9 * np.eye(3)
        values = np.einsum("ti,ti->t", error, np.linalg.solve(cov, error[..., None])[..., 0])
        nees, nees_median = float(np.mean(values)), float(np.median(values))
    period = float(np.median(np.diff(times))) if times.size > 1 else 0.0
    no_meas, no_landmark, blind = _blind_figures(log, float(times[0]), float(times[-1]))
    return RobotScore(
        rmse_m=rmse,
        heading_error_rad=float(np.mean(np.abs(error[:, 2]))),
        nees=nees,
        nees_median=nees_median,
        scored_s=float(valid.sum()) * period,
        no_measurement_share=no_meas,
        no_landmark_share=no_landmark,
        longest_blind_s=blind,
    )


def raw_dead_reckoning(log: RobotLog, start_pose: FloatArray, times: FloatArray) -> FloatArray:
    """Uncorrected odometry (no latency, no scale) integrated from ``start_pose``, at ``times`` ``(T, 3)``.

    Closed form: headings are a cumulative sum, positions a cumulative sum of exact arcs.
    """
    od = log.odometry
    t = np.concatenate([[0.0], od[:, 0]]) if od[0, 0] > 0 else od[:, 0]
    rates = np.vstack([np.zeros((1, 2)), od[:, 1:3]]) if od[0, 0] > 0 else od[:, 1:3]
    dt = np.diff(t)
    dtheta = rates[:-1, 1] * dt
    theta = start_pose[2] + np.concatenate([[0.0], np.cumsum(dtheta)])
    chord = rates[:-1, 0] * dt * np.sinc(dtheta / (2.0 * np.pi))
    mid = theta[:-1] + 0.5 * dtheta
    x = start_pose[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
    y = start_pose[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
    return np.column_stack([np.interp(times, t, x), np.interp(times, t, y), wrap_angle(np.interp(times, t, theta))])


def summarize(scores: list[RobotScore]) -> dict[str, float]:
    """Mean over robots of every figure, plus the worst RMSE."""
    out = {key: float(np.mean([s.as_dict()[key] for s in scores])) for key in scores[0].as_dict()}
    out["max_rmse_m"] = float(max(s.rmse_m for s in scores))
    return out


def score_all(
    dataset: MrclamDataset, times: FloatArray, estimates: FloatArray, covariances: FloatArray | None
) -> list[RobotScore]:
    """Scores of every robot from ``(T, B, 3)`` estimates."""
    return [
        score_robot(log, times, estimates[:, b], None if covariances is None else covariances[:, b])
        for b, log in enumerate(dataset.robots)
    ]
