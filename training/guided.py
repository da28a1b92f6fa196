"""Guided action mode: the policy picks speed and a lateral offset, navigation steers.

A guided action ``a = [a_speed, a_offset]`` in ``[-1, 1]^2`` means speed
fraction ``(a_speed + 1) / 2`` in [0, 1] (0: stop and serve as a beacon for the
others) and lateral offset ``a_offset * max_offset_m`` [m] from the reference
route (positive: left of the direction of travel). Steering comes from pure
pursuit of the offset route (paper eq. 15), blended with laser-based obstacle
avoidance (eq. 16-21). Everything uses the robot's *estimated* pose decoded from
its observation and its measured laser ranges, never ground truth.

The pure-pursuit/avoidance law is ``coopnav_env.navigation`` when present
(issue 3); the small fallback below keeps the mode usable without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopnav_env.config import EnvConfig
from coopnav_env.observation import ObservationLayout
from coopnav_env.sensors import laser_ray_angles
from training.routes import FloatArray, Route


def decode_pose(observation: np.ndarray, layout: ObservationLayout, config: EnvConfig) -> FloatArray:
    """Estimated pose ``(x [m], y [m], theta [rad])`` from one observation."""
    s = layout.slices
    px, py = observation[s["belief_position"]]
    c, sn = observation[s["belief_heading"]]
    return np.array([(px + 1) / 2 * config.world.width_m, (py + 1) / 2 * config.world.height_m, math.atan2(sn, c)])


@dataclass
class GuidedController:
    """Turns a guided action into a direct ``[speed, steering]`` action for one robot."""

    route: Route
    config: EnvConfig
    max_offset_m: float = 1.0
    lookahead_m: float = 1.5  # L_H: distance of the pursuit point ahead of the nearest route point
    avoid_gain: float = 1.5  # k1 of the reactive law (eq. 19)
    avoid_distance_m: float = 1.2  # k4: |D| below which avoidance takes over (eq. 21)
    s_m: float = 0.0  # arc length of the estimated position along the route [m]

    def __post_init__(self) -> None:
        self._angles = laser_ray_angles(self.config.sensors)

    def reset(self, estimate: FloatArray) -> None:
        self.s_m, _ = self.route.project(estimate[:2])

    def track(self, estimate: FloatArray) -> None:
        self.s_m, _ = self.route.project(estimate[:2], near_s=self.s_m, window_m=3.0)

    def target(self, offset_m: float) -> FloatArray:
        point, tangent = self.route.point_at(self.s_m + self.lookahead_m)
        normal = np.array([-tangent[1], tangent[0]])
        return point + offset_m * normal

    def command(self, estimate: FloatArray, ranges_m: FloatArray, action: FloatArray) -> FloatArray:
        """Direct action ``[speed, steering]`` in [-1, 1] from a guided ``action``."""
        self.track(estimate)
        speed = float(np.clip((action[0] + 1.0) / 2.0, 0.0, 1.0))
        offset = float(np.clip(action[1], -1.0, 1.0)) * self.max_offset_m
        phi_max = self.config.robot.max_steering_rad
        steering = _pure_pursuit(estimate, self.target(offset), self.config.robot.wheelbase_m)
        range_max = self.config.sensors.range_max_m
        steering = _blend(steering, ranges_m, self._angles, range_max, phi_max, self.avoid_gain, self.avoid_distance_m)
        return np.array([speed, float(np.clip(steering / phi_max, -1.0, 1.0))])


def _pure_pursuit(pose: FloatArray, target: FloatArray, wheelbase_m: float) -> float:
    """Steering [rad] of eq. 15: ``atan(2 l Delta / L_H^2)``, Delta lateral in the robot frame."""
    dx, dy = target - pose[:2]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    ahead, lateral = c * dx + s * dy, -s * dx + c * dy
    lookahead2 = max(ahead * ahead + lateral * lateral, 1e-6)
    if ahead < 0:  # target behind: turn hard toward it instead of the (ambiguous) pursuit arc
        return math.copysign(math.pi / 2, lateral if lateral != 0 else 1.0)
    return math.atan(2 * wheelbase_m * lateral / lookahead2)


def _blend(
    steering_pf: float,
    ranges_m: FloatArray,
    angles: FloatArray,
    range_max_m: float,
    phi_max: float,
    k1: float,
    k4: float,
    k2: float = 1.0,
    k3: float = 4.0,
) -> float:
    """Blend pure pursuit with perception-vector avoidance (eq. 16-21), front sector only."""
    front = np.abs(angles) < math.pi / 2
    rho = ranges_m[front]
    d = (range_max_m - rho)[:, None] * np.stack([np.cos(angles[front]), np.sin(angles[front])], axis=1)
    total = d.sum(axis=0)
    norm = float(np.linalg.norm(total))
    if norm < 1e-9:
        return steering_pf
    magnitude = float(rho.min())
    phi_d = math.atan2(total[1], total[0])
    # Steer away from the side the obstacles are on: the perception vector points toward them.
    phi_r = -k1 * phi_d * math.exp(-k2 * phi_d**2) * phi_max
    g = 0.5 + math.atan(k3 * (magnitude - k4)) / math.pi
    return steering_pf * g + phi_r * (1 - g)
