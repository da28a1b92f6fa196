"""Writes sim_trajectory.npz: a short World + LaserScanner + detect run recorded with the pre-batch code.

Run from the repository root: ``python tests/data/make_sim_trajectory.py``. The test
``tests/test_batched_sim.py`` replays the same inputs and compares bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopnav_env.config import build_config
from coopnav_env.sim.sensors import LaserScanner, detect
from coopnav_env.sim.world import World, default_start_poses

STEPS = 80
CASES = {"default": {}, "crowded": {"n_robots": 4, "world": {"n_random_obstacles": 14}}}


def record(name: str, overrides: dict, seed: int) -> dict[str, np.ndarray]:
    config = build_config(**overrides)
    rng = np.random.default_rng(seed)
    world = World(config, default_start_poses(config), rng)
    laser = LaserScanner(config, world)
    n = config.n_robots
    # Inputs drawn once up front; a strong steady push so robots meet walls, obstacles and each other.
    speed = rng.uniform(0.3, 1.0, (STEPS, n))
    steering = rng.uniform(-0.5, 0.5, (STEPS, n))
    poses, collisions, scans, visible, ranges, bearings = [], [], [], [], [], []
    for k in range(STEPS):
        world.advance(speed[k], steering[k], config.dt_s)
        p = world.robot_poses()
        poses.append(p)
        collisions.append(world.collisions())
        scans.append(laser.scan(p, rng))
        d = detect(config, world, p, rng)
        visible.append(d.visible)
        ranges.append(d.ranges)
        bearings.append(d.bearings)
    return {
        f"{name}_speed": speed,
        f"{name}_steering": steering,
        f"{name}_poses": np.array(poses),
        f"{name}_collisions": np.array(collisions),
        f"{name}_scans": np.array(scans),
        f"{name}_visible": np.array(visible),
        f"{name}_ranges": np.array(ranges),
        f"{name}_bearings": np.array(bearings),
    }


if __name__ == "__main__":
    arrays: dict[str, np.ndarray] = {}
    for seed, (name, overrides) in enumerate(CASES.items()):
        arrays.update(record(name, overrides, seed))
    np.savez_compressed(Path(__file__).with_name("sim_trajectory.npz"), **arrays)
    for key, value in arrays.items():
        print(key, value.shape)
