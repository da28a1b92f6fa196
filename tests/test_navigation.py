"""Navigation behaviours: pure pursuit, perception-vector avoidance, blending, splines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopnav_env.config import RobotConfig
from coopnav_env.filter.kinematics import BicycleModel
from coopnav_env.nav.navigation import (
    NavigationGains,
    PathFollower,
    blend_weight,
    perception_vector,
    pure_pursuit_steering,
    reactive_steering,
)
from coopnav_env.nav.paths import Path, catmull_rom_closed, circle, resample
from coopnav_env.nav.splines import plan_to_pose

ROBOT = RobotConfig()
ANGLES = np.concatenate([np.linspace(-1.0, 1.0, 32), np.linspace(-1.0, 1.0, 32) + math.pi])
RANGE_MAX = 6.0


def _drive(path: Path, pose: np.ndarray, steps: int) -> tuple[np.ndarray, PathFollower]:
    """Noise-free closed loop on the true pose (isolates the controller)."""
    follower = PathFollower(path, ROBOT, ANGLES, RANGE_MAX)
    model = BicycleModel(ROBOT.wheelbase_m)
    free = np.full(len(ANGLES), RANGE_MAX)
    poses = []
    for _ in range(steps):
        action = follower.command(pose, free)
        speed = np.array([action[0] * ROBOT.max_speed_mps])
        pose = model.step(pose[None], speed, np.array([action[1] * ROBOT.max_steering_rad]), 0.1)[0]
        poses.append(pose)
    return np.asarray(poses), follower


def test_pure_pursuit_converges_onto_straight_line() -> None:
    line = Path(resample(np.array([[0.0, 0.0], [200.0, 0.0]]), False), False)
    poses, _ = _drive(line, np.array([0.0, 3.0, 0.4]), 400)
    assert abs(poses[-1, 1]) < 0.05
    assert abs(poses[-1, 2]) < 0.05
    assert poses[-1, 0] > 20.0


def test_pure_pursuit_converges_onto_circle_and_counts_loops() -> None:
    ring = circle((0.0, 0.0), 5.0)
    poses, follower = _drive(ring, np.array([7.0, 0.0, math.pi / 2]), 800)
    radial = np.hypot(poses[-200:, 0], poses[-200:, 1])
    assert np.max(np.abs(radial - 5.0)) < 0.15
    assert follower.loops > 1.5  # 800 steps at 0.8 m/s: about 64 m, two loops of 31 m


def test_pure_pursuit_sign_left_target_steers_left() -> None:
    assert pure_pursuit_steering(np.array([0.0, 0.0, 0.0]), np.array([2.0, 1.0]), 0.5) > 0
    assert pure_pursuit_steering(np.array([0.0, 0.0, 0.0]), np.array([2.0, -1.0]), 0.5) < 0


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_avoidance_turns_away_from_obstacle_side(side: float) -> None:
    ranges = np.full(len(ANGLES), RANGE_MAX)
    ranges[(np.sign(ANGLES) == side) & (np.abs(ANGLES) > 0.2) & (np.abs(ANGLES) < 0.7)] = 1.0
    phi_d, clearance = perception_vector(ranges, ANGLES, RANGE_MAX)
    assert np.sign(phi_d) == side
    assert clearance == pytest.approx(1.0)
    assert np.sign(reactive_steering(phi_d, 0.5, NavigationGains().k1, NavigationGains().k2)) == -side
    # End to end: straight path ahead, obstacle on one side: the follower steers to the other.
    line = Path(resample(np.array([[0.0, 0.0], [50.0, 0.0]]), False), False)
    follower = PathFollower(line, ROBOT, ANGLES, RANGE_MAX)
    action = follower.command(np.array([0.0, 0.0, 0.0]), ranges)
    assert np.sign(action[1]) == -side
    assert action[0] > 0


def test_obstacle_dead_ahead_does_not_deadlock() -> None:
    ranges = np.full(len(ANGLES), RANGE_MAX)
    ranges[np.abs(ANGLES) < 0.3] = 1.2
    line = Path(resample(np.array([[0.0, 0.0], [50.0, 0.0]]), False), False)
    action = PathFollower(line, ROBOT, ANGLES, RANGE_MAX).command(np.array([0.0, 0.0, 0.0]), ranges)
    assert abs(action[1]) > 0.3


def test_free_scan_gives_pure_path_following() -> None:
    phi_d, clearance = perception_vector(np.full(len(ANGLES), RANGE_MAX), ANGLES, RANGE_MAX)
    assert (phi_d, clearance) == (0.0, RANGE_MAX)
    assert blend_weight(clearance, 4.0, 1.4) > 0.95


def test_blend_weight_in_unit_interval_and_monotone() -> None:
    d = np.linspace(0.0, 50.0, 1000)
    g = np.array([blend_weight(x, 4.0, 1.4) for x in d])
    assert np.all((g >= 0) & (g <= 1))
    assert np.all(np.diff(g) >= 0)
    assert g[0] < 0.1 and g[-1] > 0.99


def test_spline_meets_end_pose_and_curvature_bound() -> None:
    rng = np.random.default_rng(3)
    kmax = math.tan(ROBOT.max_steering_rad) / ROBOT.wheelbase_m
    for _ in range(50):
        start = np.array([*rng.uniform(0, 8, 2), rng.uniform(-math.pi, math.pi)])
        goal = np.array([*rng.uniform(0, 8, 2), rng.uniform(-math.pi, math.pi)])
        path = plan_to_pose(start, goal, kmax)
        assert np.linalg.norm(path.point(path.length) - goal[:2]) < 0.05
        assert np.linalg.norm(path.point(0.0) - start[:2]) < 0.05
        assert abs(math.remainder(float(path.heading(path.length - 1e-3)) - goal[2], 2 * math.pi)) < 0.1
        assert np.max(np.abs(path.curvature()[2:-2])) <= kmax


def test_closed_spline_and_arc_length() -> None:
    path = catmull_rom_closed([(0, 0), (10, 0), (10, 10), (0, 10)])
    assert path.length == pytest.approx(np.sum(np.hypot(*np.diff(np.vstack([path.points, path.points[:1]]), axis=0).T)))
    assert path.signed_area() > 0 and path.reversed().signed_area() < 0
    s = path.nearest(path.point(12.3) + np.array([0.01, 0.0]))
    assert s == pytest.approx(12.3, abs=0.1)
