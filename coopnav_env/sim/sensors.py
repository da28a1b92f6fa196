"""Laser scans and range-bearing detections of the beacon and teammates.

Detections are matrices over ``K = N + 1`` entities: index 0 is the fixed
beacon (paper: robot 1), indexes 1..N are the robots. ``visible[a, b]`` is the
paper's ``V_ab``: observer ``a`` detects ``b`` within range, field of view and
line of sight. Ranges [m] and bearings [rad, in the observer's frame,
counter-clockwise positive] carry Gaussian noise.

Everything works on E envs at once (:class:`BatchLaserScanner`,
:func:`detect_batch`), each env's noise drawn from its own generator in the
order a single env draws it; :class:`LaserScanner` and :func:`detect` are the
batch of one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coopnav_env.backend import resolve_backend
from coopnav_env.config import EnvConfig, SensorConfig
from coopnav_env.filter import resample_kernels
from coopnav_env.filter.kinematics import FloatArray, wrap_angle
from coopnav_env.filter.measurements import BEACON, Detections
from coopnav_env.sim.detection_kernels import detection_geometry, noisy_detections
from coopnav_env.sim.raycast import RayGeometry, cast_rays_batch
from coopnav_env.sim.world import BatchWorld, World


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


@dataclass(frozen=True)
class BatchDetections:
    """Detections of E envs: ``visible``, ``ranges`` [m], ``bearings`` [rad] as ``(E, K, K)``."""

    visible: NDArray[np.bool_]
    ranges: FloatArray
    bearings: FloatArray

    def env(self, e: int) -> Detections:
        """Env ``e``'s detections (views)."""
        return Detections(visible=self.visible[e], ranges=self.ranges[e], bearings=self.bearings[e])


def _check_batch(world: BatchWorld, poses: FloatArray, rngs: Sequence[np.random.Generator] | None = None) -> None:
    """Raise ValueError unless ``poses`` is ``(E, N, 3)`` for the batch and there is one generator per env."""
    expected = (world.n_envs, world.n_robots, 3)
    if (poses.shape if isinstance(poses, np.ndarray) else np.shape(poses)) != expected:  # no wrapper for an array
        raise ValueError(f"poses must have shape (n_envs, n_robots, 3) = {expected}, got {np.shape(poses)}")
    if rngs is not None and len(rngs) != world.n_envs:
        raise ValueError(f"need one generator per env ({world.n_envs}), got {len(rngs)}")


def _draw_normals(rngs: Sequence[np.random.Generator], shape: tuple[int, ...]) -> FloatArray:
    """``(E, *shape)`` standard normals, env e's drawn from ``rngs[e]`` alone (as a single env draws them)."""
    out = np.empty((len(rngs), *shape))
    if len(rngs) == 1 or not resample_kernels.AVAILABLE:  # one env: NumPy's own call is as cheap
        for rng, block in zip(rngs, out):
            rng.standard_normal(out=block)
        return out
    envs = np.arange(len(rngs) + 1)
    resample_kernels.fill_normal_blocks(resample_kernels.handles_for(rngs), envs, out.reshape(len(rngs), -1))
    return out


class BatchLaserScanner:
    """Laser scans of every robot of E envs in one ray cast (each env against its own world)."""

    def __init__(self, config: EnvConfig, world: BatchWorld) -> None:
        self.config = config.sensors
        self.world = world
        self.backend = resolve_backend(config.backend)
        self.relative_angles = laser_ray_angles(config.sensors)
        self._build()

    def _build(self) -> None:
        world = self.world
        self._version = world.version
        n_envs, n_robots, n_rays = world.n_envs, world.n_robots, len(self.relative_angles)
        # Robot boxes take the first 4N segment slots of every env, so one mask row per
        # ray (ignore your own box) serves all envs; walls and obstacles follow.
        self.geometry = RayGeometry.stack(
            [w.obstacle_segments for w in world.worlds],
            [np.vstack([w.obstacle_circles, w.beacon_circle]) for w in world.worlds],
            lead_segments=4 * n_robots,
        )
        # One ray group per sector of each robot of each env (front, then rear; one for a full circle):
        # its rays start at the robot's centre, ignore its own box and can only hit what lies within
        # range_max_m of that centre, inside the sector's wedge.
        self._sectors = 1 if self.config.full_circle else 2
        segment_owner = np.full(self.geometry.segments.shape[1], -1)
        segment_owner[: 4 * n_robots] = np.repeat(np.arange(n_robots), 4)
        own = np.arange(n_robots)[:, None] != segment_owner[None, :]
        self._segment_mask = np.tile(np.repeat(own, self._sectors, axis=0), (n_envs, 1))
        self._ray_env = np.repeat(np.arange(n_envs), n_robots * n_rays)
        self._ray_group = np.repeat(np.arange(n_envs * n_robots * self._sectors), n_rays // self._sectors)
        self._sector_facing = np.array([0.0, np.pi])[: self._sectors]  # laser_ray_angles' front and rear

    def true_ranges(self, poses: FloatArray) -> FloatArray:
        """Noise-free ranges ``(E, N, n_rays)`` [m] from the robot centres at ``poses (E, N, 3)``."""
        if self._version != self.world.version:  # an env was reset: new obstacles
            self._build()
        _check_batch(self.world, poses)
        n_envs, n_robots = poses.shape[:2]
        n_rays = len(self.relative_angles)
        origins = poses[..., :2].repeat(n_rays, axis=1).reshape(-1, 2)
        angles = (poses[..., 2:3] + self.relative_angles).reshape(-1)
        self.world.worlds[0].write_box_segments(poses, self.geometry.segments[:, : 4 * n_robots])
        ranges = cast_rays_batch(
            origins,
            angles,
            self.config.range_max_m,
            self._ray_env,
            self.geometry,
            self._segment_mask,
            self._ray_group,
            group_center=poses[..., :2].reshape(-1, 2).repeat(self._sectors, axis=0),
            group_reach=self.config.range_max_m,
            group_facing=(poses[..., 2:3] + self._sector_facing).reshape(-1),
            half_width=math.pi if self.config.full_circle else self.config.sector_half_width_rad,
            backend=self.backend,
        )
        return ranges.reshape(n_envs, n_robots, n_rays)

    def scan(self, poses: FloatArray, rngs: Sequence[np.random.Generator]) -> FloatArray:
        """Noisy ranges ``(E, N, n_rays)`` [m], clipped to ``[0, range_max_m]``; env e's noise from ``rngs[e]``."""
        _check_batch(self.world, poses, rngs)
        ranges = self.true_ranges(poses)
        noise = self.config.range_noise_std_m * _draw_normals(rngs, ranges.shape[1:])
        return (ranges + noise).clip(0.0, self.config.range_max_m)


class LaserScanner:
    """Batched laser scan of every robot against one episode's world in one ray cast (a batch of one)."""

    def __init__(self, config: EnvConfig, world: World) -> None:
        self.config = config.sensors
        self.world = world
        self._batch = BatchLaserScanner(config, world.batch)
        self.backend = self._batch.backend
        self.relative_angles = self._batch.relative_angles

    def true_ranges(self, poses: FloatArray) -> FloatArray:
        """Noise-free ranges ``(N, n_rays)`` [m] from the robot centres."""
        return self._batch.true_ranges(np.asarray(poses)[None])[0]

    def scan(self, poses: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Noisy ranges ``(N, n_rays)`` [m], clipped to ``[0, range_max_m]``."""
        return self._batch.scan(np.asarray(poses)[None], [rng])[0]


# detection range, range noise std, bearing noise std (each (K, 1)) and the (K, K) off-diagonal mask
DetectionConstants = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]
_CONSTANTS: dict[int, tuple[EnvConfig, DetectionConstants]] = {}


def _detection_constants(config: EnvConfig) -> DetectionConstants:
    """Per observer ``(K, 1)``: detection range [m], range noise std [m], bearing noise std [rad]
    (beacon first), and the ``(K, K)`` off-diagonal mask (no entity detects itself).

    Cached by the config's identity: hashing a nested frozen config costs more than building these.
    """
    cached = _CONSTANTS.get(id(config))
    if cached is not None and cached[0] is config:
        return cached[1]
    n_entities = config.n_robots + 1
    max_range = np.full((n_entities, 1), config.sensors.range_max_m)
    range_std = np.full((n_entities, 1), config.sensors.detection_range_noise_std_m)
    bearing_std = np.full((n_entities, 1), config.sensors.detection_bearing_noise_std_rad)
    max_range[BEACON] = config.beacon.range_m
    range_std[BEACON] = config.beacon.range_noise_std_m
    bearing_std[BEACON] = config.beacon.bearing_noise_std_rad
    others = ~np.eye(n_entities, dtype=bool)
    constants = (max_range, range_std, bearing_std, others)
    for array in constants:
        array.flags.writeable = False  # shared by every call with this config
    if len(_CONSTANTS) > 64:
        _CONSTANTS.clear()
    _CONSTANTS[id(config)] = (config, constants)
    return constants


def detect_batch(config: EnvConfig, world: BatchWorld, poses: FloatArray, rngs: Sequence[np.random.Generator]) -> BatchDetections:
    """Detections in E envs at true ``poses (E, N, 3)``; env e's noise from ``rngs[e]``.

    Robots see within ``sensors.range_max_m`` and their front/rear sectors; the
    beacon sees 360 deg within ``beacon.range_m``. Obstacles block the line of
    sight (robots do not); all envs' lines of sight are one ray cast.
    """
    _check_batch(world, poses, rngs)
    n_envs, n_robots = poses.shape[:2]
    n_entities = n_robots + 1
    shape = (n_envs, n_entities, n_entities)
    backend = resolve_backend(config.backend)
    positions = np.concatenate([world.beacon_xy[:, None, :], poses[..., :2]], axis=1)
    headings = np.concatenate([np.zeros((n_envs, 1)), poses[..., 2]], axis=1)
    dx = positions[:, None, :, 0] - positions[:, :, None, 0]
    dy = positions[:, None, :, 1] - positions[:, :, None, 1]
    directions = np.arctan2(dy, dx)  # world frame [rad]: also the lines of sight's angles
    max_range, range_std, bearing_std, others = _detection_constants(config)
    if backend == "numba":  # the same numbers as the numpy path below, in one compiled loop
        true_range, true_bearing = np.empty(shape), np.empty(shape)
        candidate = np.empty(shape, dtype=bool)
        los = np.empty((n_envs * n_entities * n_entities, 6))
        sensors = config.sensors
        count = detection_geometry(
            positions, headings, directions, max_range[:, 0], sensors.sector_half_width_rad, sensors.full_circle,
            true_range, true_bearing, candidate, los,
        )  # fmt: skip
        env, observer, target = los[:count, :3].astype(np.int64).T
        origins, distance = los[:count, 3:5], los[:count, 5]
    else:
        true_range = np.hypot(dx, dy)
        true_bearing = wrap_angle(directions - headings[:, :, None])
        candidate = (true_range <= max_range) & others
        candidate[:, 1:] &= in_field_of_view(true_bearing[:, 1:], config.sensors)
        env, observer, target = np.nonzero(candidate)
        origins, distance = positions[env, observer], true_range[env, observer, target]
    if len(observer):
        angles = directions[env, observer, target]
        clear = cast_rays_batch(origins, angles, distance, env, world.los_geometry, backend=backend)
        candidate[env, observer, target] = clear >= distance - 1e-9
    noise = _draw_normals(rngs, (2, n_entities, n_entities))
    if backend == "numba":
        ranges, bearings = np.empty(shape), np.empty(shape)
        noisy_detections(true_range, true_bearing, range_std[:, 0], bearing_std[:, 0], noise, ranges, bearings)
    else:
        ranges = np.maximum(true_range + range_std * noise[:, 0], 0.0)
        bearings = wrap_angle(true_bearing + bearing_std * noise[:, 1])
    return BatchDetections(visible=candidate, ranges=ranges, bearings=bearings)


def detect(config: EnvConfig, world: World, poses: FloatArray, rng: np.random.Generator) -> Detections:
    """Detections between the beacon and robots at true ``poses (N, 3)`` (a batch of one; see :func:`detect_batch`)."""
    return detect_batch(config, world.batch, np.asarray(poses)[None], [rng]).env(0)
