"""Guided action mode: the policy picks speed and a lateral offset, navigation steers.

A guided action ``a = [a_speed, a_offset]`` in ``[-1, 1]^2`` means speed
fraction ``(a_speed + 1) / 2`` in [0, 1] (mode ``guided_stop``: ``clip(a_speed, 0, 1)``;
below ``STOP_FRACTION``: stop and serve as a beacon for the others) and lateral
offset ``a_offset * max_offset_m`` [m] from the reference path (positive: left of
the direction of travel). Steering is the paper's navigation,
:class:`coopnav_env.nav.navigation.PathFollower` (pure pursuit blended with laser
avoidance), run on the robot's *estimated* pose and measured laser ranges decoded
from its observation, never on ground truth.

The offset is applied by handing the follower the estimated pose shifted by
``-offset`` along the path normal: pure pursuit then converges to the path
displaced by ``+offset``, and the follower's progress stays on the path.
"""

from __future__ import annotations

import math

import numpy as np

from coopnav_env.config import EnvConfig
from coopnav_env.filter.kinematics import FloatArray
from coopnav_env.nav.navigation import NavigationGains, PathFollower
from coopnav_env.nav.paths import Path
from coopnav_env.sim.observation import ObservationView
from coopnav_env.sim.sensors import laser_ray_angles

STOP_FRACTION = 0.05  # speed fractions below this stop the robot outright (no reversing manoeuvres)
GUIDED_MODES = ("guided", "guided_stop")


class GuidedController:
    """Turns a guided action into a direct ``[speed, steering]`` action for one robot."""

    def __init__(self, path: Path, config: EnvConfig, max_offset_m: float = 1.0, gains: NavigationGains | None = None) -> None:
        self.path = path
        self.max_offset_m = max_offset_m
        self.follower = PathFollower(path, config.robot, laser_ray_angles(config.sensors), config.sensors.range_max_m, gains)

    def reset(self, estimate: FloatArray) -> None:
        self.follower.reset(estimate)

    @property
    def s_m(self) -> float:
        """Estimated arc length along the path [m]."""
        return float(self.follower.progress_s or 0.0)

    def _shifted(self, estimate: FloatArray, offset_m: float) -> FloatArray:
        heading = float(self.path.heading(self.s_m))
        normal = np.array([-math.sin(heading), math.cos(heading)])
        shifted = estimate.copy()
        shifted[:2] -= offset_m * normal
        return shifted

    def command(self, view: ObservationView, action: FloatArray, stop_half: bool = False) -> FloatArray:
        """Direct action ``[speed, steering]`` in [-1, 1] from a guided ``action`` and the robot's observation.

        ``stop_half`` (mode ``guided_stop``): speed fraction ``clip(a_speed, 0, 1)``, so half of the
        action range stops the robot and an exploring policy tries being a beacon often.
        """
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        speed = float(np.clip(action[0], 0.0, 1.0) if stop_half else np.clip((action[0] + 1.0) / 2.0, 0.0, 1.0))
        offset = float(action[1]) * self.max_offset_m
        direct = self.follower.command(self._shifted(view.pose, offset), view.ranges_m, speed_frac=speed)
        if speed < STOP_FRACTION:
            return np.array([0.0, float(direct[1])])
        return np.asarray(direct, dtype=np.float64)
