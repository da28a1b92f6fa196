"""Recovery from a lost belief: augmented MCL with beacon-driven pose injection.

The filter tracks two running averages of the measurement likelihood per robot,
a slow and a fast one (Thrun, Burgard & Fox, *Probabilistic Robotics*, table 8.3).
When the fast one falls below the slow one, the recent measurements disagree with
the belief, and a fraction ``1 - w_fast / w_slow`` of the particles is replaced by
poses drawn from the current beacon detections (sensor resetting): there is no map
to draw uniform poses from, but the beacon fixes the position (beacon sees robot)
and the heading (robot sees beacon).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.filter import kernels
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.measurements import BEACON, Detections


class LikelihoodMonitor:
    """Slow and fast running averages of each robot's per-term measurement likelihood.

    Args:
        n_robots: team size.
        alpha_slow: rate of the slow average (0 < alpha_slow < alpha_fast <= 1).
        alpha_fast: rate of the fast average.
    """

    def __init__(self, n_robots: int, alpha_slow: float, alpha_fast: float) -> None:
        if not 0 < alpha_slow < alpha_fast <= 1:
            raise ValueError(f"need 0 < alpha_slow < alpha_fast <= 1, got {alpha_slow}, {alpha_fast}")
        self.alpha_slow, self.alpha_fast = alpha_slow, alpha_fast
        self.log_slow = np.full(n_robots, np.nan)
        self.log_fast = np.full(n_robots, np.nan)
        # log(1 - a), log(a) of the slow, then the fast average (a kernel may update the averages with them).
        self.rates = np.array([np.log1p(-alpha_slow), np.log(alpha_slow), np.log1p(-alpha_fast), np.log(alpha_fast)])
        self._averages = [(self.log_slow, *self.rates[:2].tolist()), (self.log_fast, *self.rates[2:].tolist())]

    def observe(self, log_mean_likelihood: FloatArray, mask: NDArray[np.bool_]) -> None:
        """Fold in ``log(sum_i w_i p(z | x_i))`` per term for the robots in ``mask``."""
        # Python floats for a handful of robots: np.logaddexp's arithmetic without its per-call overhead.
        values, robots = log_mean_likelihood.tolist(), np.flatnonzero(mask).tolist()
        for averages, log_keep, log_alpha in self._averages:
            for b in robots:
                previous = float(averages[b])
                # A running average of likelihoods, kept in log space: log((1 - a) e^s + a e^x).
                fresh = previous != previous  # NaN: the first measurement
                averages[b] = values[b] if fresh else kernels.logaddexp_python(log_keep + previous, log_alpha + values[b])

    def injection_fraction(self) -> FloatArray:
        """``max(0, 1 - w_fast / w_slow)`` per robot (0 before any measurement)."""
        ratio = np.exp(np.nan_to_num(self.log_fast - self.log_slow, nan=0.0))
        return np.clip(1.0 - ratio, 0.0, 1.0)


def beacon_poses(
    robot: int,
    detections: Detections,
    beacon_pose: FloatArray,
    headings: FloatArray,
    range_std: float,
    bearing_std: float,
    rng: np.random.Generator,
) -> FloatArray | None:
    """Poses ``(len(headings), 3)`` consistent with this step's beacon detections, or None.

    ``headings`` are the headings [rad] to use where the robot's own detection of
    the beacon is missing (taken from existing particles). Range [m] and bearing
    [rad] noise of the draws follow the sensor noise.
    """
    me = robot + 1
    beacon_sees, robot_sees = detections.visible[BEACON, me], detections.visible[me, BEACON]
    if not (beacon_sees or robot_sees):
        return None
    n = len(headings)
    poses = np.empty((n, 3))
    poses[:, 2] = headings
    if beacon_sees:
        distance = detections.ranges[BEACON, me] + range_std * rng.standard_normal(n)
        direction = beacon_pose[2] + detections.bearings[BEACON, me] + bearing_std * rng.standard_normal(n)
        poses[:, 0] = beacon_pose[0] + distance * np.cos(direction)
        poses[:, 1] = beacon_pose[1] + distance * np.sin(direction)
        if robot_sees:
            to_beacon = np.arctan2(beacon_pose[1] - poses[:, 1], beacon_pose[0] - poses[:, 0])
            poses[:, 2] = wrap_angle(to_beacon - detections.bearings[me, BEACON] + bearing_std * rng.standard_normal(n))
        return poses
    distance = detections.ranges[me, BEACON] + range_std * rng.standard_normal(n)
    direction = poses[:, 2] + detections.bearings[me, BEACON] + bearing_std * rng.standard_normal(n)
    poses[:, 0] = beacon_pose[0] - distance * np.cos(direction)
    poses[:, 1] = beacon_pose[1] - distance * np.sin(direction)
    return poses


def landmark_poses(
    landmark_xy: FloatArray,
    measured_range: float,
    measured_bearing: float,
    n: int,
    range_std: float,
    bearing_std: float,
    rng: np.random.Generator,
    around: FloatArray | None = None,
) -> FloatArray:
    """Poses ``(n, 3)`` of a robot that measured a known landmark at this range [m] and bearing [rad].

    One range-bearing detection of a point landmark leaves one degree of freedom:
    the robot is somewhere on the circle of radius ``range`` around the landmark,
    and wherever it is, its heading is the direction to the landmark minus the
    bearing. ``around`` ``(n,)`` gives the angles [rad] on the circle (direction from
    the landmark to the robot); by default they are uniform (a lost belief says
    nothing about them). Range and bearing get the sensor's noise. This is
    :func:`beacon_poses`' robot-sees-beacon case without a heading prior.
    """
    if around is None:
        around = rng.uniform(-np.pi, np.pi, n)
    distance = np.maximum(measured_range + range_std * rng.standard_normal(n), 0.0)
    poses = np.empty((n, 3))
    poses[:, 0] = landmark_xy[0] + distance * np.cos(around)
    poses[:, 1] = landmark_xy[1] + distance * np.sin(around)
    # From the robot the landmark lies in direction around + pi.
    poses[:, 2] = wrap_angle(around + np.pi - measured_bearing - bearing_std * rng.standard_normal(n))
    return poses
