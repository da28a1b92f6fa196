"""The arena's layout: default start poses and random obstacles placed from the env's generator."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from coopnav_env.config import CircleObstacle, EnvConfig, Obstacle, PolygonObstacle, WorldConfig
from coopnav_env.filter.kinematics import FloatArray

_MAX_PLACEMENT_ATTEMPTS = 2000


def default_start_poses(config: EnvConfig) -> FloatArray:
    """A row of robots ``start_offset_m`` beside the beacon, facing away from it [m, rad]."""
    if config.start_poses is not None:
        return np.asarray(config.start_poses, dtype=np.float64)
    bx, by = config.beacon.position_m
    toward_center = 1.0 if bx <= config.world.width_m / 2 else -1.0
    heading = 0.0 if toward_center > 0 else math.pi
    offsets = (np.arange(config.n_robots) - (config.n_robots - 1) / 2) * config.start_spacing_m
    poses = np.zeros((config.n_robots, 3))
    poses[:, 0] = bx + toward_center * config.start_offset_m
    poses[:, 1] = by + offsets
    poses[:, 2] = heading
    return poses


def _polygon_vertices(center: FloatArray, radius: float, n_sides: int, rotation: float) -> tuple[tuple[float, float], ...]:
    angles = rotation + 2 * np.pi * np.arange(n_sides) / n_sides
    return tuple((float(center[0] + radius * np.cos(a)), float(center[1] + radius * np.sin(a))) for a in angles)


def obstacle_bounding_circle(obstacle: Obstacle) -> tuple[FloatArray, float]:
    """Center [m] and radius [m] of a circle enclosing the obstacle."""
    if isinstance(obstacle, CircleObstacle):
        return np.asarray(obstacle.center_m, dtype=np.float64), obstacle.radius_m
    vertices = np.asarray(obstacle.vertices_m, dtype=np.float64)
    center = vertices.mean(axis=0)
    return center, float(np.max(np.linalg.norm(vertices - center, axis=1)))


def random_obstacles(
    world: WorldConfig,
    keep_free: FloatArray,
    rng: np.random.Generator,
    keep_out: Callable[[FloatArray, float], bool] | None = None,
    circles_only: bool = False,
) -> tuple[Obstacle, ...]:
    """Draw ``world.n_random_obstacles`` circles and regular polygons from ``rng``.

    Each keeps ``world.start_clearance_m`` from every point in ``keep_free (K, 2)``,
    a robot-length gap from the walls and from every other obstacle. ``keep_out(center,
    radius)`` rejects more candidates (a scenario's path corridors); ``circles_only``
    draws circles only (and no shape or rotation numbers from ``rng``).

    Raises:
        ValueError: when the obstacles cannot be placed (arena too crowded).
    """
    low, high = world.random_obstacle_size_m
    placed: list[tuple[FloatArray, float]] = [obstacle_bounding_circle(o) for o in world.obstacles]
    obstacles: list[Obstacle] = []
    for _ in range(world.n_random_obstacles):
        for _attempt in range(_MAX_PLACEMENT_ATTEMPTS):
            radius = float(rng.uniform(low, high))
            margin = radius + 1.0
            if 2 * margin >= min(world.width_m, world.height_m):
                raise ValueError(f"random obstacles of radius {radius:.2f} m do not fit the arena")
            center = np.array([rng.uniform(margin, world.width_m - margin), rng.uniform(margin, world.height_m - margin)])
            kind = 0 if circles_only else int(rng.integers(0, 4))  # 0: circle, 1-3: polygon with 3 + kind sides
            rotation = 0.0 if circles_only else float(rng.uniform(0, 2 * np.pi))
            if keep_out is not None and keep_out(center, radius):
                continue
            if np.any(np.linalg.norm(keep_free - center, axis=1) < world.start_clearance_m + radius):
                continue
            if any(np.linalg.norm(c - center) < r + radius + 1.0 for c, r in placed):
                continue
            obstacle: Obstacle = (
                CircleObstacle((float(center[0]), float(center[1])), radius)
                if kind == 0
                else PolygonObstacle(_polygon_vertices(center, radius, kind + 3, rotation))
            )
            obstacles.append(obstacle)
            placed.append((center, radius))
            break
        else:
            raise ValueError(
                f"could not place {world.n_random_obstacles} random obstacles in a "
                f"{world.width_m} x {world.height_m} m arena; lower world.n_random_obstacles"
            )
    return tuple(obstacles)
