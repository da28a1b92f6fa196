"""The relay reference controller (coopnav_env.tasks.relay) and its behaviour cloning (training.imitate)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from coopnav_env import Relay, relay_actions, run_episode
from coopnav_env.tasks import tiny_loop_v0

FAST = {"filter": {"n_particles": 64}, "sensors": {"n_rays": 16}}


def _rows(laps: list[float], n: int = 3) -> tuple[np.ndarray, dict[str, slice]]:
    """Observations of every robot of a team whose estimated laps are ``laps`` (only the parts the relay reads)."""
    slices = {"agent_id": slice(0, n), "lap": slice(n, n + 1), "teammate_lap": slice(n + 1, 2 * n)}
    rows = np.zeros((n, 2 * n))
    for i in range(n):
        rows[i, i] = 1.0
        rows[i, n] = laps[i]
        rows[i, n + 1 :] = [laps[j] for j in range(n) if j != i]
    return rows, slices


@pytest.mark.parametrize(("laps", "handoff", "driving"), [
    ([0.0, 0.0, 0.0], 1.0, [True, False, False]),     # the start: robot 0 only
    ([0.95, 0.0, 0.0], 1.0, [True, False, False]),    # robot 0 not yet round
    ([1.0, 0.0, 0.0], 1.0, [False, True, False]),     # robot 0 home: robot 1's turn
    ([0.95, 0.0, 0.0], 0.9, [True, True, False]),     # an earlier handoff: two drive at once
    ([1.0, 0.5, 0.0], 1.0, [False, True, False]),
    ([1.0, 1.0, 0.3], 1.0, [False, False, True]),
    ([1.0, 1.0, 1.0], 1.0, [False, False, False]),    # every loop driven: all stand
    ([0.2, 1.0, 0.0], 1.0, [True, False, False]),     # robot 2 waits for robot 0 too, not only for robot 1
])
def test_a_robot_drives_when_every_robot_before_it_reports_its_laps(laps, handoff, driving) -> None:
    rows, slices = _rows(laps)
    signs = np.array([1.0, -1.0, 1.0])
    actions = relay_actions(rows, slices, signs, handoff)
    np.testing.assert_array_equal(actions[:, 0] == 1.0, driving)
    np.testing.assert_array_equal(actions[:, 0], np.where(driving, 1.0, -1.0))  # -1: speed fraction 0, a standstill
    np.testing.assert_array_equal(actions[:, 1], np.where(driving, signs, 0.0))  # the inside limit of the offset


def test_the_relay_reads_only_the_observation_and_needs_the_laps() -> None:
    task = tiny_loop_v0.parallel_env(n_robots=2, max_offset_m=1.0, **FAST)
    observations, _ = task.reset(seed=3)
    relay = Relay(1.0)
    relay.reset(task, 3, observations)
    # A stand-in with the team description and the observation layout only: no world, no poses, no infos.
    blind = types.SimpleNamespace(possible_agents=task.possible_agents, agents=task.agents, team=task.team,
                                  observation_layout=task.observation_layout, observation_version=task.observation_version)
    for _ in range(30):
        actions = relay.act(task, observations)
        blind_relay = Relay(1.0)
        blind_relay.reset(blind, 3, observations)
        for agent, action in blind_relay.act(blind, observations).items():
            np.testing.assert_array_equal(action, actions[agent])
        observations, *_ = task.step(actions)
    old = tiny_loop_v0.parallel_env(n_robots=2, observation_version=1, **FAST)
    with pytest.raises(ValueError, match="observation_version >= 2"):
        Relay(1.0).reset(old, 0, old.reset(seed=0)[0])
    for bad in ({"offset_m": 0.0}, {"handoff": 0.0}, {"handoff": 1.5}, {"offset_m": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Relay(**bad)


def test_the_relay_team_drives_its_loops_one_after_another() -> None:
    from training.policies import make_controller

    controller = make_controller("relay:1@convoy:2")
    assert isinstance(controller, Relay) and controller.name == "relay:1@convoy:2"
    assert controller.task_kwargs == {"max_offset_m": 1.0}
    assert make_controller("relay:2:0.9").handoff == 0.9 and make_controller("relay:2:0.9").name == "relay:2:0.9"
    task = tiny_loop_v0.parallel_env(n_robots=2, max_offset_m=1.0, max_cycles=300, **FAST)
    trace = run_episode(task, controller, 5)
    poses = np.array(trace.true_poses)
    moved = np.linalg.norm(np.diff(poses[:, :, :2], axis=0), axis=2) > 1e-4  # (T, N): who moved at each step
    first_of_1 = int(np.argmax(moved[:, 1]))
    closed_0 = task.loop_time_s[0] / task.env.config.dt_s  # the step robot_0 closed its loop (true pose)
    assert np.isfinite(closed_0) and moved[:, 1].any()
    assert not moved[:first_of_1, 1].any() and first_of_1 > 0.8 * closed_0  # robot_1 stood until robot_0 was round
    assert not moved[first_of_1 + 5 :, 0].any()  # and robot_0 stands as a beacon once home


def test_discounted_returns_by_hand() -> None:
    from training.imitate import discounted_returns

    rewards = np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0]])
    dones = np.array([[False, False], [True, False], [False, False], [False, False]])
    returns, seen = discounted_returns(rewards, dones, gamma=0.5, horizon=3)
    np.testing.assert_allclose(returns[:, 0], [1 + 0.5 * 2, 2, 3 + 0.5 * 4, 4])  # slot 0's episode ends at step 1
    np.testing.assert_allclose(returns[:, 1], [0 + 0.5 * (1 + 0.5 * (1 + 0.5)), 1 + 0.5 * (1 + 0.5), 1.5, 1.0])
    np.testing.assert_array_equal(seen, [[True, True], [True, True], [False, False], [False, False]])


@pytest.mark.slow
def test_cloning_the_relay_gives_a_policy_that_acts_as_the_relay() -> None:
    from training.imitate import clone, relay_teacher
    from training.train import make_model

    model = make_model("tiny_loop", "guided", 4, 0, n_robots=2, batched=True, normalize=True,
                       task_overrides={"max_offset_m": 1.0, **FAST}, n_steps=64, batch_size=256)
    venv = model.get_env()
    teacher = relay_teacher(venv)
    report = clone(model, teacher, "relay", steps_per_round=300, rounds=2, epochs=10, seed=1)
    assert report.samples == 2 * 300 * venv.num_envs and report.action_mse[-1] < 0.1
    assert report.speed_sign_agreement > 0.97
    # On fresh states of its own, the clone's mean action has the teacher's speed sign nearly always.
    observations, agree = venv.reset(), []
    for _ in range(150):
        action, _ = model.predict(observations, deterministic=True)
        agree.append(np.sign(action[:, 0]) == np.sign(teacher(venv.get_original_obs())[:, 0]))
        observations, *_ = venv.step(action)
    assert np.mean(agree) > 0.95
    with pytest.raises(ValueError, match="rounds"):
        clone(model, teacher, "relay", steps_per_round=10, rounds=0)
    venv.close()
    old = make_model("tiny_loop", "guided", 2, 0, n_robots=2, batched=True,
                     task_overrides={"observation_version": 1, **FAST}, n_steps=64, batch_size=128)
    with pytest.raises(ValueError, match="estimated laps"):
        relay_teacher(old.get_env())
    old.get_env().close()


def test_the_relay_team_beats_master_slaves_on_the_short_loop_observation_only() -> None:
    # One seed, 256 particles (the task's): the relay's team error is below master/slaves' and every loop closes.
    from training.arena import episode_metrics, task_for
    from training.policies import make_controller

    relay = make_controller("relay:2@convoy:3")
    task = task_for(relay, "short_loop")
    assert task is not None and task.observation_version == 2 and task.team.name == "convoy"
    metrics = episode_metrics(task, relay, 7)
    assert metrics["route_completion"] == 1.0 and metrics["mean_error_m"] < 0.08 and metrics["return"] > 50


def test_train_imitate_saves_the_clone_as_checkpoint_0_and_records_it(tmp_path) -> None:
    import json

    import torch

    from training.arena import evaluate
    from training.policies import SB3Controller
    from training.train import main

    main(["--scenario", "tiny_loop", "--n-robots", "2", "--batched", "--n-envs", "2", "--timesteps", "16", "--n-steps", "8",
          "--normalize", "--max-offset-m", "1", "--imitate", "relay", "--imitate-steps", "40", "--imitate-rounds", "2",
          "--imitate-epochs", "2", "--init-log-std", "-1.5", "--out", str(tmp_path), "--no-progress-bar", "--seed", "3"])
    meta = json.loads((tmp_path / "model.json").read_text())
    assert meta["imitation"]["samples"] == 2 * 40 * 4 and len(meta["imitation"]["action_mse"]) == 2
    assert meta["observation_version"] == 2 and meta["task_kwargs"] == {"max_offset_m": 1.0}
    clone = tmp_path / "checkpoints" / "ppo_0_steps.zip"
    assert clone.exists() and (tmp_path / "checkpoints" / "ppo_vecnormalize_0_steps.pkl").exists()
    controller = SB3Controller(clone)  # the arena scores the clone as any checkpoint, with its VecNormalize statistics
    assert controller.normalizer is not None
    assert torch.allclose(controller.model.policy.log_std, torch.full((2,), -1.5))
    assert len(evaluate([controller], ["tiny_loop"], [100_000])[0].episodes) == 1
    with pytest.raises(SystemExit, match="--imitate starts a fresh policy"):
        main(["--scenario", "tiny_loop", "--imitate", "relay", "--init-action-mean", "1", "0", "--out", str(tmp_path)])
