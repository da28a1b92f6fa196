"""Training layer: VecEnv adapter semantics, single-agent wrapper, reward, determinism, learning signal."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from training.arena import run_episode, scenario_for
from training.policies import ConstantController, make_controller
from training.routes import ProgressTracker
from training.scenarios import FixedLayout, get_scenario
from training.single_agent import SingleAgentEnv
from training.task import CoopNavTask
from training.vec_env import MultiAgentVecEnv

FULL_SPEED = np.array([1.0, 0.0])  # guided: full speed on the route


def short_tiny(max_cycles: int, n_robots: int = 1):
    scenario = get_scenario("tiny_loop", n_robots=n_robots)
    return dataclasses.replace(scenario, layout=FixedLayout({**scenario.layout.kwargs, "max_cycles": max_cycles}))


def test_truncation_sets_time_limit_flag_and_terminal_observation() -> None:
    venv = MultiAgentVecEnv(short_tiny(5, n_robots=2), "guided", n_copies=2)
    venv.seed(0)
    venv.reset()
    for step in range(5):
        obs, _, dones, infos = venv.step(np.tile(FULL_SPEED, (venv.num_envs, 1)))
        if step < 4:
            assert not dones.any() and all("terminal_observation" not in i for i in infos)
    assert dones.all()
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    time_index = venv.observation_space.shape[0] - 5  # first task feature: time fraction in [-1, 1]
    for slot, info in enumerate(infos):
        assert info["terminal_observation"][time_index] == pytest.approx(1.0)  # last step of the episode
        assert obs[slot, time_index] == pytest.approx(-1.0)  # already the next episode's first observation


def test_loop_completion_terminates_without_truncation_flag() -> None:
    venv = MultiAgentVecEnv(get_scenario("tiny_loop"), "guided", n_copies=1)
    venv.seed(1)
    venv.reset()
    for _ in range(300):
        _, rewards, dones, infos = venv.step(np.tile(FULL_SPEED, (1, 1)))
        if dones[0]:
            break
    assert dones[0] and infos[0]["TimeLimit.truncated"] is False
    assert infos[0]["route_laps"] >= 1.0 and rewards[0] > 10  # the loop bonus was paid on this step


def _rollout(venv: MultiAgentVecEnv, seed: int, steps: int = 20) -> np.ndarray:
    venv.seed(seed)
    frames = [venv.reset()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        frames.append(venv.step(rng.uniform(-1, 1, (venv.num_envs, 2)))[0])
    return np.stack(frames)


def test_seeding_reproduces_and_distinguishes_rollouts() -> None:
    scenario = get_scenario("tiny_loop", n_robots=2)
    a = _rollout(MultiAgentVecEnv(scenario, "direct", n_copies=2), seed=7)
    b = _rollout(MultiAgentVecEnv(scenario, "direct", n_copies=2), seed=7)
    c = _rollout(MultiAgentVecEnv(scenario, "direct", n_copies=2), seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a[:, 0], a[:, 2])  # copies get different seeds (seed + k)


def test_subprocess_copies_match_in_process_copies() -> None:
    scenario = get_scenario("tiny_loop")
    local = _rollout(MultiAgentVecEnv(scenario, "guided", n_copies=2), seed=3, steps=10)
    remote_env = MultiAgentVecEnv(scenario, "guided", n_copies=2, subprocess=True)
    try:
        remote = _rollout(remote_env, seed=3, steps=10)
    finally:
        remote_env.close()
    np.testing.assert_array_equal(local, remote)


@pytest.mark.parametrize("n_robots", [1, 2])
def test_single_agent_wrapper_passes_gymnasium_and_sb3_checks(n_robots: int) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    gym_check_env(SingleAgentEnv(get_scenario("tiny_loop", n_robots=n_robots)), skip_render_check=True)
    sb3_check_env(SingleAgentEnv(get_scenario("tiny_loop", n_robots=n_robots)), warn=True)


def test_progress_is_not_credited_outside_the_corridor() -> None:
    path = get_scenario("tiny_loop").paths[0]
    center = np.array([6.0, 6.0])
    inside, outside = ProgressTracker(path, max_step_m=0.5), ProgressTracker(path, max_step_m=0.5)
    inside.reset(path.point(0.0))
    outside.reset(path.point(0.0))
    for k in range(1, 60):
        s = 0.2 * k
        point = path.point(s)
        inside.step(point)
        outside.step(center + 2.0 * (point - center))  # the same lap on a circle 3 m outside the route
    assert inside.total_m == pytest.approx(0.2 * 59, rel=1e-3)
    assert outside.total_m == 0.0


def test_never_moving_scores_worse_than_single_robot_baseline() -> None:
    baseline = make_controller("scripted:single_robot")
    team = scenario_for(baseline, "short_loop")
    assert team is not None
    moving = CoopNavTask(team, baseline.action_mode)
    still = CoopNavTask(team, "direct")  # the same robot, start and obstacles
    for seed in (100_000, 100_001):
        stopped = run_episode(still, ConstantController("still", (0.0, 0.0), "direct"), seed)
        driven = run_episode(moving, baseline, seed)
        assert stopped["mean_error_m"] < driven["mean_error_m"]  # standing still *is* better localized ...
        assert stopped["return"] < driven["return"] - 50  # ... but the unfinished route costs more
        assert stopped["route_completion"] == 0.0 and driven["route_completion"] == 1.0


def test_scripted_teams_come_from_the_baselines() -> None:
    propagator = make_controller("scripted:propagator")
    assert scenario_for(propagator, "short_loop") is None  # needs far_loop's three paths: skipped
    team = scenario_for(propagator, "far_loop")
    assert team is not None and team.required == (False, True, True)  # the propagator need not close a loop
    masters = scenario_for(make_controller("scripted:master_slaves_3"), "short_loop")
    assert masters is not None and masters.n_robots == 3
    kwargs = masters.env_kwargs(100_000)
    assert kwargs["filter"]["update_only_when_moving"] is True  # the strategy's own filter options reach the env
