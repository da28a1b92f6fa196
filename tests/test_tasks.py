"""The task envs (coopnav_env.tasks.<scenario>_v0): PettingZoo's checks, state, registries, scripted teams."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import coopnav_env
from baselines import make_policy
from baselines.runner import PolicyController
from coopnav_env import TASK_INFO_KEYS, get_scenario, route_follower, run_episode, still
from coopnav_env.tasks import big_loop_v0, daisy_v0, far_loop_v0, short_loop_v0, tiny_loop_v0

MODULES = [big_loop_v0, short_loop_v0, daisy_v0, far_loop_v0, tiny_loop_v0]
FAST = {"filter": {"n_particles": 64}, "sensors": {"n_rays": 16}}


def small(module, **kwargs):
    return module.parallel_env(n_robots=2, max_cycles=120, **FAST, **kwargs)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.split(".")[-1])
def test_task_passes_pettingzoo_checks(module) -> None:
    name = module.__name__.split(".")[-1]
    env = small(module)
    assert env.metadata["name"] == name and isinstance(env, coopnav_env.CoopNavTaskEnv)
    parallel_api_test(env, num_cycles=150)
    api_test(module.env(n_robots=2, max_cycles=60, **FAST), num_cycles=80)
    parallel_seed_test(lambda: small(module), num_cycles=30)
    render_test(lambda render_mode=None: module.env(render_mode=render_mode, n_robots=2, max_cycles=30, **FAST))


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.split(".")[-1])
def test_state_lies_in_state_space_and_runs_repeat(module) -> None:
    def rollout(seed: int) -> list[np.ndarray]:
        env = small(module, action_mode="direct")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        states = [env.state()]
        while env.agents:
            for agent in env.agents:
                assert env.observation_space(agent).contains(obs[agent])
            obs, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
            states.append(env.state())
            assert env.state_space.contains(states[-1])
        return states

    a, b = rollout(5), rollout(5)
    assert len(a) == 121 and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[-1], rollout(6)[-1])


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.split(".")[-1])
def test_still_team_scores_below_route_following_team(module) -> None:
    # Over two seeds: with 64 particles a lone robot can get lost on one seed (daisy, 100000) and score
    # about as badly as standing; the claim is about the reward, not about one run's localization.
    follower_returns, standing_returns = [], []
    for seed in (100_000, 100_001):
        follower = run_episode(module.parallel_env(team="single", action_mode="guided", **FAST), route_follower(), seed)
        standing = run_episode(module.parallel_env(team="single", action_mode="direct", **FAST), still(), seed)
        follower_returns.append(np.sum(follower.rewards))
        standing_returns.append(np.sum(standing.rewards))
        assert follower.final_infos["robot_0"]["loop_time_s"] is not None  # it closed its loop: terminated
    assert np.mean(standing_returns) < np.mean(follower_returns) - 20, module.__name__


def test_info_keys_are_the_documented_task_keys() -> None:
    env = small(tiny_loop_v0)
    _, infos = env.reset(seed=0)
    assert set(infos["robot_0"]) == set(TASK_INFO_KEYS)
    _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.agents})
    assert set(infos["robot_1"]) == set(TASK_INFO_KEYS)


@pytest.mark.parametrize(("scenario", "strategy", "options"), [
    ("short_loop", "single_robot", {}), ("short_loop", "master_slaves", {"n_robots": 3}), ("far_loop", "propagator", {}),
])
def test_scripted_strategies_act_the_same_on_task_and_plain_envs(scenario: str, strategy: str, options: dict) -> None:
    for seed in (0, 1):
        policy = make_policy(strategy, get_scenario(scenario), seed=seed, **options)
        plain = run_episode(coopnav_env.parallel_env(**policy.env_kwargs(seed, **FAST)), PolicyController(policy), seed,
                            max_steps=400)
        policy = make_policy(strategy, get_scenario(scenario), seed=seed, **options)
        task = coopnav_env.make_task_env(scenario, team=policy.team, action_mode="direct", **FAST)
        on_task = run_episode(task, PolicyController(policy), seed, max_steps=400)
        assert len(on_task.true_poses) == len(plain.true_poses) == 400
        np.testing.assert_array_equal(np.asarray(on_task.true_poses), np.asarray(plain.true_poses))
        np.testing.assert_array_equal(np.asarray(on_task.errors), np.asarray(plain.errors))


def test_roles_survive_a_second_reset_of_a_task_env() -> None:
    env = far_loop_v0.parallel_env(team="propagator", action_mode="direct", **FAST)
    for seed in (3, 4):
        env.reset(seed=seed)
        assert env.localizer.fusion_rules == ["propagator", "scout", "scout"]
        assert env.localizer.propagators == [None, 0, 0]
    env.reset(seed=5, options={"fusion_roles": ["beacon_only", "all", "all"]})
    env.reset(seed=6)
    assert env.localizer.fusion_rules == ["beacon_only", "all", "all"]


def test_registries_work_in_a_fresh_process() -> None:
    code = (
        "import gymnasium, pettingzoo\n"
        "env = gymnasium.make('coopnav_env.tasks:coopnav/TinyLoop-v0')\n"  # Gymnasium imports the module
        "obs, _ = env.reset(seed=0)\n"
        "assert env.observation_space.contains(obs)\n"
        "import coopnav_env\n"  # PettingZoo 1.27 needs the package imported first
        "par = pettingzoo.make('parallel', 'coopnav/short_loop_v0', n_robots=2, filter={'n_particles': 32})\n"
        "aec = pettingzoo.make('aec', 'coopnav/daisy_v0', n_robots=2)\n"
        "plain = pettingzoo.make('parallel', 'coopnav/coopnav_v0', n_robots=2)\n"
        "print(par.metadata['name'], aec.metadata['name'], plain.metadata['name'], len(par.possible_agents))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["short_loop_v0", "daisy_v0", "coopnav_v0", "2"]


@pytest.mark.parametrize("n_robots", [1, 2])
def test_single_agent_form_passes_gymnasium_and_sb3_checks(n_robots: int) -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env

    team = "single" if n_robots == 1 else "convoy"
    gym_check_env(coopnav_env.SingleAgentTaskEnv(scenario="tiny_loop", team=team, n_robots=n_robots), skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(coopnav_env.SingleAgentTaskEnv(scenario="tiny_loop", team=team, n_robots=n_robots), warn=True)


def _hold_env(**kwargs):
    return tiny_loop_v0.parallel_env(n_robots=3, action_mode="guided_hold", **FAST, **kwargs)


def test_hold_stands_still_for_the_minimum_time_and_is_broadcast() -> None:
    env = _hold_env(min_hold_s=1.0)  # 10 steps at dt 0.1 s
    obs, _ = env.reset(seed=0)
    layout = env.observation_layout
    go, hold = np.array([1.0, 0.0, -1.0]), np.array([1.0, 0.0, 1.0])
    held, poses = [], []
    for step in range(25):
        actions = {"robot_0": go, "robot_1": hold if step == 3 else go, "robot_2": go}  # one request, then "go"
        obs, _, _, _, infos = env.step(actions)
        held.append(bool(obs["robot_1"][layout.slices["hold"]][0]))
        poses.append(infos["robot_1"]["true_pose"][:2].copy())
        seen_by_0 = obs["robot_0"][layout.slices["teammate_broadcast"]].reshape(2, 5)[0]  # robot 1, as robot 0 hears it
        own = obs["robot_1"][layout.slices["last_command"]]
        np.testing.assert_allclose(seen_by_0[:2], own, atol=1e-6)  # the broadcast command is robot 1's own command
        assert seen_by_0[2] == held[-1]
    assert held == [False] * 3 + [True] * 10 + [False] * 12  # exactly the minimum hold, then free again
    assert np.allclose(poses[3], poses[12]) and not np.allclose(poses[12], poses[14])  # still while held


def test_a_continued_hold_request_chains_holds_and_bad_hold_input_is_named() -> None:
    env = _hold_env(min_hold_s=0.5)
    obs, _ = env.reset(seed=1)
    part = env.observation_layout.slices["hold"]
    for _ in range(12):
        obs, *_ = env.step({a: np.array([1.0, 0.0, 1.0]) for a in env.agents})
        assert obs["robot_2"][part][0] == 1.0
    with pytest.raises(ValueError, match="takes 3 action components"):
        env.step({a: np.array([1.0, 0.0]) for a in env.agents})
    with pytest.raises(ValueError, match="min_hold_s must be > 0"):
        _hold_env(min_hold_s=0.0).reset(seed=0)
    with pytest.raises(ValueError, match=r"observation_version must be one of \(0, 1, 2\)"):
        _hold_env(observation_version=3)


def test_observation_versions_and_the_broadcast_parts() -> None:
    new, one, old = small(tiny_loop_v0), small(tiny_loop_v0, observation_version=1), small(tiny_loop_v0, observation_version=0)
    base = new.env.observation_layout.size
    assert old.observation_space("robot_0").shape == (base + 2 + 5,)  # agent id, route: the committed model's layout
    assert one.observation_space("robot_0").shape == (base + 2 + 5 + 2 + 5,)  # + own hold, one teammate's broadcast
    assert new.observation_space("robot_0").shape == (base + 2 + 5 + 2 + 5 + 1 + 1,)  # + own and teammate's laps
    obs, _ = new.reset(seed=0)
    extras = new.observation_layout.decode(obs["robot_0"]).extras
    assert set(extras) == {"agent_id", "route", "hold", "teammate_broadcast", "lap", "teammate_lap"}
    assert not extras["hold"].any() and not extras["teammate_broadcast"][:4].any()  # nobody commanded anything yet
    assert extras["lap"][0] == 0.0 and extras["teammate_lap"][0] == 0.0
    for older in (one, old):  # each older layout is a prefix of the newer one, value for value
        obs_older, _ = older.reset(seed=0)
        np.testing.assert_array_equal(obs_older["robot_0"], obs["robot_0"][: older.observation_layout.size])


def test_estimated_laps_follow_each_robots_estimate_and_reach_its_teammates() -> None:
    env = tiny_loop_v0.parallel_env(n_robots=2, max_cycles=300, **FAST)
    obs, _ = env.reset(seed=2)
    lap, mate = env.observation_layout.slices["lap"], env.observation_layout.slices["teammate_lap"]
    seen = []
    for _ in range(120):  # robot_0 drives, robot_1 stays
        obs, _, _, _, infos = env.step({"robot_0": np.array([1.0, 0.0]), "robot_1": np.array([-1.0, 0.0])})
        seen.append((obs["robot_0"][lap][0], obs["robot_1"][mate][0], obs["robot_1"][lap][0], infos["robot_0"]["route_laps"]))
    own, told, still, credited = np.array(seen).T
    np.testing.assert_array_equal(own, told)  # what robot_1 hears is what robot_0 reports
    assert np.all(np.diff(own) > -0.02) and own[-1] > 0.3 and np.all(still < 0.02)  # a correction may step back a little
    # From the estimate, not the truth: close to the credited laps (true pose, / 0.95) but not equal to them.
    assert np.max(np.abs(own - 0.95 * credited)) < 0.1 and not np.allclose(own, 0.95 * credited, atol=1e-6)


def test_single_agent_learner_may_hold() -> None:
    from gymnasium.utils.env_checker import check_env as gym_check_env

    env = coopnav_env.SingleAgentTaskEnv(scenario="tiny_loop", team="convoy", n_robots=2, action_mode="guided_hold")
    assert env.action_space.shape == (3,)
    gym_check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.array([1.0, 0.0, 1.0]))
    assert obs[env.task.observation_layout.slices["hold"]][0] == 1.0


def test_error_reference_shifts_every_step_by_weight_times_reference_and_bad_weights_are_named() -> None:
    from coopnav_env import RewardConfig

    def rewards(reward: RewardConfig) -> tuple[np.ndarray, list[float]]:
        env = tiny_loop_v0.parallel_env(n_robots=2, action_mode="direct", max_cycles=40, reward=reward, **FAST)
        env.reset(seed=3)
        rng = np.random.default_rng(3)
        steps, errors = [], []
        while env.agents:
            _, r, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
            steps.append([r[a] for a in sorted(r)])
            errors.extend(infos[a]["position_error"] for a in sorted(infos))
        return np.array(steps), errors

    base, errors = rewards(RewardConfig(error_weight_per_m=0.4))
    shifted, same_errors = rewards(RewardConfig(error_weight_per_m=0.4, error_reference_m=0.25))
    assert errors == same_errors and base.shape == (40, 2)  # the shaping changes the reward, not the episode
    np.testing.assert_allclose(shifted - base, 0.4 * 0.25, rtol=0, atol=1e-12)
    assert RewardConfig().error_reference_m == 0.0  # the competition reward has no reference
    for bad in ({"error_reference_m": -0.1}, {"error_weight_per_m": float("nan")}, {"laps_required": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RewardConfig(**bad)


def test_max_offset_scales_the_lateral_offset_and_impossible_offsets_are_named() -> None:
    def settled_offset(max_offset_m: float) -> float:
        # A lone robot asking for the full left offset: its true distance from the route once it has settled.
        env = short_loop_v0.parallel_env(team="single", action_mode="guided", max_offset_m=max_offset_m, **FAST)
        env.reset(seed=5)
        path = env.team.paths[0]
        distances = []
        for step in range(150):
            _, _, _, _, infos = env.step({"robot_0": np.array([1.0, 1.0])})
            if step >= 100:
                distances.append(float(path.distance_to(np.asarray(infos["robot_0"]["true_pose"][:2]))[0]))
        return float(np.median(distances))

    near, far = settled_offset(1.0), settled_offset(2.0)
    assert 0.6 < near < 1.4 and 1.5 < far < 2.5 and far > near + 0.6, (near, far)
    for bad in (0.0, 2.5, float("nan")):
        with pytest.raises(ValueError, match="max_offset_m"):
            short_loop_v0.parallel_env(max_offset_m=bad, **FAST)


def test_inside_follower_drives_inside_the_loop_and_asks_for_its_offset() -> None:
    from training.policies import make_controller

    def mean_distance_to_centre(spec: str, clockwise: bool) -> float:
        controller = make_controller(spec)
        task = short_loop_v0.parallel_env(team="single", clockwise=clockwise, **getattr(controller, "task_kwargs", {}),
                                          **FAST)
        trace = run_episode(task, controller, 11, max_steps=300)
        centre = task.team.paths[0].points.mean(axis=0)
        return float(np.mean(np.hypot(*(np.array(trace.true_poses)[:, 0, :2] - centre).T)))

    assert make_controller("inside_follower:2").task_kwargs == {"max_offset_m": 2.0}
    for clockwise in (False, True):  # the inside is the left on anti-clockwise routes, the right on clockwise ones
        on_route = mean_distance_to_centre("route_follower", clockwise)
        assert mean_distance_to_centre("inside_follower:2", clockwise) < on_route - 1.0
        assert mean_distance_to_centre("inside_follower:1", clockwise) < on_route - 0.4
    with pytest.raises(ValueError, match="clockwise"):  # a built Team keeps its direction: not silently ignored
        coopnav_env.CoopNavTaskEnv("short_loop", team=coopnav_env.make_team("single", coopnav_env.get_scenario("short_loop")),
                                   clockwise=True)
