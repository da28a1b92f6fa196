"""What RLlib needs around the env: the ParallelEnv factory, the env creator, the error metrics, the PPO config.

Imports ray: only the ``rllib`` extra has it (``scripts/setup_rllib.sh`` builds ``.venv-rllib``).
Every env runner calls :func:`env_creator`, which builds its own env with a seed of its own,
so the runners, local or on other machines, sample different obstacle layouts and noise.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

from coopnav_env import TASKS

ENV_NAME = "coopnav_parallel"
SHARED_POLICY = "shared"  # the one module every robot maps to (parameter sharing)
SEEDS_PER_RUNNER = 1000  # env seed = seed + SEEDS_PER_RUNNER * runner index + copy index: disjoint per copy
ERROR_KEY = "position_error_m"  # team mean over the episode [m]
MAX_ERROR_KEY = "position_error_max_m"  # worst robot's episode-mean error [m]


def make_parallel_env(task: str, n_robots: int, seed: int, action_mode: str = "guided") -> ParallelEnv:
    """The task env ``coopnav_env.tasks.<task>_v0`` (competition reward) for a convoy of ``n_robots``.

    The one place the env is built. It is reset once with ``seed`` here, so the episodes that
    follow (reset without a seed, as RLlib does) draw their layouts from this copy's own stream.
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; tasks: {list(TASKS)}")
    if n_robots < 1:
        raise ValueError(f"n_robots must be >= 1, got {n_robots}")
    module = importlib.import_module(f"coopnav_env.tasks.{task}_v0")
    env: ParallelEnv = module.parallel_env(team="convoy", n_robots=n_robots, action_mode=action_mode)
    env.reset(seed=seed)
    return env


def env_creator(env_config: Any) -> ParallelPettingZooEnv:
    """RLlib's env creator: ``env_config`` holds task, n_robots, seed, action_mode; RLlib's EnvContext adds the indices."""
    index = getattr(env_config, "worker_index", 0) * SEEDS_PER_RUNNER + getattr(env_config, "vector_index", 0)
    env = make_parallel_env(
        env_config["task"], env_config["n_robots"], env_config["seed"] + index, env_config.get("action_mode", "guided")
    )
    return ParallelPettingZooEnv(env)


class PositionErrorMetrics(RLlibCallback):  # type: ignore[misc]
    """Logs each episode's localization error (ground truth from infos; metrics only, never observed)."""

    def on_episode_step(self, *, episode: Any, **kwargs: Any) -> None:
        infos = {a: i for a, i in episode.get_infos(-1).items() if "position_error" in i}
        if infos:
            sums = episode.custom_data.setdefault("error_sums", {})
            for agent, info in infos.items():
                sums[agent] = sums.get(agent, 0.0) + info["position_error"]
            episode.custom_data["error_steps"] = episode.custom_data.get("error_steps", 0) + 1

    def on_episode_end(self, *, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
        steps = episode.custom_data.get("error_steps", 0)
        if metrics_logger is None or steps == 0:
            return
        per_robot = np.array(list(episode.custom_data["error_sums"].values())) / steps
        metrics_logger.log_value(ERROR_KEY, float(per_robot.mean()), reduce="mean", window=100)
        metrics_logger.log_value(MAX_ERROR_KEY, float(per_robot.max()), reduce="mean", window=100)


def ppo_config(
    task: str,
    n_robots: int,
    seed: int,
    env_runners: int,
    envs_per_runner: int = 1,
    batch_size: int = 4000,
    minibatch_size: int = 500,
    num_epochs: int = 5,
    fragment_length: int | str = "auto",
    hidden: tuple[int, ...] = (64, 64),
    action_mode: str = "guided",
) -> PPOConfig:
    """PPO with one shared policy for every robot on ``env_runners`` runners (0: sample in the driver).

    ``batch_size`` counts team (env) steps per iteration, so a batch holds ``n_robots * batch_size``
    agent steps; ``minibatch_size`` counts agent steps (every robot's step is one sample of the shared policy).
    Actions: the module's Gaussian samples are clipped to the env's Box [-1, 1] before the env sees
    them (RLlib's ``normalize_actions``), the loss uses the unclipped samples.
    """
    make_parallel_env(task, n_robots, seed, action_mode)  # fail here on bad arguments, not inside a remote runner
    env_config = {"task": task, "n_robots": n_robots, "seed": seed, "action_mode": action_mode}
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config, normalize_actions=True)
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=_shared_policy)
        .env_runners(
            num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner, rollout_fragment_length=fragment_length
        )
        .training(
            train_batch_size_per_learner=batch_size,
            minibatch_size=minibatch_size,
            num_epochs=num_epochs,
            lr=3e-4,
            gamma=0.995,  # as training.train: loops take hundreds of steps
            lambda_=0.95,
            clip_param=0.2,
        )
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(hidden), vf_share_layers=False))
        .callbacks(PositionErrorMetrics)
        .debugging(seed=seed)
    )


def _shared_policy(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    return SHARED_POLICY
