"""The pymunk world, the batched ray cast against pymunk, and detections (V flags)."""

from __future__ import annotations

import numpy as np
import pymunk
import pytest

from coopnav_env.config import CircleObstacle, PolygonObstacle, build_config
from coopnav_env.filter.measurements import BEACON
from coopnav_env.sim.raycast import cast_rays
from coopnav_env.sim.sensors import LaserScanner, detect, in_field_of_view, laser_ray_angles
from coopnav_env.sim.world import World, default_start_poses


def make_world(seed: int, **overrides) -> World:
    config = build_config(**overrides)
    return World(config, default_start_poses(config), np.random.default_rng(seed))


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("seed", range(6))
def test_batched_ray_cast_matches_pymunk_segment_query(seed: int, backend: str) -> None:
    world = make_world(seed, world={"n_random_obstacles": 10})
    rng = np.random.default_rng(100 + seed)
    poses = world.robot_poses()
    box_segments = world.robot_box_segments(poses)
    segments = np.vstack([world.obstacle_segments, box_segments])
    circles = np.vstack([world.obstacle_circles, world.beacon_circle])
    origins = np.column_stack([rng.uniform(0.5, 29.5, 300), rng.uniform(0.5, 19.5, 300)])
    free = [world.space.point_query_nearest(tuple(o), 0.0, pymunk.ShapeFilter()) is None for o in origins]
    origins = origins[free]
    angles = rng.uniform(-np.pi, np.pi, len(origins))
    max_range = 8.0
    ours = cast_rays(origins, angles, max_range, segments, circles, backend=backend)
    for origin, angle, distance in zip(origins, angles, ours):
        end = origin + max_range * np.array([np.cos(angle), np.sin(angle)])
        hit = world.space.segment_query_first(tuple(origin), tuple(end), 0.0, pymunk.ShapeFilter())
        expected = max_range if hit is None else hit.alpha * max_range
        assert distance == pytest.approx(expected, abs=1e-6)


def test_laser_ignores_own_body_and_sees_a_teammate() -> None:
    config = build_config(
        n_robots=2, start_poses=((10.0, 10.0, 0.0), (13.0, 10.0, np.pi)), world={"n_random_obstacles": 0}, sensors={"n_rays": 6}
    )
    world = World(config, default_start_poses(config), np.random.default_rng(0))
    laser = LaserScanner(config, world)
    ranges = laser.true_ranges(world.robot_poses())
    angles = laser_ray_angles(config.sensors)
    ahead = int(np.argmin(np.abs(angles)))
    # The first robot sees the second's rear face 3 m - half a length ahead, not its own box at 0.35 m.
    assert ranges[0, ahead] == pytest.approx(3.0 - config.robot.length_m / 2, abs=1e-6)
    assert np.all(ranges > config.robot.width_m / 2)


def test_ray_angles_cover_front_and_rear_sectors() -> None:
    config = build_config(sensors={"n_rays": 8, "sector_half_width_rad": 0.5})
    angles = laser_ray_angles(config.sensors)
    np.testing.assert_allclose(angles[:4], np.linspace(-0.5, 0.5, 4))
    assert np.all(in_field_of_view(angles, config.sensors))
    assert not in_field_of_view(np.array([np.pi / 2]), config.sensors)[0]
    full = build_config(sensors={"n_rays": 9, "full_circle": True})
    assert len(laser_ray_angles(full.sensors)) == 9


def test_detections_respect_range_field_of_view_and_line_of_sight() -> None:
    obstacles = (CircleObstacle((15.0, 14.0), 1.0),)
    config = build_config(
        n_robots=3,
        start_poses=((8.0, 10.0, 0.0), (12.0, 10.0, np.pi / 2), (15.0, 17.0, -np.pi / 2)),
        world={"n_random_obstacles": 0, "obstacles": obstacles},
        beacon={"position_m": (5.0, 10.0), "range_m": 5.0},
        sensors={"range_max_m": 6.0, "sector_half_width_rad": np.pi / 4},
    )
    world = World(config, default_start_poses(config), np.random.default_rng(0))
    d = detect(config, world, world.robot_poses(), np.random.default_rng(0))
    r0, r1, r2 = 1, 2, 3
    assert d.visible[BEACON, r0] and d.visible[r0, BEACON]  # 3 m, robot 0 sees it in its rear sector
    assert not d.visible[BEACON, r1]  # 7 m > beacon range
    assert d.visible[r0, r1]  # 4 m straight ahead
    assert not d.visible[r1, r0]  # robot 1 faces +y: robot 0 is at 90 deg, outside both sectors
    assert not d.visible[r2, r1] and not d.visible[r1, r2]  # facing each other but the obstacle blocks
    assert not d.visible.diagonal().any()
    assert d.ranges[r0, r1] == pytest.approx(4.0, abs=0.3)
    assert d.bearings[r0, BEACON] == pytest.approx(np.pi, abs=0.1) or d.bearings[r0, BEACON] == pytest.approx(-np.pi, abs=0.1)


def test_robot_driving_into_a_wall_is_stopped_and_counted() -> None:
    config = build_config(n_robots=1, start_poses=((27.0, 10.0, 0.0),), world={"n_random_obstacles": 0})
    world = World(config, default_start_poses(config), np.random.default_rng(0))
    for _ in range(60):
        world.advance(np.array([1.0]), np.array([0.0]), 0.1)
    pose = world.robot_poses()[0]
    assert pose[0] < 30.0 - config.robot.length_m / 2 + 0.05
    assert world.collisions()[0] >= 1


def test_random_obstacles_keep_start_area_free_and_repeat_by_seed() -> None:
    config = build_config(world={"n_random_obstacles": 12})
    a = make_world(5, world={"n_random_obstacles": 12})
    b = make_world(5, world={"n_random_obstacles": 12})
    assert a.obstacles == b.obstacles and len(a.obstacles) == 12
    beacon = np.asarray(config.beacon.position_m)
    for obstacle in a.obstacles:
        centre = np.asarray(obstacle.center_m if isinstance(obstacle, CircleObstacle) else np.mean(obstacle.vertices_m, axis=0))
        assert np.linalg.norm(centre - beacon) > config.world.start_clearance_m
    assert any(isinstance(o, PolygonObstacle) for o in a.obstacles)


def test_overcrowded_arena_and_blocked_start_raise() -> None:
    with pytest.raises(ValueError, match="could not place"):
        make_world(0, world={"n_random_obstacles": 200, "random_obstacle_size_m": (1.5, 1.5)})
    with pytest.raises(ValueError, match="overlaps"):
        make_world(0, world={"n_random_obstacles": 0, "obstacles": (CircleObstacle((7.0, 10.0), 1.0),)})


def test_free_driving_world_follows_the_bicycle_model() -> None:
    from coopnav_env.filter.kinematics import BicycleModel

    config = build_config(n_robots=1, start_poses=((10.0, 10.0, 0.0),), world={"n_random_obstacles": 0})
    world = World(config, default_start_poses(config), np.random.default_rng(0))
    model = BicycleModel(config.robot.wheelbase_m)
    expected = np.array([[10.0, 10.0, 0.0]])
    for _ in range(100):  # 10 s on a circle of radius l / tan(0.3) = 1.6 m
        world.advance(np.array([1.0]), np.array([0.3]), 0.1)
        expected = model.step(expected, np.array([1.0]), np.array([0.3]), 0.1)
    pose = world.robot_poses()[0]
    assert np.linalg.norm(pose[:2] - expected[0, :2]) < 0.05
    assert abs(np.angle(np.exp(1j * (pose[2] - expected[0, 2])))) < 0.03
