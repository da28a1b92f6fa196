"""Regression tests for the bugs of issue 9: each failed before its fix."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import coopnav_env
from coopnav_env import CircleObstacle, ConfigError, PolygonObstacle, Scenario, Trace, load_obstacles
from coopnav_env.nav.paths import circle
from coopnav_env.sim.world import default_start_poses

SMALL = {"filter": {"n_particles": 64}, "sensors": {"n_rays": 16}}


def test_terms_in_info_are_the_applied_ones_for_a_stopped_robot() -> None:
    env = coopnav_env.parallel_env(n_robots=1, filter={"n_particles": 64, "update_only_when_moving": True},
                                   sensors={"n_rays": 16})
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"robot_0": np.zeros(2)})  # stopped beside the beacon: no update happens
    assert infos["robot_0"]["sees_beacon"] or infos["robot_0"]["seen_by_beacon"]
    assert infos["robot_0"]["beacon_terms"] == 0
    _, _, _, _, infos = env.step({"robot_0": np.array([0.3, 0.0])})  # moving: the beacon terms count
    assert infos["robot_0"]["beacon_terms"] > 0


def test_localizer_before_reset_is_a_clear_error() -> None:
    env = coopnav_env.parallel_env(**SMALL)
    with pytest.raises(RuntimeError, match="after reset"):
        _ = env.localizer
    env.reset(seed=0)
    assert env.localizer.n_robots == 3


@pytest.mark.parametrize(("overrides", "message"), [
    ({"n_robots": True}, "n_robots must be an int"),
    ({"max_cycles": False}, "max_cycles"),
    ({"world": {"width_m": None}}, "world.width_m"),
    ({"sensors": {"n_rays": True}}, "sensors.n_rays"),
    ({"beacon": {"position_m": 5}}, "beacon"),
])
def test_wrong_types_raise_config_errors(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        coopnav_env.build_config(**overrides)


def test_scenario_placement_raises_instead_of_placing_fewer() -> None:
    crowded = Scenario("crowded", 12, 12, (6.0, 6.0), {"loop": circle((6.0, 6.0), 3.0)}, n_random_obstacles=40)
    with pytest.raises(ValueError, match="could not place 40 random obstacles"):
        crowded.random_obstacles(0)


def test_saved_traces_keep_polygon_obstacles(tmp_path) -> None:
    square = PolygonObstacle(((1.0, 1.0), (2.0, 1.0), (2.0, 2.0), (1.0, 2.0)))
    triangle = PolygonObstacle(((5.0, 5.0), (6.0, 5.0), (5.5, 6.0)))
    obstacles = (CircleObstacle((3.0, 4.0), 0.5), square, triangle)
    trace = Trace(dt_s=0.1, true_poses=[np.zeros((1, 3))], estimates=[np.zeros((1, 3))], errors=[np.zeros(1)],
                  obstacles=obstacles)
    trace.save(tmp_path / "trace.npz", tracked=np.array([0]))
    assert load_obstacles(dict(np.load(tmp_path / "trace.npz"))) == obstacles


def test_render_trails_are_bounded() -> None:
    env = coopnav_env.parallel_env(n_robots=2, max_cycles=5000, render_trail_steps=100, **SMALL)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def run(steps: int) -> None:
        for _ in range(steps):
            env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})

    run(150)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    run(1000)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    # What the env itself keeps (numba's dispatcher has its own small per-call growth, not the env's).
    only_env = [tracemalloc.Filter(True, "*coopnav_env/sim/env.py")]
    diffs = after.filter_traces(only_env).compare_to(before.filter_traces(only_env), "filename")
    growth = sum(stat.size_diff for stat in diffs)
    assert len(env.true_paths) == len(env.estimated_paths) == 100
    assert growth < 50_000, f"the env's memory grew by {growth} bytes over 1000 steps"  # unbounded: ~0.25 MB


def test_decode_is_the_inverse_of_the_observation_builder() -> None:
    env = coopnav_env.parallel_env(**SMALL)
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(30):
        observations, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
    layout, localizer = env.observation_layout, env.localizer
    for i, agent in enumerate(env.possible_agents):
        view = layout.decode(observations[agent])
        np.testing.assert_allclose(view.pose[:2], localizer.estimates[i, :2], atol=1e-4)
        assert abs(np.angle(np.exp(1j * (view.pose[2] - localizer.estimates[i, 2])))) < 1e-5
        np.testing.assert_allclose(view.ranges_m, np.clip(env.last_scan[i], 0, env.config.sensors.range_max_m), atol=1e-5)
        others = [j for j in range(3) if j != i]
        for k, j in enumerate(others):
            np.testing.assert_allclose(view.teammate_position_m(k), localizer.estimates[j, :2], atol=1e-3)
            assert view.sees_teammate[k] == env.last_detections.visible[i + 1, j + 1]
        assert view.sees_beacon == env.last_detections.visible[i + 1, 0]
    with pytest.raises(ValueError, match="shape"):
        layout.decode(observations["robot_0"][:-1])
    assert default_start_poses(env.config).shape == (3, 3)
