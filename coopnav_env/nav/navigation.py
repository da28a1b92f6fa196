"""The paper's navigation behaviours (section 3.3): pure pursuit, perception-vector
collision avoidance and their blending, run on the robot's *estimated* pose.

- Pure pursuit (eq. 15): ``phi_pf = atan(2 l Delta / L_H^2)``; the target is the
  nearest path point advanced by ``lookahead_m`` along the path, ``Delta`` its
  lateral offset and ``L_H`` its distance in the robot frame.
- Perception vector (eq. 16-17): ``d_i = (rho_max - rho_i)`` along ray i and
  ``D = min_i(rho_i) * sum(d_i) / |sum(d_i)|``; ``phi_D`` points *towards* the
  obstacle mass, ``|D|`` is the clearance [m].
- Reactive steering (eq. 18-19): ``phi_r = -f_r(phi_D) phi_max``,
  ``f_r = k1 phi_D exp(-k2 phi_D^2)``; the minus sign turns *away* from the
  obstacle side (an obstacle on the left, phi_D > 0, steers right).
- Blending (eq. 20-21): ``phi = phi_pf g + phi_r (1 - g)``,
  ``g = 1/2 + atan(k3 (|D| - k4)) / pi``.

Nothing here reads ground truth: callers pass the estimated pose, decoded from
the observation by :meth:`coopnav_env.sim.observation.ObservationLayout.decode`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.config import RobotConfig
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.nav.nav_kernels import (
    N_PARAMS,
    N_STATE,
    P_COMMIT_STEPS,
    P_DEADLOCK,
    P_K1,
    P_K2,
    P_K3,
    P_K4,
    P_LENGTH,
    P_LOOKAHEAD,
    P_MAX_STEER,
    P_MIN_LOOKAHEAD,
    P_RANGE_MAX,
    P_REVERSE_STEPS,
    P_SLOW,
    P_STUCK,
    P_WHEELBASE,
    P_WINDOW,
    S_BLEND,
    S_PROGRESS,
    S_TOTAL,
    follow,
    nearest,
    packed_path,
    track,
)
from coopnav_env.nav.paths import Path


@dataclass(frozen=True)
class NavigationGains:
    """Gains of the behaviours (defaults work in every bundled scenario).

    ``k1, k2`` shape f_r (eq. 19): with k2 = 2 the repulsion peaks at
    |phi_D| = 0.5 rad and k1 = sqrt(2 e k2) scales that peak to 1. ``k3, k4``
    (eq. 21): avoidance takes over below ``k4`` [m] of clearance.
    """

    lookahead_m: float = 2.0  # s of the target selection
    min_lookahead_m: float = 0.5  # floor on L_H so the end of an open path does not blow up eq. 15
    k1: float = math.sqrt(4.0 * math.e)
    k2: float = 2.0
    k3: float = 4.0
    k4: float = 1.4
    speed_frac: float = 0.8  # cruise speed, fraction of max speed
    slow_frac: float = 0.4  # speed fraction when avoidance fully dominates
    rear_weight: float = 0.0  # weight of rays behind the robot in D while driving forward
    deadlock_rad: float = 0.15  # |phi_D| below this: obstacle dead ahead, break the tie
    stuck_range_m: float = 0.55  # front clearance that triggers a reversing manoeuvre
    reverse_steps: int = 15
    commit_steps: int = 40  # after reversing, path following may not pull back toward the obstacle
    search_window_m: float = 6.0  # progress is searched this far around the last progress


def pure_pursuit_steering(pose: FloatArray, target: FloatArray, wheelbase_m: float, min_lookahead_m: float = 0.1) -> float:
    """Eq. 15: ``atan(2 l Delta / L_H^2)`` [rad] towards ``target`` [m] from ``pose``."""
    dx, dy = target[0] - pose[0], target[1] - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    lateral = -s * dx + c * dy
    lookahead2 = max(dx * dx + dy * dy, min_lookahead_m**2)
    return math.atan(2.0 * wheelbase_m * lateral / lookahead2)


def perception_vector(
    ranges_m: FloatArray, angles_rad: FloatArray, range_max_m: float, weights: FloatArray | None = None
) -> tuple[float, float]:
    """Eq. 16-17: ``(phi_D [rad], |D| [m])``; with nothing in range, ``(0, range_max)``."""
    mag = np.maximum(range_max_m - np.asarray(ranges_m), 0.0)
    if weights is not None:
        mag = mag * weights
        considered = weights > 0
    else:
        considered = np.ones(len(mag), dtype=bool)
    total = np.array([np.sum(mag * np.cos(angles_rad)), np.sum(mag * np.sin(angles_rad))])
    norm = float(np.hypot(*total))
    clearance = float(np.min(np.asarray(ranges_m)[considered])) if considered.any() else range_max_m
    if norm < 1e-9:
        return 0.0, clearance
    return math.atan2(total[1], total[0]), clearance


def repulsion(phi_d: float, k1: float, k2: float) -> float:
    """Eq. 19: ``f_r = k1 phi_D exp(-k2 phi_D^2)``, clipped to [-1, 1]."""
    return float(np.clip(k1 * phi_d * math.exp(-k2 * phi_d * phi_d), -1.0, 1.0))


def reactive_steering(phi_d: float, max_steering_rad: float, k1: float, k2: float) -> float:
    """Eq. 18 with the sign that steers away from the obstacle at ``phi_d`` [rad]."""
    return -repulsion(phi_d, k1, k2) * max_steering_rad


def blend_weight(clearance_m: float, k3: float, k4: float) -> float:
    """Eq. 21: ``g(|D|) = 1/2 + atan(k3 (|D| - k4)) / pi`` in [0, 1]."""
    return 0.5 + math.atan(k3 * (clearance_m - k4)) / math.pi


class PathFollower:
    """Pure pursuit along a path, blended with laser collision avoidance.

    Keeps the robot's estimated progress ``s`` [m] along the path (unwrapped in
    ``travelled_m``, so loops on a closed path are ``travelled_m / length``). The
    command is :func:`coopnav_env.nav.nav_kernels.follow`, the one implementation the
    batched task envs run for every robot too.

    Args:
        path: the reference path.
        robot: robot geometry and limits.
        ray_angles_rad: laser ray directions in the robot frame.
        range_max_m: laser range.
        gains: behaviour gains.
    """

    def __init__(
        self, path: Path, robot: RobotConfig, ray_angles_rad: FloatArray, range_max_m: float, gains: NavigationGains | None = None
    ) -> None:
        self.path = path
        self.robot = robot
        self.angles = np.asarray(ray_angles_rad, dtype=np.float64)
        self.range_max_m = range_max_m
        self.gains = gains or NavigationGains()
        self.rays = FollowerRays.build(self.angles, robot, self.gains)
        self.params = follower_params(self.gains, robot, range_max_m)
        self._path = packed_path(path)
        self.state = np.zeros(N_STATE)
        """Progress s and total [m], reverse and commit steps left, reverse steering [rad], commit sign, last blend."""
        self.state[S_BLEND] = 1.0
        self._started = False

    def reset(self, pose: FloatArray | None = None) -> None:
        """Forget progress; with ``pose`` (estimated), start from its nearest path point."""
        blend = self.last_blend
        self.state[:] = 0.0
        self.state[S_BLEND] = blend
        self._started = pose is not None
        if pose is not None:
            self.state[S_PROGRESS] = nearest(*self._path, float(pose[0]), float(pose[1]), 0.0, 0.0, False)

    @property
    def last_blend(self) -> float:
        """Weight of path following in the last command (eq. 21; 1: no obstacle near)."""
        return float(self.state[S_BLEND])

    @property
    def progress_s(self) -> float | None:
        """Estimated arc length along the path [m] (None before the first pose)."""
        return float(self.state[S_PROGRESS]) if self._started else None

    @property
    def travelled_m(self) -> float:
        """Estimated progress since reset, unwrapped across laps [m]."""
        return float(self.state[S_TOTAL])

    def update_progress(self, pose: FloatArray) -> float:
        """Advance the estimated progress to the nearest point around the last one [m]."""
        if not self._started:
            self.reset(pose)
            return float(self.state[S_PROGRESS])
        s, delta = track(*self._path, float(pose[0]), float(pose[1]), self.state[S_PROGRESS], self.gains.search_window_m,
                         math.inf, math.inf)
        self.state[S_PROGRESS] = s
        self.state[S_TOTAL] += delta
        return float(s)

    @property
    def loops(self) -> float:
        """Estimated loops completed (closed path) or fraction travelled (open path)."""
        return self.travelled_m / self.path.length

    def command(self, pose: FloatArray, ranges_m: FloatArray, speed_frac: float | None = None) -> np.ndarray:
        """Normalized action ``[speed, steering]`` for estimated ``pose`` and laser ``ranges_m``.

        Updates the progress (from the nearest path point), then: while reversing out of a
        dead end, back off; otherwise pure pursuit to the point ``lookahead_m`` ahead, blended
        with avoidance (an obstacle dead ahead is pretended to lie opposite the path's side);
        too close to the front obstacles to turn, start ``reverse_steps`` of reversing the other
        way and commit to that side for ``commit_steps``.
        """
        if not self._started:
            self.reset(pose)
        cruise = self.gains.speed_frac if speed_frac is None else speed_frac
        rays = self.rays
        speed, steering = follow(*self._path, float(pose[0]), float(pose[1]), float(pose[2]),
                                 np.ascontiguousarray(ranges_m, dtype=np.float64), float(cruise), self.params,
                                 rays.cos, rays.sin, rays.forward, rays.front, self.state)
        return np.array([speed, steering], dtype=np.float32)


@dataclass(frozen=True)
class FollowerRays:
    """Per-ray constants of the follower: ``cos``, ``sin`` of the ray angles, ``forward`` weights in D
    (rear rays weigh ``rear_weight``), ``front`` rays watched for a dead end."""

    cos: FloatArray
    sin: FloatArray
    forward: FloatArray
    front: NDArray[np.bool_]

    @classmethod
    def build(cls, angles: FloatArray, robot: RobotConfig, gains: NavigationGains) -> FollowerRays:
        wrapped = np.abs(wrap_angle(np.asarray(angles, dtype=np.float64)))
        forward = np.where(wrapped <= math.pi / 2, 1.0, gains.rear_weight)
        return cls(np.cos(angles), np.sin(angles), forward, wrapped <= robot.max_steering_rad + 0.3)


def follower_params(gains: NavigationGains, robot: RobotConfig, range_max_m: float) -> FloatArray:
    """The follower's constants as :func:`coopnav_env.nav.nav_kernels.follow` reads them (``P_*`` order)."""
    values = {
        P_LOOKAHEAD: gains.lookahead_m, P_MIN_LOOKAHEAD: gains.min_lookahead_m, P_K1: gains.k1, P_K2: gains.k2,
        P_K3: gains.k3, P_K4: gains.k4, P_SLOW: gains.slow_frac, P_DEADLOCK: gains.deadlock_rad,
        P_STUCK: gains.stuck_range_m, P_REVERSE_STEPS: gains.reverse_steps, P_COMMIT_STEPS: gains.commit_steps,
        P_WINDOW: gains.search_window_m, P_WHEELBASE: robot.wheelbase_m, P_MAX_STEER: robot.max_steering_rad,
        P_LENGTH: robot.length_m, P_RANGE_MAX: range_max_m,
    }
    params = np.empty(N_PARAMS)
    for index, value in values.items():
        params[index] = value
    return params
