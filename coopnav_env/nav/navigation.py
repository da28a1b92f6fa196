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

from coopnav_env.config import RobotConfig
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.nav.paths import Path
from coopnav_env.nav.progress import ProgressTracker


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
    ``travelled_m``, so loops on a closed path are ``travelled_m / length``).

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
        front = np.abs(wrap_angle(self.angles)) <= math.pi / 2
        self._forward_weights = np.where(front, 1.0, self.gains.rear_weight)
        self._reverse_weights = np.where(front, self.gains.rear_weight, 1.0)
        self.progress = ProgressTracker(path, window_m=self.gains.search_window_m)
        self._reverse_left = 0
        self._commit_left = 0
        self._reverse_steer = 0.0
        self._commit_left = 0
        self._commit_sign = 0.0
        self.last_blend = 1.0

    def reset(self, pose: FloatArray | None = None) -> None:
        """Forget progress; with ``pose`` (estimated), start from its nearest path point."""
        self.progress.reset(None if pose is None else pose[:2])
        self._reverse_left = 0
        self._commit_left = 0

    @property
    def progress_s(self) -> float | None:
        """Estimated arc length along the path [m] (None before the first pose)."""
        return self.progress.s_m

    @property
    def travelled_m(self) -> float:
        """Estimated progress since reset, unwrapped across laps [m]."""
        return self.progress.total_m

    def update_progress(self, pose: FloatArray) -> float:
        """Advance the estimated progress to the nearest point around the last one [m]."""
        self.progress.step(pose[:2])
        assert self.progress.s_m is not None
        return self.progress.s_m

    @property
    def loops(self) -> float:
        """Estimated loops completed (closed path) or fraction travelled (open path)."""
        return self.progress.loops

    def command(self, pose: FloatArray, ranges_m: FloatArray, speed_frac: float | None = None) -> np.ndarray:
        """Normalized action ``[speed, steering]`` for estimated ``pose`` and laser ``ranges_m``."""
        g = self.gains
        robot = self.robot
        s = self.update_progress(pose)
        cruise = g.speed_frac if speed_frac is None else speed_frac
        front = np.abs(wrap_angle(self.angles)) <= robot.max_steering_rad + 0.3
        if self._reverse_left > 0:
            self._reverse_left -= 1
            return np.array([-0.5, self._reverse_steer / robot.max_steering_rad], dtype=np.float32)
        target = self.path.point(self.path.advance(s, g.lookahead_m))
        phi_pf = pure_pursuit_steering(pose, target, robot.wheelbase_m, g.min_lookahead_m)
        if self._commit_left > 0:
            # A target behind the obstacle would steer straight back into it: the robot stays
            # on the side it chose while backing off until it is past (no local-minimum cycling).
            self._commit_left -= 1
            if phi_pf * self._commit_sign < 0:
                phi_pf = 0.0
        phi_d, clearance = perception_vector(ranges_m, self.angles, self.range_max_m, self._forward_weights)
        if self._commit_left > 0 and clearance < self.range_max_m and abs(phi_d) < g.deadlock_rad:
            phi_d = -self._commit_sign * g.deadlock_rad
        elif clearance < self.range_max_m and abs(phi_d) < g.deadlock_rad:
            # An obstacle dead ahead repels with f_r ~ 0: pretend it lies opposite the path's side.
            phi_d = -math.copysign(g.deadlock_rad, phi_pf if abs(phi_pf) > 1e-3 else 1.0)
        phi_r = reactive_steering(phi_d, robot.max_steering_rad, g.k1, g.k2)
        blend = blend_weight(clearance, g.k3, g.k4)
        self.last_blend = blend
        phi = float(np.clip(phi_pf * blend + phi_r * (1.0 - blend), -robot.max_steering_rad, robot.max_steering_rad))
        if np.min(ranges_m[front]) < g.stuck_range_m + robot.length_m / 2:
            # Too close to turn away: back off steering the other way (a car reverses like that).
            self._reverse_left = g.reverse_steps
            self._reverse_steer = -phi if abs(phi) > 0.05 else -math.copysign(robot.max_steering_rad, phi_r or 1.0)
            self._commit_sign = -math.copysign(1.0, self._reverse_steer)
            self._commit_left = g.commit_steps
            return np.array([-0.5, self._reverse_steer / robot.max_steering_rad], dtype=np.float32)
        speed = cruise * (g.slow_frac + (1.0 - g.slow_frac) * blend)
        return np.array([speed, phi / robot.max_steering_rad], dtype=np.float32)
