"""The RLlib path: env factory and seeds, then PPO on two env runners of a local Ray, checkpoint, restore.

Needs the ``rllib`` extra (``.venv-rllib``, see scripts/test_rllib.sh); skipped where ray is missing.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

import ray
import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.env.env_context import EnvContext

from training import rllib_train
from training.rllib_env import SHARED_POLICY, env_creator, make_parallel_env


def _obstacles(env) -> tuple:
    return env.world.obstacles


def test_make_parallel_env_builds_the_scenario_team_and_rejects_bad_input() -> None:
    env = make_parallel_env("short_loop", 3, seed=0)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert env.metadata["name"] == "short_loop_v0"  # the task env: competition reward
    assert _obstacles(env) == _obstacles(make_parallel_env("short_loop", 3, seed=0))
    assert _obstacles(env) != _obstacles(make_parallel_env("short_loop", 3, seed=1))  # the seed draws the layout
    with pytest.raises(ValueError, match="unknown task 'nowhere'"):
        make_parallel_env("nowhere", 2, seed=0)
    with pytest.raises(ValueError, match="n_robots must be >= 1"):
        make_parallel_env("tiny_loop", 0, seed=0)


def test_every_env_runner_gets_its_own_layout() -> None:
    config = {"task": "short_loop", "n_robots": 2, "seed": 5}
    envs = [env_creator(EnvContext(config, worker_index=w, vector_index=v)) for w, v in ((1, 0), (2, 0), (1, 1))]
    layouts = [_obstacles(e.par_env) for e in envs]
    assert len({repr(layout) for layout in layouts}) == 3
    assert envs[0].observation_space["robot_0"] == envs[0].par_env.observation_space("robot_0")
    assert envs[0].action_space["robot_1"].low.tolist() == [-1.0, -1.0]


@pytest.mark.parametrize(("flag", "value"), [("--task", "nowhere"), ("--n-robots", "0"), ("--env-runners", "-1")])
def test_cli_rejects_bad_choices(flag: str, value: str) -> None:
    with pytest.raises(SystemExit):
        rllib_train.parse_args([flag, value])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_env_runners_train_checkpoint_and_restore(tmp_path) -> None:
    out = tmp_path / "ckpt"
    # tiny_loop episodes are 300 steps; 2 runners x 150 steps per iteration end the first episodes in iteration 2.
    argv = ["--task", "tiny_loop", "--n-robots", "2", "--env-runners", "2", "--iterations", "3", "--batch-size", "300"]
    args = rllib_train.parse_args([*argv, "--minibatch-size", "150", "--epochs", "2", "--seed", "3", "--out", str(out)])
    rllib_train.init_ray(None, args.env_runners)
    try:
        algo = rllib_train.build(args)
        assert algo.env_runner_group.num_healthy_remote_workers() == 2
        rows = rllib_train.train(algo, args.iterations, log=lambda line: None)
        assert [r["iteration"] for r in rows] == [1, 2, 3]
        for row in rows:
            assert all(math.isfinite(row[k]) for k in ("total_loss", "vf_loss", "policy_loss")), row
            assert row["agent_steps"] >= args.n_robots * args.batch_size  # both robots' steps feed the one policy
        ended = [r for r in rows if r["episodes"] > 0]
        assert sum(r["episodes"] for r in ended) >= 2  # each runner ended at least one 300-step episode
        for row in ended:
            assert math.isfinite(row["episode_return"])
            assert 0 < row["position_error_m"] <= row["position_error_max_m"] < 5.0
        path = rllib_train.save(algo, args, rows)
        assert (path / "rllib_checkpoint.json").is_file()
        meta = json.loads((path / "model.json").read_text())
        assert (meta["task"], meta["n_robots"], meta["policy"]) == ("tiny_loop", 2, SHARED_POLICY)
        assert meta["env"] == "coopnav_env.tasks.task_env.CoopNavTaskEnv"  # the competition reward
        trained = algo.get_module(SHARED_POLICY).get_state()
        algo.stop()

        restored = Algorithm.from_checkpoint(str(path))
        assert restored.iteration == 3
        again = restored.get_module(SHARED_POLICY).get_state()
        assert trained.keys() == again.keys()
        assert all(np.array_equal(np.asarray(trained[k]), np.asarray(again[k])) for k in trained)
        restored.stop()
    finally:
        ray.shutdown()

    # The policy alone loads without Ray, as a deployment would: a finite Gaussian over the 2 actions.
    module = RLModule.from_checkpoint(path / "learner_group" / "learner" / "rl_module" / SHARED_POLICY)
    env = make_parallel_env("tiny_loop", 2, seed=0)
    observations, _ = env.reset(seed=0)
    batch = torch.as_tensor(np.stack([observations[a] for a in env.agents]))
    logits = module.forward_inference({"obs": batch})["action_dist_inputs"]
    assert logits.shape == (2, 4) and torch.isfinite(logits).all()
