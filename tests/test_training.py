"""Training layer: VecEnv adapter semantics, worker errors, determinism, the arena on the task envs."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

from coopnav_env import CoopNavTaskEnv, get_scenario, make_team, still
from training.arena import episode_metrics, team_for
from training.policies import make_controller
from training.vec_env import MultiAgentVecEnv

FULL_SPEED = np.array([1.0, 0.0])  # guided: full speed on the route


def tiny(max_cycles: int | None = None, n_robots: int = 1, action_mode: str = "guided") -> dict:
    kwargs = {"scenario": "tiny_loop", "team": "convoy" if n_robots > 1 else "single", "n_robots": n_robots,
              "action_mode": action_mode}
    return {**kwargs, "max_cycles": max_cycles} if max_cycles else kwargs


def test_truncation_sets_time_limit_flag_and_terminal_observation() -> None:
    venv = MultiAgentVecEnv(tiny(5, n_robots=2), n_copies=2)
    venv.seed(0)
    venv.reset()
    for step in range(5):
        obs, _, dones, infos = venv.step(np.tile(FULL_SPEED, (venv.num_envs, 1)))
        if step < 4:
            assert not dones.any() and all("terminal_observation" not in i for i in infos)
    assert dones.all()
    assert all(i["TimeLimit.truncated"] is True for i in infos)
    time_index = venv.get_attr("observation_layout")[0].slices["route"].start  # time fraction in [-1, 1]
    for slot, info in enumerate(infos):
        assert info["terminal_observation"][time_index] == pytest.approx(1.0)  # last step of the episode
        assert obs[slot, time_index] == pytest.approx(-1.0)  # already the next episode's first observation


def test_loop_completion_terminates_without_truncation_flag() -> None:
    venv = MultiAgentVecEnv(tiny(), n_copies=1)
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
    kwargs = tiny(n_robots=2, action_mode="direct")
    a = _rollout(MultiAgentVecEnv(kwargs, n_copies=2), seed=7)
    b = _rollout(MultiAgentVecEnv(kwargs, n_copies=2), seed=7)
    c = _rollout(MultiAgentVecEnv(kwargs, n_copies=2), seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a[:, 0], a[:, 2])  # copies get different seeds (seed + k)


def test_subprocess_copies_match_in_process_copies_and_answer_unknown_commands() -> None:
    local = _rollout(MultiAgentVecEnv(tiny(), n_copies=2), seed=3, steps=10)
    remote_env = MultiAgentVecEnv(tiny(), n_copies=2, subprocess=True)
    try:
        remote = _rollout(remote_env, seed=3, steps=10)
        remote_env._remotes[0].send(("bogus", None))
        assert remote_env._remotes[0].poll(30), "the worker did not answer an unknown command"
        with pytest.raises(ValueError, match="unknown VecEnv worker command 'bogus'"):
            remote_env._answer(remote_env._remotes[0])
        assert remote_env.get_attr("max_cycles") == [remote_env.max_cycles] * 2  # the worker still serves
    finally:
        remote_env.close()
    np.testing.assert_array_equal(local, remote)


def test_never_moving_scores_worse_than_single_robot_baseline() -> None:
    baseline = make_controller("scripted:single_robot")
    team = team_for(baseline, "short_loop")
    assert team is not None
    moving = CoopNavTaskEnv("short_loop", team=team, action_mode="direct")
    standing = CoopNavTaskEnv("short_loop", team=team, action_mode="direct")  # the same robot, start and obstacles
    for seed in (100_000, 100_001):
        stopped = episode_metrics(standing, still(), seed)
        driven = episode_metrics(moving, baseline, seed)
        assert stopped["mean_error_m"] < driven["mean_error_m"]  # standing still *is* better localized ...
        assert stopped["return"] < driven["return"] - 50  # ... but the unfinished route costs more
        assert stopped["route_completion"] == 0.0 and driven["route_completion"] == 1.0


def test_scripted_teams_come_from_the_baselines() -> None:
    propagator = make_controller("scripted:propagator")
    assert team_for(propagator, "short_loop") is None  # needs far_loop's three paths: skipped
    team = team_for(propagator, "far_loop")
    assert team is not None and team.required == (False, True, True)  # the propagator need not close a loop
    assert team.fusion_roles == (("propagator", None), ("scout", 0), ("scout", 0))
    masters = team_for(make_controller("scripted:master_slaves_3"), "short_loop")
    assert masters is not None and masters.n_robots == 3
    kwargs = masters.env_kwargs(100_000)
    assert kwargs["filter"]["update_only_when_moving"] is True  # the strategy's own filter options reach the env
    same = make_team("master_slaves_3", get_scenario("short_loop"))
    assert (masters.start_poses, masters.required, masters.time_budget_s) == (same.start_poses, same.required, same.time_budget_s)
