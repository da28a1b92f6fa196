"""PettingZoo's own checks, determinism, pickling, errors and the no-ground-truth rule."""

from __future__ import annotations

import inspect
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, render_test
from pettingzoo.utils import parallel_to_aec

import coopnav_env
from coopnav_env.sim.observation import build_observations


def random_actions(env, rng: np.random.Generator) -> dict:
    return {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}


def test_parallel_api(small_config) -> None:
    parallel_api_test(coopnav_env.parallel_env(**small_config), num_cycles=300)


def test_aec_api_over_many_steps(small_config) -> None:
    api_test(parallel_to_aec(coopnav_env.parallel_env(**small_config)), num_cycles=300)
    api_test(coopnav_env.env(**small_config), num_cycles=100)


def test_max_cycles() -> None:
    max_cycles_test(coopnav_env)


def test_parallel_seed(small_config) -> None:
    parallel_seed_test(lambda: coopnav_env.parallel_env(**small_config), num_cycles=50)


def test_render_rgb_array_headless(small_config) -> None:
    render_test(lambda render_mode=None: coopnav_env.env(render_mode=render_mode, **small_config))
    env = coopnav_env.parallel_env(render_mode="rgb_array", **small_config)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        env.step(random_actions(env, rng))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.shape[1] == env.config.render_size_px
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5  # something was drawn
    env.close()
    env.close()  # idempotent


def test_observations_stay_in_space_over_long_random_runs(small_config) -> None:
    env = coopnav_env.parallel_env(**small_config)
    rng = np.random.default_rng(1)
    for seed in range(3):
        observations, _ = env.reset(seed=seed)
        while env.agents:
            for agent, obs in observations.items():
                assert env.observation_space(agent).contains(obs), agent
            observations, *_ = env.step({a: rng.uniform(-1.5, 1.5, 2) for a in env.agents})


def run_episode(seed: int, steps: int, config: dict) -> tuple[list, list, list]:
    env = coopnav_env.parallel_env(max_cycles=steps, **config)
    observations, infos = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    obs_log, reward_log, info_log = [observations], [], [infos]
    while env.agents:
        observations, rewards, _, _, infos = env.step(random_actions(env, rng))
        obs_log.append(observations)
        reward_log.append(rewards)
        info_log.append(infos)
    return obs_log, reward_log, info_log


def assert_same_run(a, b) -> None:
    for obs_a, obs_b in zip(a[0], b[0]):
        for agent in obs_a:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
    assert a[1] == b[1]
    for info_a, info_b in zip(a[2], b[2]):
        for agent in info_a:
            np.testing.assert_array_equal(info_a[agent]["true_pose"], info_b[agent]["true_pose"])
            assert info_a[agent]["position_error"] == info_b[agent]["position_error"]


def test_two_envs_same_seed_same_1000_steps() -> None:
    config = {"filter": {"n_particles": 256}}
    assert_same_run(run_episode(7, 1000, config), run_episode(7, 1000, config))
    other = run_episode(8, 50, config)
    assert other[1] != run_episode(7, 50, config)[1]


def test_same_seed_same_trajectory_across_processes(small_config) -> None:
    code = (
        "import numpy as np, coopnav_env\n"
        "env = coopnav_env.parallel_env(n_robots=3, filter={'n_particles': 128}, sensors={'n_rays': 16})\n"
        "env.reset(seed=3)\n"
        "rng = np.random.default_rng(3)\n"
        "for _ in range(200):\n"
        "    out = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})\n"
        "print(repr([out[4][a]['true_pose'].tolist() + out[4][a]['estimate'].tolist() for a in env.possible_agents]))\n"
    )
    results = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout for _ in range(2)]
    assert results[0] == results[1] and results[0].strip()


def test_a_robot_drives_with_the_same_actuation_noise_in_a_team_of_any_size() -> None:
    # Common random numbers: robot 0's speed and steering noise and its biases come from its own stream, so a lone
    # robot and a team's robot 0 on one seed make the same true path (the paired comparisons rest on it).
    robot = {"speed_bias_std_frac": 0.05, "steering_bias_std_rad": 0.01, "steering_noise_std_rad": 0.03}
    team_poses = np.array([[3.0, 3.0, 0.0], [3.0, 6.0, 0.0], [3.0, 9.0, 0.0]])
    paths = []
    for n_robots in (1, 2, 3):
        env = coopnav_env.parallel_env(n_robots=n_robots, start_poses=team_poses[:n_robots].tolist(), robot=robot,
                                       filter={"n_particles": 64}, sensors={"n_rays": 8})  # fmt: skip
        env.reset(seed=11)
        path = []
        for step in range(40):
            actions = {a: np.zeros(2, dtype=np.float32) for a in env.agents}
            actions["robot_0"] = np.array([0.6, 0.5 * np.sin(step / 6)], dtype=np.float32)
            infos = env.step(actions)[4]
            path.append(infos["robot_0"]["true_pose"])
        paths.append(np.array(path))
    assert np.ptp(paths[0][:, 0]) > 1.0  # it drove
    np.testing.assert_allclose(paths[1], paths[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(paths[2], paths[0], rtol=0, atol=1e-9)


def test_pickle_round_trip_mid_episode(small_config) -> None:
    env = coopnav_env.parallel_env(**small_config)
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(30):
        env.step(random_actions(env, rng))
    clone = pickle.loads(pickle.dumps(env))
    actions = [random_actions(env, rng) for _ in range(30)]
    for action in actions:
        out_a = env.step(action)
        out_b = clone.step(action)
        for agent in env.possible_agents:
            np.testing.assert_allclose(out_a[0][agent], out_b[0][agent], atol=1e-6)
            np.testing.assert_allclose(out_a[4][agent]["true_pose"], out_b[4][agent]["true_pose"], atol=1e-6)


def test_bad_actions_raise_and_out_of_bounds_clip_with_one_warning(small_config) -> None:
    env = coopnav_env.parallel_env(**small_config)
    env.reset(seed=0)
    good = {a: np.zeros(2) for a in env.agents}
    with pytest.raises(ValueError, match=r"robot_1 is not finite"):
        env.step({**good, "robot_1": np.array([np.nan, 0.0])})
    with pytest.raises(ValueError, match=r"robot_0 must have shape \(2,\)"):
        env.step({**good, "robot_0": np.zeros(3)})
    with pytest.raises(ValueError, match="missing actions"):
        env.step({"robot_0": np.zeros(2)})
    with pytest.raises(ValueError, match="unknown"):
        env.step({**good, "robot_9": np.zeros(2)})
    with pytest.warns(UserWarning, match="clipped"):
        obs, *_ = env.step({**good, "robot_0": np.array([5.0, -3.0])})
    np.testing.assert_array_equal(obs["robot_0"][env.observation_layout.slices["last_command"]], [1.0, -1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.step({**good, "robot_0": np.array([5.0, -3.0])})  # warned once only


def test_step_before_reset_raises(small_config) -> None:
    with pytest.raises(RuntimeError, match="reset"):
        coopnav_env.parallel_env(**small_config).step({})


def test_observation_is_built_from_sensors_and_belief_only(small_config) -> None:
    # The builder cannot see the world: its inputs are sensor readings and beliefs.
    parameters = set(inspect.signature(build_observations).parameters)
    assert parameters == {"config", "layout", "scan", "detections", "estimates", "covariances", "ess_fraction", "last_actions"}
    env = coopnav_env.parallel_env(**small_config)
    env.reset(seed=2)
    rng = np.random.default_rng(2)
    for _ in range(40):
        observations, *_ = env.step(random_actions(env, rng))
    # Moving the true robots without touching sensors or beliefs leaves the observation unchanged.
    for body in env.world.bodies:
        body.position = (body.position.x + 3.0, body.position.y - 2.0)
    rebuilt = env._observations()
    for agent in env.possible_agents:
        np.testing.assert_array_equal(observations[agent], rebuilt[agent])
    # ... and the belief part equals the filter's estimate, not the true pose.
    layout = env.observation_layout.slices
    estimate = env.localizer.estimates[0]
    expected = [2 * estimate[0] / env.config.world.width_m - 1, 2 * estimate[1] / env.config.world.height_m - 1]
    np.testing.assert_allclose(observations["robot_0"][layout["belief_position"]], expected, atol=1e-6)


def test_observation_layout_is_published_and_complete(small_config) -> None:
    env = coopnav_env.parallel_env(**small_config)
    layout = env.observation_layout
    widths = {name: part.stop - part.start for name, part in layout.slices.items()}
    assert widths["laser"] == 16 and widths["teammate_detections"] == 8 and widths["teammate_estimates"] == 10
    assert sum(widths.values()) == env.observation_space("robot_0").shape[0]


def test_info_reports_metrics_and_reward_is_minus_error(small_config) -> None:
    env = coopnav_env.parallel_env(collision_penalty=0.0, **small_config)
    env.reset(seed=0)
    _, rewards, terminations, truncations, infos = env.step({a: np.array([0.5, 0.0]) for a in env.agents})
    for agent in env.possible_agents:
        info = infos[agent]
        error = np.linalg.norm(info["estimate"][:2] - info["true_pose"][:2])
        assert info["position_error"] == pytest.approx(error)
        assert rewards[agent] == pytest.approx(-0.1 * error)
        assert {"ess", "nees", "sees_beacon", "seen_by_beacon", "collisions", "heading_error"} <= set(info)
    assert not any(terminations.values()) and not any(truncations.values())


def test_registered_with_pettingzoo() -> None:
    import pettingzoo

    make = getattr(pettingzoo, "make", None)
    if make is None:
        pytest.skip("this pettingzoo has no registry")
    env = make("parallel", "coopnav/coopnav_v0", n_robots=2, filter={"n_particles": 32})
    assert env.metadata["name"] == "coopnav_v0"
    assert isinstance(env, coopnav_env.CoopNavEnv) and env.possible_agents == ["robot_0", "robot_1"]


def test_every_reset_builds_a_new_space(small_config) -> None:
    env = coopnav_env.parallel_env(**small_config)
    env.reset(seed=0)
    first = env.world.space
    env.reset(seed=0)
    assert env.world.space is not first


def test_single_robot_and_numpy_backend_run(small_config) -> None:
    paper_likelihood = {"n_particles": 64, "likelihood": "paper", "teammate_combination": "adaptive"}
    env = coopnav_env.parallel_env(n_robots=1, backend="numpy", filter=paper_likelihood)
    observations, _ = env.reset(seed=0)
    assert observations["robot_0"].shape == env.observation_space("robot_0").shape
    for _ in range(20):
        observations, *_ = env.step({"robot_0": np.array([0.5, 0.2])})
    assert env.observation_space("robot_0").contains(observations["robot_0"])
