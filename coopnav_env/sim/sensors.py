"""Laser scans and range-bearing detections of the beacon and teammates.

Detections are matrices over ``K = N + 1`` entities: index 0 is the fixed
beacon (paper: robot 1), indexes 1..N are the robots. ``visible[a, b]`` is the
paper's ``V_ab``: observer ``a`` detects ``b`` within range, field of view and
line of sight. Ranges [m] and bearings [rad, in the observer's frame,
counter-clockwise positive] carry Gaussian noise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import resolve_backend
from coopnav_env.config import EnvConfig, SensorConfig
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.sim.raycast import cast_rays
from coopnav_env.sim.world import World


def laser_ray_angles(sensors: SensorConfig) -> FloatArray:
    """Ray directions [rad] in the robot frame: front sector then rear sector.

    Each sector spans ``2 * sector_half_width_rad``; ``full_circle`` spreads the
    rays evenly over 360 deg.
    """
    if sensors.full_circle:
        return wrap_angle(np.linspace(-np.pi, np.pi, sensors.n_rays, endpoint=False))
    half = sensors.sector_half_width_rad
    front = np.linspace(-half, half, sensors.n_rays // 2)
    return np.concatenate([front, wrap_angle(front + np.pi)])


def in_field_of_view(bearing: FloatArray, sensors: SensorConfig) -> NDArray[np.bool_]:
    """Whether robot-frame bearings [rad] fall inside the front or rear sector."""
    if sensors.full_circle:
        return np.ones(np.shape(bearing), dtype=bool)
    half = sensors.sector_half_width_rad
    return (np.abs(bearing) <= half) | (np.abs(wrap_angle(bearing - np.pi)) <= half)


class LaserScanner:
    """Batched laser scan of every robot against one episode's world in one ray cast."""

    def __init__(self, config: EnvConfig, world: World) -> None:
        self.config = config.sensors
        self.world = world
        self.backend = resolve_backend(config.backend)
        self.relative_angles = laser_ray_angles(config.sensors)
        n_robots, n_rays = world.n_robots, len(self.relative_angles)
        ray_owner = np.repeat(np.arange(n_robots), n_rays)
        box_owner = np.repeat(np.arange(n_robots), 4)
        static_mask = np.ones((len(ray_owner), len(world.obstacle_segments)), dtype=bool)
        self._segment_mask = np.hstack([static_mask, ray_owner[:, None] != box_owner[None, :]])
        self._circles = np.vstack([world.obstacle_circles, world.beacon_circle])

    def true_ranges(self, poses: FloatArray) -> FloatArray:
        """Noise-free ranges ``(N, n_rays)`` [m] from the robot centres."""
        n_robots, n_rays = len(poses), len(self.relative_angles)
        origins = np.repeat(poses[:, :2], n_rays, axis=0)
        angles = (poses[:, 2:3] + self.relative_angles[None, :]).ravel()
        box_segments = self.world.robot_box_segments(poses)
        segments = np.vstack([self.world.obstacle_segments, box_segments])
        ranges = cast_rays(
            origins, angles, self.config.range_max_m, segments, self._circles, self._segment_mask, backend=self.backend
        )
        return ranges.reshape(n_robots, n_rays)

    def scan(self, poses: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Noisy ranges ``(N, n_rays)`` [m], clipped to ``[0, range_max_m]``."""
        ranges = self.true_ranges(poses)
        noise = self.config.range_noise_std_m * rng.standard_normal(ranges.shape)
        return np.clip(ranges + noise, 0.0, self.config.range_max_m)


def detect(config: EnvConfig, world: World, poses: FloatArray, rng: np.random.Generator) -> Detections:
    """Detections between the beacon and robots at true ``poses (N, 3)``.

    Robots see within ``sensors.range_max_m`` and their front/rear sectors; the
    beacon sees 360 deg within ``beacon.range_m``. Obstacles block the line of
    sight (robots do not).
    """
    n_entities = len(poses) + 1
    positions = np.vstack([world.beacon_xy[None, :], poses[:, :2]])
    headings = np.concatenate([[0.0], poses[:, 2]])
    dx = positions[None, :, 0] - positions[:, None, 0]
    dy = positions[None, :, 1] - positions[:, None, 1]
    true_range = np.hypot(dx, dy)
    true_bearing = wrap_angle(np.arctan2(dy, dx) - headings[:, None])
    max_range = np.full(n_entities, config.sensors.range_max_m)
    max_range[BEACON] = config.beacon.range_m
    candidate = true_range <= max_range[:, None]
    np.fill_diagonal(candidate, False)
    candidate[1:] &= in_field_of_view(true_bearing[1:], config.sensors)
    observer, target = np.nonzero(candidate)
    if len(observer):
        angles = np.arctan2(dy[observer, target], dx[observer, target])
        distance = true_range[observer, target]
        clear = cast_rays(
            positions[observer],
            angles,
            distance,
            world.obstacle_segments,
            world.obstacle_circles,
            backend=resolve_backend(config.backend),
        )
        candidate[observer, target] = clear >= distance - 1e-9
    range_std = np.full((n_entities, 1), config.sensors.detection_range_noise_std_m)
    bearing_std = np.full((n_entities, 1), config.sensors.detection_bearing_noise_std_rad)
    range_std[BEACON] = config.beacon.range_noise_std_m
    bearing_std[BEACON] = config.beacon.bearing_noise_std_rad
    noise = rng.standard_normal((2, n_entities, n_entities))
    ranges = np.maximum(true_range + range_std * noise[0], 0.0)
    bearings = wrap_angle(true_bearing + bearing_std * noise[1])
    return Detections(visible=candidate, ranges=ranges, bearings=bearings)
