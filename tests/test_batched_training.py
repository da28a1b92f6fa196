"""SB3 over the task vector env: the same slots, dones, infos and team metrics as the per-copy adapter."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import coopnav_env
from coopnav_env import env_seed
from coopnav_env.tasks.task_vector_env import VectorCoopNavTaskEnv
from training.batched_vec_env import BatchedVecEnv
from training.metrics import TEAM_EPISODE_KEY
from training.train import make_model
from training.vec_env import INFO_KEYS, TaskRunner

TASK = {"scenario": "tiny_loop", "team": "convoy", "n_robots": 2, "action_mode": "guided", "max_cycles": 12}


def test_batched_adapter_matches_task_runners_seeded_like_its_envs() -> None:
    n_envs, seed = 2, 3
    venv = BatchedVecEnv(VectorCoopNavTaskEnv(n_envs, **TASK))
    venv.seed(seed)
    runners = [TaskRunner(TASK) for _ in range(n_envs)]
    expected = np.concatenate([r.reset(env_seed(seed, k)) for k, r in enumerate(runners)])
    np.testing.assert_array_equal(venv.reset(), expected)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(30):  # truncated at 12 and 24: two team episodes per env
        actions = rng.uniform(-1, 1, (venv.num_envs, 2))
        obs, rewards, dones, infos = venv.step(actions)
        parts = [r.step(actions[2 * k : 2 * k + 2]) for k, r in enumerate(runners)]
        np.testing.assert_array_equal(obs, np.concatenate([p[0] for p in parts]))
        np.testing.assert_array_equal(rewards, np.concatenate([p[1] for p in parts]))
        np.testing.assert_array_equal(dones, np.concatenate([p[2] for p in parts]))
        for got, want in zip(infos, [info for p in parts for info in p[3]], strict=True):
            assert set(got) == set(want)
            for key in INFO_KEYS:
                assert got[key] == want[key] or (got[key] is None) == (want[key] is None) or \
                    (math.isnan(got[key]) and want[key] is None), key
            if "terminal_observation" in want:
                np.testing.assert_array_equal(got["terminal_observation"], want["terminal_observation"])
                assert got["TimeLimit.truncated"] is want["TimeLimit.truncated"]
            if TEAM_EPISODE_KEY in want:
                episodes += 1
                for metric, value in want[TEAM_EPISODE_KEY].items():
                    assert got[TEAM_EPISODE_KEY][metric] == pytest.approx(value, nan_ok=True), metric
    assert episodes == 2 * n_envs


def test_the_batched_central_state_is_the_task_runners_with_its_terminal_observations() -> None:
    n_envs, seed = 2, 3
    venv = BatchedVecEnv(VectorCoopNavTaskEnv(n_envs, with_state=True, **TASK), central_state=True)
    assert set(venv.observation_space.spaces) == {"obs", "state"}
    venv.seed(seed)
    runners = [TaskRunner(TASK, central_state=True) for _ in range(n_envs)]
    got, parts = venv.reset(), [r.reset(env_seed(seed, k)) for k, r in enumerate(runners)]
    for key in ("obs", "state"):
        np.testing.assert_array_equal(got[key], np.concatenate([p[key] for p in parts]))
    rng = np.random.default_rng(1)
    terminal = 0
    for _ in range(14):  # across the truncation at step 12
        actions = rng.uniform(-1, 1, (venv.num_envs, 2))
        obs, _, _, infos = venv.step(actions)
        steps = [r.step(actions[2 * k : 2 * k + 2]) for k, r in enumerate(runners)]
        for key in ("obs", "state"):
            np.testing.assert_array_equal(obs[key], np.concatenate([p[0][key] for p in steps]))
        for got_info, want in zip(infos, [info for p in steps for info in p[3]], strict=True):
            if "terminal_observation" in want:
                terminal += 1
                for key in ("obs", "state"):  # the ended episode's last state, not the next one's first
                    np.testing.assert_array_equal(got_info["terminal_observation"][key], want["terminal_observation"][key])
    assert terminal == n_envs * 2
    assert obs["state"][0, -1] < -0.5  # the restarted episodes' time fraction starts again near -1


def test_the_central_state_crosses_worker_processes_unchanged() -> None:
    venvs = [BatchedVecEnv(coopnav_env.ShardedVectorEnv(VectorCoopNavTaskEnv, 3, workers, with_state=True, **TASK)
                           if workers > 1 else VectorCoopNavTaskEnv(3, with_state=True, **TASK), central_state=True)
             for workers in (1, 2)]  # fmt: skip
    try:
        for venv in venvs:
            venv.seed(5)
        first = [venv.reset() for venv in venvs]
        np.testing.assert_array_equal(first[0]["state"], first[1]["state"])
        rng = np.random.default_rng(2)
        for _ in range(13):
            actions = rng.uniform(-1, 1, (venvs[0].num_envs, 2))
            (one, _, dones, one_infos), (two, _, _, two_infos) = (venv.step(actions) for venv in venvs)
            np.testing.assert_array_equal(one["state"], two["state"])
            for slot in np.flatnonzero(dones):
                np.testing.assert_array_equal(one_infos[slot]["terminal_observation"]["state"],
                                              two_infos[slot]["terminal_observation"]["state"])  # fmt: skip
    finally:
        venvs[1].close()


def test_the_central_state_needs_a_task_vector_env_that_reports_it() -> None:
    with pytest.raises(ValueError, match="central_state needs a task vector env"):
        BatchedVecEnv(coopnav_env.vector_env(2, n_robots=2), central_state=True)
    venv = BatchedVecEnv(VectorCoopNavTaskEnv(2, **TASK), central_state=True)
    with pytest.raises(ValueError, match="with_state=True"):
        venv.reset()


def test_make_model_batched_learns_with_either_critic() -> None:
    from training.central_critic import CentralCriticPolicy

    model = make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, batched=True, n_steps=8, batch_size=16, n_epochs=1)
    model.learn(32)
    assert model.num_timesteps >= 32
    assert model.get_env().get_attr("team")[0].n_robots == 2
    central = make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, batched=True, critic="central", n_steps=8,
                         batch_size=16, n_epochs=1)  # fmt: skip
    assert isinstance(central.policy, CentralCriticPolicy)
    central.learn(32)
    assert central.num_timesteps >= 32
    assert all(torch_finite(p) for p in central.policy.parameters())
    with pytest.raises(ValueError, match="not --subprocess"):
        make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, batched=True, subprocess=True)


def torch_finite(parameter: object) -> bool:
    import torch

    assert isinstance(parameter, torch.Tensor)
    return bool(torch.isfinite(parameter).all())


def test_training_on_two_worker_processes_learns_the_one_process_weights() -> None:
    import torch

    def trained(workers: int) -> tuple[list[torch.Tensor], list[dict]]:
        model = make_model("tiny_loop", "guided", 3, seed=1, n_robots=2, batched=True, workers=workers,
                           n_steps=8, batch_size=16, n_epochs=2, task_overrides={"max_cycles": 12})
        model.learn(96)  # two rollouts, across the envs' truncation at step 12
        weights = [p.detach().clone() for p in model.policy.parameters()]
        episodes = [(float(e["r"]), int(e["l"])) for e in model.ep_info_buffer]  # VecMonitor's, per slot
        model.get_env().close()
        return weights, episodes

    one, one_episodes = trained(1)
    two, two_episodes = trained(2)
    assert len(one_episodes) == 6 and one_episodes == two_episodes  # 3 envs x 2 slots, the same returns
    assert all(torch.equal(a, b) for a, b in zip(one, two, strict=True))
    with pytest.raises(ValueError, match="workers=2 needs batched=True"):
        make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, workers=2)


def test_train_batched_writes_the_env_seeds_it_reset_with(tmp_path) -> None:
    import json

    from training.train import main

    main(["--scenario", "tiny_loop", "--n-robots", "2", "--batched", "--n-envs", "2", "--timesteps", "16", "--n-steps", "8",
          "--out", str(tmp_path), "--no-progress-bar", "--seed", "5"])
    meta = json.loads((tmp_path / "model.json").read_text())
    seeds = [env_seed(5, k) for k in range(2)]
    assert meta["train_reset_seeds"] == [min(seeds), max(seeds)]
    assert meta["n_robots"] == 2 and (tmp_path / "model.zip").exists()
    # the rollout the run used, not PPO_DEFAULTS' (256); the minibatch is capped at n_steps x n_envs
    assert meta["ppo"]["n_steps"] == 8 and meta["ppo"]["batch_size"] == 16


def test_init_log_std_sets_the_continued_policy_exploration_and_keeps_its_mean(tmp_path) -> None:
    import torch

    model = make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, batched=True, n_steps=8, batch_size=16, n_epochs=1)
    model.save(tmp_path / "model.zip")
    obs = model.get_env().reset()
    continued = make_model("tiny_loop", "guided", 2, seed=1, n_robots=2, batched=True, init_from=tmp_path / "model.zip",
                           log_std=-2.0)
    torch.testing.assert_close(continued.policy.log_std, torch.full((2,), -2.0))
    np.testing.assert_array_equal(continued.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="init_from"):
        make_model("tiny_loop", "guided", 2, seed=0, n_robots=2, batched=True, log_std=-2.0)


def test_init_action_mean_starts_a_fresh_policy_at_that_action_whatever_it_observes(tmp_path) -> None:
    import torch

    small = {"n_robots": 2, "batched": True, "n_steps": 8, "batch_size": 16, "n_epochs": 1}
    model = make_model("tiny_loop", "guided", 2, seed=0, action_mean=(1.0, -0.25), log_std=-1.5, **small)
    obs = model.get_env().reset()
    noisy = obs + np.random.default_rng(0).normal(size=obs.shape).astype(obs.dtype)
    for observed in (obs, noisy):
        actions = model.predict(observed, deterministic=True)[0]
        np.testing.assert_array_equal(actions, np.tile(np.float32([1.0, -0.25]), (len(observed), 1)))
    torch.testing.assert_close(model.policy.log_std, torch.full((2,), -1.5))
    model.learn(32)  # the head learns from there
    assert np.abs(model.policy.action_net.weight.detach().numpy()).max() > 0
    for bad in [(1.0,), (1.5, 0.0), (math.nan, 0.0)]:
        with pytest.raises(ValueError, match="action_mean needs 2 finite values"):
            make_model("tiny_loop", "guided", 2, seed=0, action_mean=bad, **small)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="fresh policy"):
        make_model("tiny_loop", "guided", 2, seed=0, init_from=tmp_path / "model.zip", action_mean=(1.0, 0.0), **small)
